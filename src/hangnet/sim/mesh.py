"""The garment's mesh: a towel's grid, a sewn garment's or a mesh file's triangles,
and what sim/garment.py builds a garment from them with: their constraint
pairs, lumped masses, symmetries and geodesic distances.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from hangnet.config.scene import GarmentConfig, MaterialConfig
from hangnet.errors import HangnetError
from hangnet.sim.sewing import garment_outline, sew


def grid_mass(nx: int, ny: int, total: float) -> np.ndarray:
    """Each quad gives a quarter of its mass to each corner: a uniform towel.

    (Lumping by triangles would make vertices on the alternating diagonals
    twice as heavy as their neighbours.)
    """
    share = np.zeros((ny, nx))
    for dr in (0, 1):
        for dc in (0, 1):
            share[dr : ny - 1 + dr, dc : nx - 1 + dc] += 0.25
    return (share / share.sum() * total).ravel()


def grid_symmetries(verts: np.ndarray, nx: int, ny: int, square: bool):
    """Grid maps (r, c) -> (r', c') that keep the towel, with their XY isometries.

    A rectangle keeps its two mirror lines; a square grid all eight symmetries
    of the square. Odd resolutions keep the alternating triangulation too.
    """
    if nx % 2 == 0 or ny % 2 == 0:
        return None
    r, c = np.divmod(np.arange(nx * ny), nx)
    maps = [(r, c), (r, nx - 1 - c), (ny - 1 - r, c), (ny - 1 - r, nx - 1 - c)]
    if square and nx == ny:
        n = nx - 1
        maps += [(c, r), (c, n - r), (n - c, r), (n - c, n - r)]
    perms, isos = [], []
    for rr, cc in maps:
        perm = rr * nx + cc
        # The linear map taking each vertex's XY to its image's XY.
        iso, *_ = np.linalg.lstsq(verts[:, :2], verts[perm, :2], rcond=None)
        perms.append(perm)
        isos.append(iso.T)
    return torch.tensor(np.array(perms)), torch.tensor(np.array(isos), dtype=torch.float32)


def towel_mesh(width: float, height: float, nx: int, ny: int):
    """A flat rectangular grid in the XY plane with the paper's constraint set.

    Stretch: the grid edges. Shear: both diagonals of each quad. Bending: pairs
    two apart along rows and columns (Provot's bend springs). The triangulation
    alternates its diagonal so that the mesh has the square's symmetry.
    """
    verts = grid_vertices(width, height, nx, ny)
    idx = np.arange(nx * ny).reshape(ny, nx)

    def pairs(a, b):
        return np.stack([a.ravel(), b.ravel()], axis=1)

    stretch = np.concatenate([pairs(idx[:, :-1], idx[:, 1:]), pairs(idx[:-1, :], idx[1:, :])])
    shear = np.concatenate([pairs(idx[:-1, :-1], idx[1:, 1:]), pairs(idx[:-1, 1:], idx[1:, :-1])])
    bend = np.concatenate([pairs(idx[:, :-2], idx[:, 2:]), pairs(idx[:-2, :], idx[2:, :])])
    tris = []
    for r in range(ny - 1):
        for c in range(nx - 1):
            a, b, d, e = idx[r, c], idx[r, c + 1], idx[r + 1, c], idx[r + 1, c + 1]
            if (r + c) % 2 == 0:
                tris += [(a, b, e), (a, e, d)]
            else:
                tris += [(a, b, d), (b, e, d)]
    return verts, np.array(tris), {"stretch": stretch, "shear": shear, "bend": bend}


def grid_vertices(width: float, height: float, nx: int, ny: int) -> np.ndarray:
    """The towel grid's vertices [nx * ny, 3], row by row, centred in the XY plane."""
    xs = np.linspace(-width / 2, width / 2, nx)
    ys = np.linspace(-height / 2, height / 2, ny)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    return np.stack([gx.ravel(), gy.ravel(), np.zeros(nx * ny)], axis=1)


def sewn_mesh(cfg: GarmentConfig, material: MaterialConfig):
    """A sewn garment's flat vertices [V, 3] (float64) and triangles [F, 3]."""
    outline = garment_outline(cfg.kind, cfg.width_m, cfg.height_m)
    # The layers start apart by the self-collision distance (the contact
    # thickness when it is off), so the flat garment touches nothing.
    gap = material.self_collision_m or material.thickness_m
    verts, tris, _ = sew(outline, cfg.edge_m, gap)
    return verts, tris


def load_mesh(path: Path, scale: float):
    """A triangle mesh from OBJ/PLY, centred on the origin, in metres."""
    import trimesh

    if not path.is_file():
        raise HangnetError(f"garment mesh {path} does not exist")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types
        raise HangnetError(f"garment mesh {path} could not be read: {exc}") from None
    if len(mesh.faces) == 0:
        raise HangnetError(f"garment mesh {path} has no triangles")
    verts = np.asarray(mesh.vertices, dtype=np.float64) * scale
    verts -= verts.mean(axis=0)
    return verts, np.asarray(mesh.faces, dtype=np.int64)


def mesh_pairs(tris: np.ndarray):
    """Stretch on every mesh edge; bending across every interior edge.

    On a triangle mesh the edges already resist shear, so there is no separate
    shear set. Bending joins the two vertices opposite a shared edge.
    """
    edges = unique_edges(tris)
    opposite: dict[tuple[int, int], list[int]] = {}
    for tri in tris:
        for k in range(3):
            a, b, c = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            opposite.setdefault((min(a, b), max(a, b)), []).append(int(c))
    bend = np.array([o[:2] for o in opposite.values() if len(o) >= 2], dtype=np.int64)
    return {"stretch": edges, "shear": np.zeros((0, 2), np.int64), "bend": bend.reshape(-1, 2)}


def unique_edges(tris: np.ndarray) -> np.ndarray:
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def lumped_mass(verts: np.ndarray, tris: np.ndarray, total: float) -> np.ndarray:
    """Each triangle gives a third of its area to each corner; scaled to `total` kg."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    mass = np.zeros(len(verts))
    for k in range(3):
        np.add.at(mass, tris[:, k], area / 3)
    if (mass <= 0).any():
        raise HangnetError("garment mesh has vertices that belong to no triangle")
    return mass * (total / mass.sum())


def geodesic(verts: np.ndarray, edges: np.ndarray, source: int | None = None) -> np.ndarray:
    """Shortest path lengths along mesh edges, an upper bound on surface distance:
    [V, V], or [V] from one `source` vertex (a fraction of the cost).

    They bound how far a vertex can be from a held vertex (long-range
    attachments), so an upper bound keeps the bound safe. A path summed from
    the other end can differ in a float64's last bit; rounded to float32, the
    tethers are the same (tests/test_garment.py).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    n = len(verts)
    length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    graph = coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n))
    dist = dijkstra(graph, directed=False, indices=source)
    if np.isinf(dist).any():
        raise HangnetError("garment mesh is not connected: load one piece of cloth")
    return dist
