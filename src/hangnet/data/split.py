"""The split writer: stratified train/val/test splits, stored in the dataset
(docs/dataset.md, 'Splits'; the codes are `data.layout`'s, the reader `data.dataset.split_indices`).

Paper, section 4.1.2: 20 % of the samples are held out for test, then 20 % of
the rest for validation, each stratified on the `floor` label so every split
keeps the dataset's hang/floor proportion. Failed samples belong to no split.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import zarr

from hangnet.data.dataset import Dataset
from hangnet.data.layout import NO_SPLIT, TEST, TRAIN, VAL
from hangnet.data.writer import every_chunk_stored
from hangnet.errors import HangnetError
from hangnet.outputs import say
from hangnet.sim.records import STATUS_EMPTY, STATUS_OK


def stratified_split(
    floor: np.ndarray, ok: np.ndarray, seed: int, test_frac: float = 0.2, val_frac: float = 0.2
) -> np.ndarray:
    """uint8 split code per sample: each class is shuffled and cut on its own."""
    if not (0 <= test_frac < 1 and 0 <= val_frac < 1):
        raise HangnetError(f"split fractions must lie in [0, 1) (got {test_frac}, {val_frac})")
    rng = np.random.default_rng(seed)
    split = np.full(len(floor), NO_SPLIT, dtype=np.uint8)
    for label in (0, 1):
        members = rng.permutation(np.flatnonzero(ok & (floor == label)))
        n_test = round(test_frac * len(members))
        n_val = round(val_frac * (len(members) - n_test))
        split[members[:n_test]] = TEST
        split[members[n_test : n_test + n_val]] = VAL
        split[members[n_test + n_val :]] = TRAIN
    return split


def write_split(
    path: str | Path, seed: int = 0, test_frac: float = 0.2, val_frac: float = 0.2
) -> np.ndarray:
    """Compute the split of a finished dataset and store it as `split` + attributes."""
    ds = Dataset(path)
    status = ds.status
    unwritten = int((status == STATUS_EMPTY).sum())
    if unwritten:
        raise HangnetError(
            f"{path} has {unwritten} unwritten samples: finish it (rerun the same "
            "hangnet generate command) before splitting"
        )
    if not (status == STATUS_OK).any():
        raise HangnetError(
            f"{path} has no ok samples: all {len(status)} trials failed (never static or "
            "exploded), so there is nothing to split; see hangnet info"
        )
    split = stratified_split(ds["floor"], status == STATUS_OK, seed, test_frac, val_frac)
    if "split" in ds and not np.array_equal(ds["split"], split):
        say(f"replacing the split of {path} (seed {ds.attrs.get('split_seed')} -> {seed}): "
            "models trained on the old one will see test samples they trained on")  # fmt: skip
    group = zarr.open_group(str(path), mode="r+")
    chunk = group["status"].chunks[0]
    group.create_array("split", shape=split.shape, dtype="uint8", chunks=(chunk,), overwrite=True)
    with every_chunk_stored():
        group["split"][:] = split
    group.attrs.update(
        {"split_seed": int(seed), "split_fractions": {"test": test_frac, "val": val_frac}}
    )
    return split
