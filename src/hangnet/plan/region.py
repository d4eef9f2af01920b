"""Where a robot may let go: the candidate region around the hanger, and its grid.

A release point is where the held vertex is when the gripper opens. The
garment is brought there from above (sim/trial.py), so a point is reachable
only if the gripper's whole vertical way down keeps `sampling.pin_clearance_m`
from the scene, as for the dataset's own pins.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hangnet.errors import HangnetError

if TYPE_CHECKING:
    from hangnet.config import Config

# Across the bar (x), the region spans this much either side of the sampling mean.
ACROSS_M = 0.03
# The default grid: points across, along and up the region.
GRID = (3, 41, 33)


@dataclass(frozen=True)
class ReleaseRegion:
    """An axis-aligned box of release points, metres: (lo, hi) along x, y and z."""

    x: tuple[float, float]
    y: tuple[float, float]
    z: tuple[float, float]

    @staticmethod
    def default(cfg: Config) -> ReleaseRegion:
        """The region the dataset's pins were drawn from, where a state model has seen
        data.

        Uniform sampling (the paper preset): the sampling box itself. Normal
        sampling (paper-text): across the bar, the sampling mean +- 3 cm;
        along it, the bar's whole length (the highest horizontal capsule), or
        +- 2 sampling sigmas without one; up, the sampling mean +- 2 sigmas,
        but never under 5 cm above the bar's top.
        """
        s = cfg.sampling
        if s.distribution == "uniform":
            return ReleaseRegion(*zip(s.pin_min, s.pin_max))
        mx, my, mz = s.location_mean()
        _, sy, sz = s.location_std()
        bar = _bar(cfg)
        if bar is None:
            y, z_lo = (my - 2 * sy, my + 2 * sy), mz - 2 * sz
        else:
            (y0, y1), top = bar
            y, z_lo = (y0, y1), max(mz - 2 * sz, top + 0.05)
        return ReleaseRegion((mx - ACROSS_M, mx + ACROSS_M), y, (z_lo, mz + 2 * sz))

    def check(self) -> ReleaseRegion:
        for axis, (lo, hi) in zip("xyz", (self.x, self.y, self.z)):
            if not lo <= hi:
                raise HangnetError(f"the release region is empty along {axis}: {lo} > {hi}")
        return self

    def grid(self, shape: tuple[int, int, int] = GRID) -> np.ndarray:
        """Points [K, 3] on a regular grid over the region: one point, the middle, on a
        flat axis or where the shape asks for one."""
        axes = [
            np.linspace(lo, hi, n) if hi > lo and n > 1 else np.array([(lo + hi) / 2])
            for (lo, hi), n in zip((self.x, self.y, self.z), shape)
        ]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)

    def contains(self, xyz: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        xyz = np.atleast_2d(xyz)
        inside = np.ones(len(xyz), bool)
        for k, (lo, hi) in enumerate((self.x, self.y, self.z)):
            inside &= (xyz[:, k] >= lo - tol) & (xyz[:, k] <= hi + tol)
        return inside


def reachable(cfg: Config, xyz: np.ndarray) -> np.ndarray:
    """bool [K]: the gripper can bring a garment down from above to each point."""
    from hangnet.sim.sampling import path_clearance
    from hangnet.sim.world import World

    clearance = max(cfg.sampling.pin_clearance_m, 1e-6)
    return path_clearance(World.from_config(cfg.scene), np.asarray(xyz, np.float64)) >= clearance


def candidate_points(cfg: Config, region: ReleaseRegion, shape=GRID) -> np.ndarray:
    """The region's reachable grid points [K, 3]; a one-line error when there are none."""
    points = region.check().grid(shape)
    points = points[reachable(cfg, points)]
    if not len(points):
        raise HangnetError(
            f"no release point of the region x {region.x}, y {region.y}, z {region.z} is "
            "reachable from above: move it away from the hanger"
        )
    return points


def _bar(cfg: Config):
    """((y0, y1), top z) of the bar (`World.bar`) where it runs along y, or None."""
    from hangnet.sim.world import World

    bar = World.from_config(cfg.scene).bar()
    if bar is None or abs(bar.start[0] - bar.end[0]) > 1e-9:
        return None
    return tuple(sorted((bar.start[1], bar.end[1]))), bar.start[2] + bar.radius
