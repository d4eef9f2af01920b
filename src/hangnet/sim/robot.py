"""The robot in the picture: the gripper at the held vertex and the forearm behind it.

Drawn only: the garment's physics never sees them (config/robot.py says why).
The gripper and forearm are triangle meshes, posed at each trial's held point
and drawn by the camera's z-buffer (sim/raster.py), so the user's own gripper
mesh and the built-in parallel gripper take one path. The built-in one is
boxes, the forearm a 16-sided prism: flat faces, so the z-buffer is exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from hangnet.config import Config
from hangnet.config.robot import (
    APPROACHES,
    MeshGripper,
    ParallelGripper,
    RobotConfig,
    RobotRanges,
)
from hangnet.errors import HangnetError

# The robot's draws come from a stream of their own, so that drawing it leaves
# every other draw of a trial (pin, material, camera) as it was.
ROBOT_STREAM = 0x0B07A4
PRISM_SIDES = 16


@dataclass(frozen=True)
class RobotDraw:
    """One trial's robot: where its arm comes from and how it is sized and turned."""

    approach: str
    tilt_deg: float  # the approach axis tilted this far from its nominal direction
    tilt_azimuth_deg: float  # ... towards this side, about the nominal axis
    roll_deg: float  # the wrist turned about the approach axis
    gripper_scale: float
    forearm_length_m: float
    forearm_thickness_m: float


def draw_robots(cfg: Config, seeds: np.ndarray) -> list[RobotDraw]:
    """Each trial's robot, from its seed: the config's, varied within `randomise`'s ranges."""
    robot, r = cfg.robot, cfg.randomise.robot or RobotRanges()
    draws = []
    for seed in seeds:
        rng = np.random.default_rng([int(seed), ROBOT_STREAM])
        approaches = r.approaches or (robot.approach,)
        approach = approaches[rng.integers(len(approaches))]
        draws.append(
            RobotDraw(
                approach=approach,
                tilt_deg=rng.uniform(*r.approach_tilt_deg),
                tilt_azimuth_deg=rng.uniform(0.0, 360.0),
                roll_deg=robot.wrist_roll_deg + rng.uniform(*r.wrist_roll_deg),
                gripper_scale=rng.uniform(*r.gripper_scale),
                forearm_length_m=robot.forearm_length_m * rng.uniform(*r.forearm_length_scale),
                forearm_thickness_m=robot.forearm_thickness_m
                * rng.uniform(*r.forearm_thickness_scale),
            )
        )
    return draws


def nominal_axis(approach: str, camera_pose: np.ndarray) -> np.ndarray:
    """The unit direction from the held point towards the wrist, in world axes:
    up (`above`), the camera's horizontal right (`side`), or horizontally away
    from the camera (`behind`)."""
    if approach not in APPROACHES:
        raise HangnetError(f"unknown robot approach {approach!r}: use one of {APPROACHES}")
    if approach == "above":
        return np.array([0.0, 0.0, 1.0])
    axis = camera_pose[:3, 0 if approach == "side" else 2].astype(np.float64).copy()
    axis[2] = 0.0
    return axis / np.linalg.norm(axis)


def gripper_frame(draw: RobotDraw, camera_pose: np.ndarray) -> np.ndarray:
    """Rotation [3, 3] from the gripper's frame (x across the jaws, z along the
    approach towards the wrist) to the world's."""
    z = nominal_axis(draw.approach, camera_pose)
    # Across the jaws: the camera's right where it can be (the fingers side by side
    # in the image), else the world's up, made square to the approach.
    ref = camera_pose[:3, 0] if abs(camera_pose[:3, 0] @ z) < 0.9 else np.array([0.0, 0, 1])
    x = ref - (ref @ z) * z
    x /= np.linalg.norm(x)
    frame = np.stack([x, np.cross(z, x), z], 1)
    tilt = _about(frame[:, 2], np.radians(draw.tilt_azimuth_deg)) @ frame[:, 0]
    frame = _about(tilt, np.radians(draw.tilt_deg)) @ frame
    return _about(frame[:, 2], np.radians(draw.roll_deg)) @ frame


def _about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by `angle` radians about the unit `axis` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def box_mesh(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned box lo-hi as 8 vertices and 12 outward triangles."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    verts = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                      for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # fmt: skip
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return verts, np.array(tris, np.int64)


def prism_mesh(z0: float, z1: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A regular prism along z from z0 to z1 about the z axis, with its two caps."""
    angle = np.arange(PRISM_SIDES) * 2 * np.pi / PRISM_SIDES
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1)
    verts = np.concatenate([np.c_[ring, np.full(PRISM_SIDES, z0)],
                            np.c_[ring, np.full(PRISM_SIDES, z1)],
                            [[0, 0, z0], [0, 0, z1]]])  # fmt: skip
    n, tris = PRISM_SIDES, []
    for i in range(n):
        j = (i + 1) % n
        tris += [(i, j, n + j), (i, n + j, n + i), (2 * n, j, i), (2 * n + 1, n + i, n + j)]
    return verts, np.array(tris, np.int64)


def merge(meshes) -> tuple[np.ndarray, np.ndarray]:
    """One mesh of several (vertices, triangles) pairs."""
    verts, tris, offset = [], [], 0
    for v, t in meshes:
        verts.append(v)
        tris.append(t + offset)
        offset += len(v)
    return np.concatenate(verts), np.concatenate(tris)


def parallel_gripper(g: ParallelGripper, scale: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The built-in gripper in its own frame, and how far back its wrist is."""
    (px, py, pz), (fx, fy, fz) = np.array(g.palm_m) * scale, np.array(g.finger_m) * scale
    gap = g.opening_m * scale / 2
    fingers = [box_mesh((gap, -fy / 2, 0.0), (gap + fx, fy / 2, fz)),
               box_mesh((-gap - fx, -fy / 2, 0.0), (-gap, fy / 2, fz))]  # fmt: skip
    palm = box_mesh((-px / 2, -py / 2, fz), (px / 2, py / 2, fz + pz))
    verts, tris = merge([*fingers, palm])
    return verts, tris, fz + pz


@cache
def load_gripper_mesh(path: str, scale: float) -> tuple[np.ndarray, np.ndarray, float]:
    """A gripper mesh file in metres, and its wrist: its highest point along +Z."""
    import trimesh

    if not Path(path).is_file():
        raise HangnetError(f"robot.gripper.path: {path} does not exist: give an OBJ or STL file")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many kinds for a file that is not a mesh
        raise HangnetError(f"robot.gripper.path: {path} is not a triangle mesh ({exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise HangnetError(f"robot.gripper.path: {path} holds no triangles: give an OBJ or STL")
    verts = np.asarray(mesh.vertices, np.float64) * scale
    return verts, np.asarray(mesh.faces, np.int64), float(verts[:, 2].max())


def robot_mesh(robot: RobotConfig, draw: RobotDraw, held: np.ndarray, camera_pose: np.ndarray):
    """The trial's gripper and forearm as one mesh in world axes: vertices [V, 3], triangles."""
    g = robot.gripper
    if isinstance(g, MeshGripper):
        verts, tris, wrist = load_gripper_mesh(g.path, g.scale * draw.gripper_scale)
    else:
        verts, tris, wrist = parallel_gripper(g, draw.gripper_scale)
    parts = [(verts, tris)]
    if draw.forearm_length_m > 0:
        parts.append(prism_mesh(wrist, wrist + draw.forearm_length_m, draw.forearm_thickness_m / 2))
    verts, tris = merge(parts)
    return held + verts @ gripper_frame(draw, camera_pose).T, tris
