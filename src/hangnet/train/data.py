"""A dataset's splits, loaded into memory once and preprocessed.

Training reads every image ten times or more; re-reading and decompressing
Zarr chunks per batch would cost more than the network. 9,600 images of
240 x 240 float32 take 2.2 GB, which fits. One pass over the arrays both
extracts the splits and hashes the content, so a model can name exactly the
data it was trained on.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hangnet.data.dataset import Dataset
from hangnet.data.preprocess import preprocess_depth
from hangnet.data.split import SPLIT_NAMES, split_indices
from hangnet.errors import HangnetError

HASHED = ("depth_mm", "com", "floor", "status", "split")  # what a model's result depends on
BLOCK = 512  # samples per read: a multiple of any chunk length the generator writes


@dataclass
class Split:
    """One split in memory: preprocessed images and the labels the tasks need."""

    index: np.ndarray  # sample indices in the dataset
    images: np.ndarray  # float32 [N, H, W] in [0, 1]
    floor: np.ndarray  # uint8 [N]
    com: np.ndarray  # float32 [N, 51, 3]
    pin_xyz: np.ndarray  # float32 [N, 3]

    def __len__(self) -> int:
        return len(self.index)


@dataclass
class LoadedData:
    path: Path
    content_hash: str
    input_hw: tuple[int, int]
    n_frames: int
    frame_dt_s: float
    split_seed: int | None
    splits: dict[str, Split]

    def describe(self) -> dict:
        return {
            "path": str(self.path),
            "content_hash": self.content_hash,
            "split_seed": self.split_seed,
            "sizes": {name: len(s) for name, s in self.splits.items()},
            "floor_rate": {
                name: float(s.floor.mean()) if len(s) else None for name, s in self.splits.items()
            },
        }


def load_splits(path: str | Path, names: tuple[str, ...] = ("train", "val", "test")) -> LoadedData:
    """Read the named splits of a split dataset (refusing one without a split)."""
    ds = Dataset(path)
    indices = {name: split_indices(ds, name) for name in names}
    group = ds.group
    n = len(ds)
    digest = hashlib.sha256()
    images = {name: [] for name in names}
    for start in range(0, n, BLOCK):
        stop = min(n, start + BLOCK)
        block = {key: group[key][start:stop] for key in HASHED}
        for key in HASHED:
            digest.update(key.encode())
            digest.update(np.ascontiguousarray(block[key]).tobytes())
        for name, idx in indices.items():
            inside = idx[(idx >= start) & (idx < stop)] - start
            images[name].append(preprocess_depth(block["depth_mm"][inside]))
    com, floor, pin = ds["com"], ds["floor"], ds["pin_xyz"]
    splits = {
        name: Split(idx, np.concatenate(images[name]), floor[idx], com[idx], pin[idx])
        for name, idx in indices.items()
    }
    h, w = group["depth_mm"].shape[1:]
    return LoadedData(
        path=Path(path).resolve(),
        content_hash=digest.hexdigest(),
        input_hw=(int(h), int(w)),
        n_frames=int(ds.attrs["n_frames"]),
        frame_dt_s=float(ds.attrs["frame_dt_s"]),
        split_seed=ds.attrs.get("split_seed"),
        splits=splits,
    )


def require_nonempty(data: LoadedData, name: str) -> Split:
    if name not in SPLIT_NAMES or name not in data.splits:
        raise HangnetError(f"split {name!r} was not loaded")
    split = data.splits[name]
    if len(split) == 0:
        raise HangnetError(f"{data.path}: the {name} split is empty; re-split with other fractions")
    return split
