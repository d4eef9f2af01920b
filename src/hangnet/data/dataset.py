"""The dataset reader: one Zarr v3 group per dataset, described in docs/dataset.md.

`Dataset` reads one, and `split_indices` its splits; `data/writer.py` writes
one, after `data/layout.py`. The format is self-describing: the group's
attributes hold the format number, the full generation config and the camera,
so plain `zarr` can open it without hangnet.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hangnet.data import plain_zarr
from hangnet.data.check import FIX, check, must_be_stored
from hangnet.data.describe import dataset_info
from hangnet.data.layout import (
    FORMAT,
    GARMENTS,
    SPLIT_NAMES,
    calibrated_poses,
    every_sample,
    material_defaults,
)
from hangnet.errors import HangnetError
from hangnet.sim.records import STATUS_EMPTY, STATUS_FAILED, STATUS_OK

if TYPE_CHECKING:
    import zarr

    from hangnet.config import Config


class Dataset:
    """Read access to a dataset; arrays load lazily through `dataset[name]`.

    Opening one reads only its attributes. The Zarr group (`group`) and the
    validated config (`config`) are made on first use, and whole arrays in
    the plain layout are read without zarr (data/plain_zarr.py), so that
    `hangnet info` imports neither zarr nor the config's pydantic models.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise HangnetError(f"dataset {self.path} does not exist")
        self._group = None
        self._config: Config | None = None
        self._columns: dict[str, np.ndarray] = {}
        attrs = plain_zarr.group_attrs(self.path)
        self._plain = attrs is not None
        if not self._plain:  # not a plain Zarr v3 group: let zarr read it, or say why not
            attrs = dict(self.group.attrs)
        self.attrs = attrs
        fmt = self.attrs.get("hangnet_format")
        if fmt is None:
            raise HangnetError(
                f"{self.path} is not a hangnet dataset (no hangnet_format attribute)"
            )
        if fmt != FORMAT:
            raise HangnetError(
                f"{self.path} is hangnet format {fmt}; this version reads format {FORMAT}: "
                "regenerate it with this version"
            )

    @property
    def group(self) -> zarr.Group:
        """The dataset's Zarr group, opened read-only on first use."""
        if self._group is None:
            import zarr

            try:
                self._group = zarr.open_group(str(self.path), mode="r")
            except Exception as exc:  # noqa: BLE001
                raise HangnetError(
                    f"{self.path} is not a hangnet dataset (no readable Zarr group: {exc})"
                ) from None
        return self._group

    @property
    def config(self) -> Config:
        """The generation config, validated on first use."""
        if self._config is None:
            from hangnet.config import config_from_dict

            self._config = config_from_dict(self.attrs["config"], source=f"{self.path} config")
        return self._config

    def __getitem__(self, name: str) -> np.ndarray:
        """The whole array `name`; a missing array or a missing or unreadable chunk
        of written samples is a HangnetError naming them (data/check.py)."""
        if name not in self:
            raise HangnetError(f"{self.path} is damaged: array {name!r} is missing; {FIX}")
        try:
            whole = plain_zarr.read_array(self.path / name, must_be_stored(self, name))
        except plain_zarr.DamagedChunk as exc:
            raise HangnetError(f"{self.path} is damaged: array {name!r}, {exc}; {FIX}") from None
        if whole is None:
            whole = self.group[name][:]
        if len(whole) != len(self):
            raise HangnetError(f"{self.path} is damaged: array {name!r} holds {len(whole)} "
                               f"samples, not {len(self)}; {FIX}")  # fmt: skip
        return whole

    def __contains__(self, name: str) -> bool:
        if self._plain:  # every node of a v3 store has its zarr.json
            return plain_zarr.has_array(self.path / name)
        return name in self.group

    def __len__(self) -> int:
        return int(self.attrs["n"])

    @property
    def status(self) -> np.ndarray:
        return self.column("status")

    def column(self, name: str) -> np.ndarray:
        """The array `name`, read once for this open dataset: `status` and
        `resim_status`, which the check and the other arrays' reads consult."""
        if name not in self._columns:
            self._columns[name] = self[name]
        return self._columns[name]

    def camera_poses(self) -> np.ndarray:
        """Each sample's camera pose [N, 4, 4] (world from camera): the `camera_pose`
        column, or the dataset's camera for a dataset written before it."""
        if "camera_pose" in self:
            return self["camera_pose"]
        return calibrated_poses(self.attrs, len(self))

    def compliance_scales(self) -> np.ndarray:
        """Each sample's factors [N, 2] on its material's stretch (and shear) and bend
        compliances: the `compliance_scale` column, or ones for a dataset written
        before it."""
        return self._material_column("compliance_scale")

    def frictions(self) -> np.ndarray:
        """Each sample's friction coefficient [N] against the scene: the `friction`
        column, or the config's material's for a dataset written before it."""
        return self._material_column("friction")

    def garment_sizes(self) -> np.ndarray:
        """Each sample's garment width and height [N, 2], m: the `garment_size_m` column,
        or the config's garment's for a dataset written before it."""
        return self._material_column("garment_size_m")

    def thicknesses(self) -> np.ndarray:
        """Each sample's contact thickness [N] against the scene, m: the `thickness_m`
        column, or the config's material's for a dataset written before it."""
        return self._material_column("thickness_m")

    def _material_column(self, name: str) -> np.ndarray:
        if name in self:
            return self[name]
        return every_sample(material_defaults(self.attrs["config"])[name], len(self))

    def garments(self) -> np.ndarray:
        """Each sample's garment kind [N] (str): the `garment` column, or the config's
        garment for a dataset written before the column."""
        if "garment" in self:
            names = self.attrs.get("garments", GARMENTS)
            return np.asarray(names)[self["garment"]]
        return np.full(len(self), self.attrs["config"]["garment"].get("kind", "towel"))

    @property
    def arrays(self) -> list[str]:
        """The names of the arrays stored (docs/dataset.md says what each holds)."""
        return sorted(self.group.array_keys())

    def split_indices(self, name: str) -> np.ndarray:
        """The ok samples of split `name` ("train", "val" or "test"), in order."""
        return split_indices(self, name)

    def summary(self, status: np.ndarray | None = None) -> dict:
        """Counts and hang rate; `status` saves a read where the caller has it."""
        status = self.status if status is None else status
        ok = status == STATUS_OK
        floor = self["floor"][ok]
        return {
            "n": len(self),
            "written": int((status != STATUS_EMPTY).sum()),
            "ok": int(ok.sum()),
            "failed": int((status == STATUS_FAILED).sum()),
            "hang_rate": float(1.0 - floor.mean()) if ok.any() else float("nan"),
        }

    def info(self) -> str:
        """What `hangnet info` prints: counts, hang rate, the config's gist, failures;
        a damaged dataset (`data.check.damage`, from file names alone) is an error."""
        check(self)
        return dataset_info(self)


def split_indices(ds: Dataset, name: str) -> np.ndarray:
    """Sample indices of one split ('train', 'val' or 'test'), in index order."""
    if name not in SPLIT_NAMES:
        raise HangnetError(f"unknown split {name!r}: use one of {', '.join(SPLIT_NAMES)}")
    if "split" not in ds.group:
        raise HangnetError(f"{ds.path} has no split: run `hangnet split {ds.path}` first")
    return np.flatnonzero(ds["split"] == SPLIT_NAMES[name])
