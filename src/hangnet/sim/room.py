"""The room behind the hanger: walls, a table and boxes, drawn per trial, never simulated.

Everything stands behind the hanger as the camera sees it, and behind the
held garment: each wall, table and box is pushed back, if need be, until it
stands `CLEARANCE_M` beyond the garment's farthest vertex at the photograph,
so that nothing of the room cuts through the garment in the image. The fall
is not simulated against the room (config/robot.py).

Shapes are packed as sim/raycast.py's rows and drawn by its ray caster.
"""

from __future__ import annotations

import math

import numpy as np

from hangnet.config import Config
from hangnet.sim.raycast import scene_arrays
from hangnet.sim.world import World

ROOM_STREAM = 0x2005A1
CLEARANCE_M = 0.05
TABLE = {"size_m": (0.8, 0.5), "height_m": 0.72, "top_m": 0.03, "leg_m": 0.04}


def horizontal_view(camera_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The camera's viewing direction and its right, both made horizontal and unit."""
    out = []
    for column in (2, 0):
        v = camera_pose[:3, column].astype(np.float64).copy()
        v[2] = 0.0
        out.append(v / np.linalg.norm(v))
    return out[0], out[1]


def box_row(center, half, rotation: np.ndarray) -> np.ndarray:
    """A box as raycast's row: centre, half extents, rotation row by row, bounding radius."""
    return np.array([*center, *half, *rotation.ravel(), math.sqrt(sum(h * h for h in half))])


def yaw(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def fixed_room(cfg: Config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`room.primitives` as raycast's rows."""
    from hangnet.config.scene import SceneConfig

    return scene_arrays(World.from_config(SceneConfig(primitives=cfg.room.primitives)))


def drawn_room(cfg: Config, seed: int, garment: np.ndarray, camera_pose: np.ndarray):
    """One trial's room as raycast's rows (planes, capsules, boxes), drawn from its
    seed and placed behind the held garment's vertices `garment` [V, 3]."""
    room = cfg.room
    rng = np.random.default_rng([int(seed), ROOM_STREAM])
    forward, right = horizontal_view(camera_pose)
    planes, boxes = [], []
    # Every draw is made whether its item appears or not, so that turning one
    # kind off leaves the others' places as they were.
    wall = rng.random() < room.wall_probability
    distance, angle = rng.uniform(*room.wall_distance_m), rng.uniform(*room.wall_angle_deg)
    if wall:
        normal = -(yaw(angle) @ forward)
        far = float(np.max(garment @ -normal)) + CLEARANCE_M
        planes.append([*(-normal * max(distance, far)), *normal])
    table = rng.random() < room.table_probability
    depth = rng.uniform(*room.clutter_distance_m)
    across = rng.uniform(-0.5, 0.5) * room.clutter_spread_m
    turn = rng.uniform(-20, 20)
    if table:
        boxes += table_rows(forward, right, depth, across, turn, garment)
    n_boxes = int(rng.integers(room.boxes[0], room.boxes[1] + 1))
    for k in range(room.boxes[1]):
        size = rng.uniform(*room.box_size_m, 3)
        along = rng.uniform(*room.clutter_distance_m)
        side = rng.uniform(-0.5, 0.5) * room.clutter_spread_m
        turn_box, lift = rng.uniform(0, 90), rng.uniform(*room.box_lift_m)
        if k < n_boxes:
            boxes.append(standing_box(forward, right, (along, side, lift), size, turn_box, garment))
    return (np.array(planes, np.float64).reshape(-1, 6), np.zeros((0, 7)),
            np.array(boxes, np.float64).reshape(-1, 16))  # fmt: skip


def behind(forward: np.ndarray, depth: float, reach: float, garment: np.ndarray) -> float:
    """`depth` along `forward`, or farther: `reach` (the item's half depth) and the
    clearance beyond the garment's farthest vertex."""
    return max(depth, float(np.max(garment @ forward)) + CLEARANCE_M + reach)


def standing_box(forward, right, where, size, turn: float, garment) -> np.ndarray:
    """A box `where` (along the view, across it, its bottom's height) behind the bar."""
    half = size / 2
    depth = behind(forward, where[0], float(np.hypot(half[0], half[1])), garment)
    center = forward * depth + right * where[1]
    center[2] = where[2] + half[2]
    heading = math.degrees(math.atan2(forward[1], forward[0])) + turn
    return box_row(center, half, yaw(heading))


def table_rows(forward, right, depth, across, turn: float, garment) -> list[np.ndarray]:
    """A table: its top and four legs, its long side across the view."""
    (w, d), h, top, leg = TABLE["size_m"], TABLE["height_m"], TABLE["top_m"], TABLE["leg_m"]
    depth = behind(forward, depth, math.hypot(w, d) / 2, garment)
    heading = math.degrees(math.atan2(forward[1], forward[0])) + 90 + turn
    rotation = yaw(heading)
    centre = forward * depth + right * across
    rows = [box_row((centre[0], centre[1], h - top / 2), (w / 2, d / 2, top / 2), rotation)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            offset = rotation @ np.array([sx * (w / 2 - leg), sy * (d / 2 - leg), 0.0])
            rows.append(box_row((centre[0] + offset[0], centre[1] + offset[1], (h - top) / 2),
                                (leg / 2, leg / 2, (h - top) / 2), rotation))  # fmt: skip
    return rows
