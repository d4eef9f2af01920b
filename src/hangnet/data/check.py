"""A dataset that answers for itself: every array it must have, of its length, and
every chunk of its written samples there and readable (docs/dataset.md, 'Damage').

A dataset written by this version stores every chunk of a written shard, even
one that holds only the fill value (`every_chunk_stored`), so that a chunk
file gone missing is damage, not zeros. Older datasets skipped such chunks:
for them only missing arrays, lengths and unreadable chunks can be told.
"""

from __future__ import annotations

import numpy as np

from hangnet.data import plain_zarr
from hangnet.errors import HangnetError

# The arrays of every dataset since format 1; later columns are optional (data/layout.py).
REQUIRED = ("depth_mm", "com", "floor", "pin_vertex", "pin_xyz", "pin_yaw_deg", "seed",
            "status", "settle_s", "verts_release", "verts_final")  # fmt: skip
FIX = "restore it from a copy, or generate it again"
# The re-drops' arrays (data/resim.py) are written after the shards, sample by
# sample as `resim_status` marks: a chunk of them may be absent until then.
RESIM = ("p_floor_sim", "resim_ok", "resim_status", "com_sim_mean", "com_sim_std")


def must_be_stored(ds, name: str) -> np.ndarray | None:
    """The samples whose chunk of array `name` must be stored; None where any chunk
    may be absent. A dataset that stores every chunk holds its written samples'
    chunks (`status` not 0) and the re-drops' wherever they ran (`resim_status`).
    `status` itself: a shard's data without its status is a shard killed half
    way, which the same command writes again; but a split dataset was split once
    every sample was written, so there every status chunk is there."""
    if not ds.attrs.get("every_chunk_stored") or name == "resim_status":
        return None
    if name == "status":
        return np.ones(len(ds), bool) if plain_zarr.has_array(ds.path / "split") else None
    return ds.column("resim_status" if name in RESIM else "status") != 0


def array_names(ds) -> list[str]:
    """The arrays stored, from the folder's names alone (no zarr import)."""
    return sorted(p.name for p in ds.path.iterdir() if plain_zarr.has_array(p))


def damage(ds, read: bool = False) -> list[str]:
    """Every problem of the dataset `ds` (a `data.dataset.Dataset`), one line each,
    naming the array and the samples; [] for a whole dataset. From the metadata
    and the chunks' file names, and with `read` from every chunk's bytes too."""
    stored = array_names(ds)
    problems = [f"array {name!r} is missing" for name in REQUIRED if name not in stored]
    for name in stored:
        length = plain_zarr.array_length(ds.path / name)
        if length is not None and length != len(ds):
            problems.append(f"array {name!r} holds {length} samples, not {len(ds)}")
    if problems:
        return problems
    try:
        problems += _missing_chunks(ds, stored)
    except HangnetError as exc:  # status or resim_status itself unreadable
        return [str(exc)]
    if read:  # each array not named already, every chunk decoded once
        named = {name for name in stored for line in problems if f"{name!r}" in line}
        for name in sorted(set(stored) - named):
            try:
                if plain_zarr.read_array(ds.path / name, must_be_stored(ds, name)) is None:
                    ds[name]  # another layout than hangnet's: zarr decodes it
            except plain_zarr.DamagedChunk as exc:
                problems.append(f"array {name!r}, {exc}")
            except HangnetError as exc:
                problems.append(str(exc))
    return problems


def _missing_chunks(ds, stored: list[str]) -> list[str]:
    """The chunks whose files are gone where `must_be_stored` says they must be there."""
    problems = []
    for name in stored:
        needed = must_be_stored(ds, name)
        chunks = None if needed is None else plain_zarr.stored_chunks(ds.path / name)
        if chunks is None:
            continue
        size, present = chunks
        for i in np.flatnonzero(~present):
            if needed[i * size : (i + 1) * size].any():
                problems.append(_chunk_line(name, i * size, size, len(ds)))
    return problems


def _chunk_line(name: str, lo: int, size: int, n: int) -> str:
    return f"array {name!r}, samples {lo}..{min(lo + size, n) - 1}: chunk missing"


def read_rows(array, name: str, lo: int, hi: int, path) -> np.ndarray:
    """Samples lo..hi-1 of the zarr `array` (named `name`, of the dataset at `path`);
    an undecodable chunk is a HangnetError naming them, not zarr's codec error."""
    try:
        return array[lo:hi]
    except Exception:  # noqa: BLE001 - any codec's failure on torn bytes
        hi = min(hi, array.shape[0])
        raise HangnetError(
            f"{path} is damaged: array {name!r}, samples {lo}..{hi - 1}: chunk unreadable; {FIX}"
        ) from None


def check(ds, read: bool = False) -> None:
    """A HangnetError naming the first problem (and how many more) of a damaged dataset."""
    problems = damage(ds, read)
    if problems:
        more = f" (and {len(problems) - 1} more: hangnet check)" if len(problems) > 1 else ""
        raise HangnetError(f"{ds.path} is damaged: {problems[0]}{more}; {FIX}")
