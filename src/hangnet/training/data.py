"""A dataset's splits for training and evaluation, streamed from Zarr.

Labels (floor, CoM trajectories, pins, re-drop probabilities) are small and
held in memory; images are read from the Zarr array as they are needed, a
block of chunks at a time, so memory stays flat whatever the dataset's size
(100,000 images of 240 x 240 would be 23 GB as float32). An epoch visits the
samples in a chunk-local random order (`epoch_order`): Zarr decompresses
whole chunks, so a fully random order would decompress a chunk per image.
The next block is read in a background thread while the current one trains.

Loading a split also hashes the arrays a model's result depends on, in one
streamed pass, so a model can name exactly the data it was trained on.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hangnet.data.check import check, read_rows
from hangnet.data.dataset import Dataset, split_indices
from hangnet.data.layout import SPLIT_NAMES
from hangnet.data.preprocess import InputTransform, preprocess_depth
from hangnet.data.scene import BackgroundSwap, image_mirror_symmetric
from hangnet.data.sensors import apply_sensor
from hangnet.data.sensors import sensor as sensor_model
from hangnet.errors import HangnetError

HASHED = ("depth_mm", "com", "floor", "status", "split")  # what a model's result depends on
HASH_BLOCK = 1024  # samples per read while hashing
# Chunks whose samples are shuffled together in an epoch: 16 chunks of 64 are
# 1,024 images (118 MB of uint16 at 240 x 240) in memory at a time, twice
# that with the next block being read.
BLOCK_CHUNKS = 16


class ArrayImages:
    """Images already in memory: float32 [N, H, W] in [0, 1], one per split position."""

    def __init__(self, images: np.ndarray, chunk: int = 64):
        self.images, self.chunk = images, chunk

    def __len__(self) -> int:
        return len(self.images)

    def chunk_ids(self) -> np.ndarray:
        return np.arange(len(self.images)) // self.chunk

    def read(self, positions: np.ndarray, epoch: int = 0) -> np.ndarray:
        return self.images[positions]


@dataclass(frozen=True)
class SensorNoise:
    """A sensor model applied to images as they are read (data/sensors.py)."""

    model: object  # data.sensors.SensorModel
    camera: dict
    seed: int = 0


class ZarrImages:
    """A split's images in a dataset's `depth_mm` array, preprocessed as they are read,
    through a sensor model where `noise` is given (its draw new in each epoch), then
    aligned to the calibrated camera where `align` (a `models.reproject.ViewAligner`)
    is given, then through a model's input transform where `transform` is given."""

    def __init__(
        self,
        array,
        index: np.ndarray,
        noise: SensorNoise | None = None,
        transform: InputTransform | None = None,
        align=None,
        background=None,
    ):
        self.array, self.index, self.noise, self.transform = array, index, noise, transform
        self.align, self.background = align, background
        self.chunk = array.chunks[0]
        self.path = array.store.root if hasattr(array.store, "root") else "the dataset"

    def __len__(self) -> int:
        return len(self.index)

    def chunk_ids(self) -> np.ndarray:
        """The dataset chunk of each split position."""
        return self.index // self.chunk

    def read(self, positions: np.ndarray, epoch: int = 0) -> np.ndarray:
        """Preprocessed images of split positions (ascending), reading each chunk once."""
        wanted = self.index[positions]
        out = []
        for chunk in np.unique(wanted // self.chunk):
            start = int(chunk) * self.chunk
            block = read_rows(self.array, "depth_mm", start, start + self.chunk, self.path)
            inside = wanted[(wanted >= start) & (wanted < start + self.chunk)] - start
            depth = block[inside]
            if self.noise is not None:
                n = self.noise
                depth = apply_sensor(n.model, depth, start + inside, n.camera, n.seed, epoch)
            if self.background is not None:  # a `data.scene.BackgroundSwap`
                depth = self.background(depth, start + inside, epoch)
            if self.align is not None:
                depth = self.align(depth, start + inside)
            images = preprocess_depth(depth)
            out.append(images if self.transform is None else self.transform(images))
        if out:
            return np.concatenate(out)
        hw = self.array.shape[1:] if self.transform is None else self.transform.input_hw
        return np.zeros((0, *hw), np.float32)


@dataclass
class Split:
    """One split: its labels in memory, its images read on demand."""

    index: np.ndarray  # sample indices in the dataset, ascending
    images: ArrayImages | ZarrImages
    floor: np.ndarray  # uint8 [N]
    com: np.ndarray  # float32 [N, 51, 3]
    pin_xyz: np.ndarray  # float32 [N, 3]
    p_floor_sim: np.ndarray | None = None  # float32 [N], where the dataset has re-drops
    pin_vertex: np.ndarray | None = None  # int32 [N]

    def __len__(self) -> int:
        return len(self.index)

    def head(self, n: int) -> Split:
        """The split's first n samples in index order (samples are independent draws, so
        any n of them are a random subset), images still read on demand."""

        def first(a):
            return None if a is None else a[:n]

        images = self.images
        if isinstance(images, ZarrImages):
            images = ZarrImages(images.array, images.index[:n], images.noise, images.transform,
                                images.align)  # fmt: skip
        else:
            images = ArrayImages(images.images[:n], images.chunk)
        return Split(self.index[:n], images, self.floor[:n], self.com[:n], self.pin_xyz[:n],
                     first(self.p_floor_sim), first(self.pin_vertex))  # fmt: skip

    def subset(self, positions: np.ndarray) -> Split:
        """The split's samples at `positions`, images loaded into memory."""
        positions = np.sort(np.asarray(positions))

        def pick(a):
            return None if a is None else a[positions]

        return Split(self.index[positions], ArrayImages(self.images.read(positions)),
                     self.floor[positions], self.com[positions], self.pin_xyz[positions],
                     pick(self.p_floor_sim), pick(self.pin_vertex))  # fmt: skip


def epoch_order(split: Split, seed: int, epoch: int) -> np.ndarray:
    """Split positions in epoch `epoch`'s order: chunk-local, random, reproducible.

    The chunks are shuffled, then cut into blocks of BLOCK_CHUNKS; the
    samples of each block are shuffled together. All draws come from
    `default_rng([seed, epoch])`.
    """
    rng = np.random.default_rng([seed, epoch])
    chunk_of = split.images.chunk_ids()
    chunks = rng.permutation(np.unique(chunk_of))
    order = []
    for start in range(0, len(chunks), BLOCK_CHUNKS):
        members = np.flatnonzero(np.isin(chunk_of, chunks[start : start + BLOCK_CHUNKS]))
        order.append(rng.permutation(members))
    return np.concatenate(order) if order else np.zeros(0, np.int64)


def batches(split: Split, order: np.ndarray, batch_size: int, epoch: int = 0) -> Iterator[tuple]:
    """(positions, images) for consecutive batches of `order`, positions ascending.

    Images are read a block of batches at a time (as many samples as
    BLOCK_CHUNKS chunks hold), the next block in a background thread.
    `epoch` seeds a sensor model's noise.
    """
    block = max(batch_size, BLOCK_CHUNKS * getattr(split.images, "chunk", 64))
    block -= block % batch_size
    starts = range(0, len(order), block)

    def load(start):
        positions = order[start : start + block]
        ascending = np.sort(positions)
        images = split.images.read(ascending, epoch)
        return positions, dict(zip(ascending.tolist(), images))

    with ThreadPoolExecutor(1) as reader:
        pending = reader.submit(load, 0) if len(order) else None
        for start in starts:
            positions, images = pending.result()
            if start + block < len(order):
                pending = reader.submit(load, start + block)
            for b in range(0, len(positions), batch_size):
                idx = np.sort(positions[b : b + batch_size])
                yield idx, np.stack([images[i] for i in idx.tolist()])


def in_order(split: Split, size: int = 512) -> Iterator[tuple]:
    """(positions, images) over the whole split in index order, `size` at a time."""
    return batches(split, np.arange(len(split)), size)


@dataclass
class LoadedData:
    path: Path
    content_hash: str
    input_hw: tuple[int, int]
    n_frames: int
    frame_dt_s: float
    split_seed: int | None
    splits: dict[str, Split]
    # Whether a flipped image is the image of the mirror trial (data/scene.py).
    mirror_symmetric: bool = False
    camera: dict | None = None  # the dataset's camera attribute
    config: dict | None = None  # the dataset's generation config
    dataset: Dataset | None = None  # the dataset itself, opened once for the whole run

    def transformed(self, transform: InputTransform) -> LoadedData:
        """The same splits, their images read through `transform` (a network's input)."""
        if transform.is_identity:
            return self
        splits = {}
        for name, split in self.splits.items():
            images = split.images
            images = ZarrImages(images.array, images.index, images.noise, transform)
            splits[name] = replace(split, images=images)
        return replace(self, splits=splits)

    def describe(self) -> dict:
        return {
            "path": str(self.path),
            "config": self.config,
            "content_hash": self.content_hash,
            "split_seed": self.split_seed,
            "sizes": {name: len(s) for name, s in self.splits.items()},
            "floor_rate": {
                name: float(s.floor.mean()) if len(s) else None for name, s in self.splits.items()
            },
        }


def content_hash(ds: Dataset) -> str:
    """SHA-256 of the arrays in HASHED, read HASH_BLOCK samples at a time."""
    digest = hashlib.sha256()
    for start in range(0, len(ds), HASH_BLOCK):
        for key in HASHED:
            digest.update(key.encode())
            block = read_rows(ds.group[key], key, start, start + HASH_BLOCK, ds.path)
            digest.update(np.ascontiguousarray(block).tobytes())
    return digest.hexdigest()


def soft_targets(ds: Dataset, index: np.ndarray, floor: np.ndarray, name: str) -> np.ndarray:
    """p_floor_sim of split `name`'s samples `index` as training targets.

    A sample whose copies all failed (re-dropped, yet no p_floor_sim) keeps
    its observed label: rerunning `hangnet resim` would not give it one. A
    sample not re-dropped yet is refused.
    """
    if "p_floor_sim" in ds.group:
        p = ds["p_floor_sim"][index]
        all_failed = ~np.isfinite(p) & (ds["resim_status"][index] == 1)
        p = np.where(all_failed, floor.astype(np.float32), p).astype(np.float32)
    else:
        p = np.full(len(index), np.nan, np.float32)
    missing = int((~np.isfinite(p)).sum())
    if missing:
        raise HangnetError(
            f"{ds.path} has no p_floor_sim for {missing} {name} samples, which "
            f"--soft-labels needs: run `hangnet resim {ds.path}` first"
        )
    return p


def load_splits(
    path: str | Path | Dataset,
    names: tuple[str, ...] = ("train", "val", "test"),
    sensor: str = "ideal",
    noise_seed: int = 0,
    align_camera: bool = False,
    background: bool = False,
) -> LoadedData:
    """The named splits of a split dataset (its path, or the dataset already open),
    refusing one without a split, their images through the named sensor model
    (data/sensors.py); with `background`, what stands behind each garment and robot
    (each trial's stored background) replaced by the dataset's empty scene
    (`data.scene.BackgroundSwap`; a dataset without a room is left as it is);
    with `align_camera`, each then aligned from its own camera pose to the
    calibrated one."""
    model = sensor_model(sensor)
    ds = path if isinstance(path, Dataset) else Dataset(path)
    check(ds)  # a chunk gone missing would read as zeros through zarr
    noise = None if sensor == "ideal" else SensorNoise(model, ds.attrs["camera"], noise_seed)
    align = _aligner(ds, model) if align_camera else None
    swap = None
    if background and "background_mm" in ds.group:  # elsewhere the empty scene is behind
        from hangnet.data.sensors import garment_margin

        swap = BackgroundSwap(ds, garment_margin(model, ds.attrs["camera"])[0], noise)
    indices = {name: split_indices(ds, name) for name in names}
    com, floor, pin, vertex = ds["com"], ds["floor"], ds["pin_xyz"], ds["pin_vertex"]
    sim = ds["p_floor_sim"] if "p_floor_sim" in ds.group else None
    depth = ds.group["depth_mm"]
    splits = {
        name: Split(
            idx,
            ZarrImages(depth, idx, noise, align=align, background=swap),
            floor[idx],
            com[idx],
            pin[idx],
            None if sim is None else sim[idx],
            vertex[idx],
        )  # fmt: skip
        for name, idx in indices.items()
    }
    h, w = depth.shape[1:]
    return LoadedData(
        path=ds.path.resolve(),
        content_hash=content_hash(ds),
        input_hw=(int(h), int(w)),
        n_frames=int(ds.attrs["n_frames"]),
        frame_dt_s=float(ds.attrs["frame_dt_s"]),
        split_seed=ds.attrs.get("split_seed"),
        splits=splits,
        mirror_symmetric=image_mirror_symmetric(ds),
        camera=ds.attrs["camera"],
        config=ds.attrs["config"],
        dataset=ds,
    )


def _aligner(ds: Dataset, sensor_model):
    """A ViewAligner for the dataset's camera poses, its garment margin the sensor's."""
    from hangnet.data.sensors import garment_margin
    from hangnet.models.reproject import ViewAligner

    margin_mm, _ = garment_margin(sensor_model, ds.attrs["camera"])
    return ViewAligner(ds.attrs["config"], ds.camera_poses(), margin_mm / 1000)


def require_nonempty(data: LoadedData, name: str) -> Split:
    if name not in SPLIT_NAMES or name not in data.splits:
        raise HangnetError(f"split {name!r} was not loaded")
    split = data.splits[name]
    if len(split) == 0:
        raise HangnetError(f"{data.path}: the {name} split is empty; re-split with other fractions")
    return split
