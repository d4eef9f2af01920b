"""The dataset writer: creates a dataset, or reopens a half-written one to finish it,
and writes whole shards of trials and of their re-drops (docs/dataset.md).

Each shard is written data first and `status` last, so that a reader (and a
resumed run) treats a shard killed half way as absent.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hangnet.data.layout import (
    FORMAT,
    GARMENTS,
    MATERIAL_COLUMNS,
    array_specs,
    calibrated_poses,
    config_difference,
    every_sample,
    material_defaults,
)
from hangnet.errors import HangnetError
from hangnet.sim.records import STATUS_EMPTY, TrialBatch

if TYPE_CHECKING:
    import zarr

    from hangnet.config import Config


class DatasetWriter:
    """Creates a dataset, or reopens one written with the same config to finish it."""

    def __init__(self, group: zarr.Group, cfg: Config):
        self.group = group
        self.cfg = cfg
        self.n = group["status"].shape[0]
        self.chunk = group["status"].chunks[0]

    @staticmethod
    def open(path: str | Path, cfg: Config, n: int, attrs: dict, n_vertices: int) -> DatasetWriter:
        """Create `path`, or reopen it when it holds this very dataset, half written."""
        path = Path(path)
        if path.exists() and any(path.iterdir()):
            group = _open_existing_for_resume(path, cfg, n)
            return DatasetWriter(group, cfg)
        import zarr

        # The skeleton is built beside `path` and moved there whole, so that a
        # kill at any moment leaves either no dataset or one that resumes.
        building = path.with_name(path.name + ".creating")
        if building.exists():
            shutil.rmtree(building)  # a killed run's half-built skeleton
        group = zarr.open_group(str(building), mode="w-", zarr_format=3)
        cam = attrs["camera"]
        specs = array_specs(n, cam["height"], cam["width"], n_vertices, cfg.protocol.n_frames,
                            background=cfg.room is not None)  # fmt: skip
        chunk = cfg.generation.chunk_size
        for name, (dtype, shape) in specs.items():
            group.create_array(
                name, shape=shape, chunks=(chunk, *shape[1:]), dtype=dtype, fill_value=0
            )
        group.attrs.update({**attrs, "hangnet_format": FORMAT, "n": n, "garments": GARMENTS,
                            "every_chunk_stored": True})  # fmt: skip
        if path.exists():
            path.rmdir()  # an empty folder given as --out
        os.replace(building, path)
        return DatasetWriter(zarr.open_group(str(path), mode="r+"), cfg)

    def missing(self) -> np.ndarray:
        """Indices of samples not yet written (status 0)."""
        return np.flatnonzero(self.group["status"][:] == STATUS_EMPTY)

    @property
    def path(self) -> str:
        """The dataset's directory (a local store's root)."""
        return str(self.group.store.root)

    def write(self, start: int, batch: TrialBatch, outcomes=None) -> None:
        """Write samples start.. of a shard: data first, `status` last.

        A reader treats status 0 as absent, so a shard killed half way is
        simply written again on resume. `outcomes` (`sim.replicas.Outcomes`)
        are the shard's re-drops, written before its status too.
        """
        with every_chunk_stored():
            self._write(start, batch, outcomes)

    def _write(self, start: int, batch: TrialBatch, outcomes=None) -> None:
        stop = start + len(batch.status)
        for f in fields(batch):
            if f.name not in ("status", "camera_pose", "background_mm", *MATERIAL_COLUMNS):
                self.group[f.name][start:stop] = getattr(batch, f.name)
        if "background_mm" in self.group:  # a config with a room: its images' backgrounds
            self.group["background_mm"][start:stop] = batch.background_mm
        if "camera_pose" in self.group:  # datasets written before the column lack it
            pose = batch.camera_pose
            if pose is None:  # the config's camera took every image
                pose = calibrated_poses(self.group.attrs, stop - start)
            self.group["camera_pose"][start:stop] = pose
        defaults = material_defaults(self.cfg.model_dump())
        for name in MATERIAL_COLUMNS:
            if name in self.group:  # datasets written before the column lack it
                column = getattr(batch, name)
                if column is None:  # the config's material and garment, every trial
                    column = every_sample(defaults[name], stop - start)
                self.group[name][start:stop] = column
        if "garment" in self.group:  # datasets written before the column lack it
            code = GARMENTS.index(self.cfg.garment.kind)
            self.group["garment"][start:stop] = np.full(stop - start, code, np.uint8)
        if outcomes is not None:
            self.write_resim(start, outcomes)
        self.group["status"][start:stop] = batch.status

    def write_resim(self, start: int, outcomes, chosen=None) -> None:
        """Write a shard's re-drop outcomes: counts first, `resim_status` last.

        Only the samples `chosen` ([n] bool, all by default) change; the
        shard's other samples keep what they hold.
        """
        with every_chunk_stored():
            self._write_resim(start, outcomes, chosen)

    def _write_resim(self, start: int, outcomes, chosen=None) -> None:
        stop = start + len(outcomes.ok)
        chosen = np.ones(stop - start, bool) if chosen is None else chosen
        values = {"p_floor_sim": outcomes.p_floor, "resim_ok": outcomes.ok.astype(np.uint8)}
        if outcomes.com_mean is not None:
            values |= {"com_sim_mean": outcomes.com_mean, "com_sim_std": outcomes.com_std}
        values["resim_status"] = np.ones(stop - start, np.uint8)  # last
        for name, new in values.items():
            old = self.group[name][start:stop]
            rows = chosen.reshape(-1, *[1] * (new.ndim - 1))
            self.group[name][start:stop] = np.where(rows, new, old)


def every_chunk_stored():
    """Writes inside store a chunk even where it holds only the fill value, so that a
    chunk file gone missing reads as damage, not as zeros (data/check.py)."""
    import zarr

    return zarr.config.set({"array.write_empty_chunks": True})


def _open_existing_for_resume(path: Path, cfg: Config, n: int) -> zarr.Group:
    import zarr

    try:
        group = zarr.open_group(str(path), mode="r+")
        attrs = dict(group.attrs)
    except Exception:  # noqa: BLE001 - anything unreadable is "something else"
        attrs = {}
    if "hangnet_format" not in attrs:
        raise HangnetError(
            f"{path} exists and is not a hangnet dataset: choose another --out or remove it"
        )
    if attrs["hangnet_format"] != FORMAT:
        raise HangnetError(
            f"{path} is hangnet format {attrs['hangnet_format']}, this version writes {FORMAT}: "
            "choose another --out"
        )
    from hangnet.config import config_from_dict

    # Through the config class, so that keys added since with their defaults
    # (an older dataset stores none of them) do not count as a difference.
    stored = config_from_dict(attrs["config"], source=f"{path} config").to_dict()
    diff = config_difference(stored, cfg.to_dict())
    if diff:
        raise HangnetError(
            f"{path} holds a dataset with another config ({diff}): choose another --out"
        )
    if attrs["n"] != n:
        raise HangnetError(
            f"{path} holds {attrs['n']} samples, not {n}: pass --n {attrs['n']} to resume"
        )
    return group
