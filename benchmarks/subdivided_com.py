"""How far the CoM of the simulated towel grid lies from that of its subdivided surface.

    .venv/bin/python benchmarks/subdivided_com.py DATASET [--levels 1 2 3] [--n 2000]

The paper's Blender scene smooths its 12 x 12 cloth with a Subsurf modifier
(Catmull-Clark, level 2 in the viewport, 3 for rendering), and its script
takes the CoM as the mean of the evaluated mesh's vertices: the subdivided
surface's. hangnet's datasets store the mean of the simulated grid's
vertices. This prints, for the release and the final frame of a towel
dataset's first N ok samples, the distance between the two CoMs per
subdivision level, and how many floor labels (final CoM height under the
threshold) would change.

On a regular quad grid Catmull-Clark is the tensor product of cubic B-spline
curve subdivision, its open boundary a B-spline curve with its end points
kept (Blender's default, corners kept), so it runs here as a 1D rule along
each grid axis in turn.
"""

from __future__ import annotations

import argparse

import numpy as np

from hangnet.data.dataset import Dataset


def subdivide_curve(points: np.ndarray, axis: int) -> np.ndarray:
    """One cubic B-spline subdivision of open polylines along `axis` (n -> 2n - 1),
    the end points kept."""
    p = np.moveaxis(points, axis, 0)
    n = p.shape[0]
    out = np.empty((2 * n - 1, *p.shape[1:]), p.dtype)
    out[1::2] = (p[:-1] + p[1:]) / 2  # edge points
    out[2:-1:2] = (p[:-2] + 6 * p[1:-1] + p[2:]) / 8  # vertex points
    out[0], out[-1] = p[0], p[-1]
    return np.moveaxis(out, 0, axis)


def subdivided_com(grid: np.ndarray, levels: int) -> np.ndarray:
    """The mean vertex of grids [N, ny, nx, 3] after `levels` Catmull-Clark subdivisions."""
    for _ in range(levels):
        grid = subdivide_curve(subdivide_curve(grid, 1), 2)
    return grid.mean(axis=(1, 2))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset")
    p.add_argument("--levels", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--n", type=int, default=2000, help="ok samples to measure")
    args = p.parse_args()
    ds = Dataset(args.dataset)
    cfg = ds.config
    if cfg.garment.kind != "towel":
        raise SystemExit(f"{args.dataset}: a towel dataset is needed (a grid to subdivide)")
    nx, ny = cfg.garment.resolution
    ok = np.flatnonzero(ds["status"][:] == 1)[: args.n]
    threshold = cfg.protocol.floor_threshold_m
    print(f"{args.dataset}: {len(ok)} ok samples, a {nx} x {ny} grid")
    print("frame    level  CoM distance mm: median   p99    max   labels changed")
    for name in ("verts_release", "verts_final"):
        verts = ds[name][ok].astype(np.float64).reshape(len(ok), ny, nx, 3)
        mesh = verts.mean(axis=(1, 2))
        for level in args.levels:
            dist = np.linalg.norm(subdivided_com(verts, level) - mesh, axis=1) * 1000
            changed = "-"
            if name == "verts_final":
                sub_z = subdivided_com(verts, level)[:, 2]
                changed = str(int(((sub_z < threshold) != (mesh[:, 2] < threshold)).sum()))
            print(f"{name[6:]:8s} {level:5d}  {np.median(dist):22.2f}  "
                  f"{np.quantile(dist, 0.99):5.2f}  {dist.max():5.2f}   {changed}")  # fmt: skip


if __name__ == "__main__":
    main()
