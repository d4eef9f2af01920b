"""Whole-array reads of a local Zarr v3 store in the plain layout hangnet writes, without zarr.

`hangnet info` reads a few per-sample arrays whole. Through zarr that costs
its import (about half a second) and about a millisecond per chunk, which is
most of the command's time on a dataset of a few hundred chunks. The plain
layout (docs/dataset.md) is simple enough to read directly: a `zarr.json`
per node, a regular chunk grid, the default chunk keys, and the codecs
`bytes` (little-endian) then optionally `zstd`. Any other layout returns
None, and the caller reads it through zarr.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

PLAIN_CODECS = ("bytes", "zstd")


class DamagedChunk(Exception):
    """A chunk of samples lo..hi-1 that is `what` ("missing" or "unreadable")."""

    def __init__(self, lo: int, hi: int, what: str):
        super().__init__(f"samples {lo}..{hi - 1}: chunk {what}")
        self.lo, self.hi, self.what = lo, hi, what


def group_attrs(path: Path) -> dict | None:
    """The attributes of the Zarr v3 group at `path`, or None if it has no readable zarr.json."""
    meta = _metadata(path)
    if not isinstance(meta, dict) or meta.get("zarr_format") != 3:
        return None
    if meta.get("node_type") != "group":
        return None
    return dict(meta.get("attributes", {}))


def has_array(path: Path) -> bool:
    """Whether `path` holds a Zarr v3 node."""
    return (path / "zarr.json").is_file()


def read_array(path: Path, written: np.ndarray | None = None) -> np.ndarray | None:
    """The whole Zarr v3 array at `path`, or None if it is absent or not in the plain layout.

    Chunks that were never written (zarr skips chunks equal to the fill
    value) read as the fill value, as through zarr; but a chunk holding a
    sample that `written` ([n] bool) marks is there, or DamagedChunk is raised,
    as for a chunk that cannot be decoded.
    """
    meta = _metadata(path)
    layout = None if meta is None else _plain_layout(meta)
    if layout is None:
        return None
    dtype, shape, chunks, separator, compressed = layout
    out = np.full(shape, meta["fill_value"], dtype)
    decode = _zstd_decoder() if compressed else bytes
    grid = [math.ceil(s / c) for s, c in zip(shape, chunks)]
    for index in np.ndindex(*grid):
        key = separator.join(["c", *map(str, index)])
        where = tuple(slice(i * c, min((i + 1) * c, s)) for i, c, s in zip(index, chunks, shape))
        try:
            data = (path / key).read_bytes()
        except FileNotFoundError:
            if written is not None and written[where[0]].any():
                raise DamagedChunk(where[0].start, where[0].stop, "missing") from None
            continue
        try:
            chunk = np.frombuffer(decode(data), dtype).reshape(chunks)
        except Exception:  # noqa: BLE001 - torn, truncated or overwritten bytes
            raise DamagedChunk(where[0].start, where[0].stop, "unreadable") from None
        out[where] = chunk[tuple(slice(0, w.stop - w.start) for w in where)]
    return out


def array_length(path: Path) -> int | None:
    """The first dimension of the Zarr v3 array at `path`, from its metadata; None
    where the metadata is unreadable."""
    try:
        return int(_metadata(path)["shape"][0])
    except (KeyError, IndexError, TypeError, ValueError):
        return None


def stored_chunks(path: Path) -> tuple[int, np.ndarray] | None:
    """(chunk length along samples, [chunks] bool: whether each chunk of samples
    is stored) of the plain array at `path`, from the file names alone; None
    where it is not in the plain layout."""
    meta = _metadata(path)
    layout = None if meta is None else _plain_layout(meta)
    if layout is None:
        return None
    _, shape, chunks, separator, _ = layout
    grid = [math.ceil(s / c) for s, c in zip(shape, chunks)]
    stored = np.zeros(grid[0], bool)
    for index in np.ndindex(*grid):
        if not stored[index[0]]:
            stored[index[0]] = (path / separator.join(["c", *map(str, index)])).is_file()
    return chunks[0], stored


def _metadata(path: Path) -> dict | None:
    """The node's zarr.json at `path`, or None where it is absent or unreadable."""
    try:
        return json.loads((path / "zarr.json").read_text())
    except (OSError, ValueError):
        return None


def _plain_layout(meta):
    """(dtype, shape, chunk shape, key separator, zstd?) of a plain array's metadata, or None."""
    if not isinstance(meta, dict) or meta.get("zarr_format") != 3:
        return None
    if meta.get("node_type") != "array" or meta.get("storage_transformers"):
        return None
    grid, keys = meta.get("chunk_grid", {}), meta.get("chunk_key_encoding", {})
    if grid.get("name") != "regular" or keys.get("name") != "default":
        return None
    codecs = meta.get("codecs", [])
    names = tuple(c.get("name") for c in codecs)
    if names not in (PLAIN_CODECS[:1], PLAIN_CODECS):
        return None
    if codecs[0].get("configuration", {}).get("endian", "little") != "little":
        return None
    fill = meta.get("fill_value")
    if isinstance(fill, str) or not isinstance(fill, int | float):
        return None
    try:
        dtype = np.dtype(meta["data_type"]).newbyteorder("<")
    except (TypeError, KeyError):
        return None
    if dtype.kind not in "biuf":
        return None
    shape = tuple(meta["shape"])
    chunks = tuple(grid.get("configuration", {}).get("chunk_shape", ()))
    if len(chunks) != len(shape):
        return None
    separator = keys.get("configuration", {}).get("separator", "/")
    return dtype, shape, chunks, separator, len(names) == 2


def _zstd_decoder():
    from numcodecs.zstd import Zstd

    return Zstd().decode
