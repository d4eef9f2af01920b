"""The dataset's format: its number, its arrays and attributes, the split codes,
and what the columns that older datasets lack hold for every sample (docs/dataset.md).

The writer, the reader and the split writer all follow it; it imports
neither zarr nor the config's pydantic models, so that `hangnet info` stays light.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from hangnet.config import Config

FORMAT = 1
# The `garment` column's codes: the config's garment.kind, one per sample.
GARMENTS = ("towel", "mesh", "tshirt", "shorts")
# The `split` column's codes (docs/dataset.md, 'Splits').
TRAIN, VAL, TEST = 0, 1, 2
NO_SPLIT = 255  # failed samples: kept on disk, never trained or evaluated on
SPLIT_NAMES = {"train": TRAIN, "val": VAL, "test": TEST}


def array_specs(n: int, height: int, width: int, n_vertices: int, n_frames: int,
                background: bool = False) -> dict:  # fmt: skip
    """name -> (dtype, shape) of every per-sample array; with `background`, also each
    trial's background image (a config with a room)."""
    optional = {"background_mm": ("uint16", (n, height, width))} if background else {}
    return optional | {
        "depth_mm": ("uint16", (n, height, width)),
        "com": ("float32", (n, n_frames, 3)),
        "floor": ("uint8", (n,)),
        "pin_vertex": ("int32", (n,)),
        "pin_xyz": ("float32", (n, 3)),
        "pin_yaw_deg": ("float32", (n,)),
        "seed": ("uint64", (n,)),
        "status": ("uint8", (n,)),
        "settle_s": ("float32", (n,)),
        "verts_release": ("float16", (n, n_vertices, 3)),
        "verts_final": ("float16", (n, n_vertices, 3)),
        "garment": ("uint8", (n,)),
        "camera_pose": ("float32", (n, 4, 4)),
        "compliance_scale": ("float32", (n, 2)),
        "friction": ("float32", (n,)),
        "thickness_m": ("float32", (n,)),
        "garment_size_m": ("float32", (n, 2)),
    }


# The per-sample columns of each trial's material, written past the older columns.
MATERIAL_COLUMNS = ("compliance_scale", "friction", "thickness_m", "garment_size_m")


def dataset_attrs(cfg: Config, camera_attrs: dict) -> dict:
    """The group attributes a new dataset starts with: version, config, camera, protocol."""
    from hangnet.version import __version__

    return {
        "hangnet_version": __version__,
        "config": json.loads(json.dumps(cfg.to_dict())),
        "camera": camera_attrs,
        "frame_dt_s": cfg.protocol.frame_dt_s,
        "n_frames": cfg.protocol.n_frames,
        "floor_threshold_m": cfg.protocol.floor_threshold_m,
    }


def config_difference(a: dict, b: dict, prefix: str = "") -> str | None:
    """The first key where two nested config dicts differ, as 'key: a vs b'."""
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            found = config_difference(va, vb, f"{prefix}{key}.")
            if found:
                return found
        elif va != vb:
            return f"{prefix}{key}: {va!r} on disk vs {vb!r} requested"
    return None


def calibrated_poses(attrs, n: int) -> np.ndarray:
    """The dataset's `camera` attribute's pose, once for each of n samples [n, 4, 4]."""
    pose = np.asarray(attrs["camera"]["world_from_camera"], np.float32)
    return np.broadcast_to(pose, (n, 4, 4)).copy()


def material_defaults(config: dict) -> dict[str, np.ndarray]:
    """Each of MATERIAL_COLUMNS' value for one sample of the config's own material
    and garment (float32): what a dataset written before the column, or a
    batch that leaves it out, holds for every sample."""
    material, garment = config["material"], config["garment"]
    values = {
        "compliance_scale": (1.0, 1.0),
        "friction": material["friction"],
        "thickness_m": material["thickness_m"],
        "garment_size_m": (garment["width_m"], garment["height_m"]),
    }
    return {name: np.asarray(value, np.float32) for name, value in values.items()}


def every_sample(value: np.ndarray, n: int) -> np.ndarray:
    """`value` repeated for each of n samples, as a writable array."""
    return np.broadcast_to(value, (n, *value.shape)).copy()
