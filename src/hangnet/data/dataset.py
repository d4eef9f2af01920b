"""The dataset on disk: one Zarr v3 group per dataset, described in docs/dataset.md.

`DatasetWriter` creates a dataset (or reopens one to resume it) and writes
whole shards; `Dataset` reads one. The format is self-describing: the group's
attributes hold the format number, the full generation config and the camera,
so plain `zarr` can open it without hangnet.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hangnet.data import plain_zarr
from hangnet.data.records import STATUS_EMPTY, STATUS_FAILED, STATUS_OK, TrialBatch
from hangnet.errors import HangnetError

if TYPE_CHECKING:
    import zarr

    from hangnet.config import Config

FORMAT = 1
# The `garment` column's codes: the config's garment.kind, one per sample.
GARMENTS = ("towel", "mesh", "tshirt", "shorts")
# The config keys `Dataset.info` prints, by section.
DESCRIBED = {
    "engine": ("name", "version"),
    "garment": ("kind", "width_m", "height_m", "resolution", "mass_kg"),
    "sampling": ("pin_mean", "pin_std"),  # and pin_min, pin_max where "distribution" is uniform
}


def pin_distribution(sampling: dict) -> str:
    """The sampling section's pin distribution in words (a dataset's stored config)."""
    if sampling.get("distribution", "normal") == "uniform":
        return f"uniform in {tuple(sampling['pin_min'])} to {tuple(sampling['pin_max'])} m"
    return f"mean {tuple(sampling['pin_mean'])} m, std {tuple(sampling['pin_std'])} m"


def array_specs(n: int, height: int, width: int, n_vertices: int, n_frames: int) -> dict:
    """name -> (dtype, shape) of every per-sample array."""
    return {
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


def _describe_pins(attrs, config: dict) -> str:
    """Where the pins were: the config's sampling, or the image planner's views."""
    views = attrs.get("views")
    if views is None:
        return pin_distribution(config["sampling"])
    return (
        f"the image planner's views (hangnet plan-views): {views['trials']} grasps of seed "
        f"{views['seed']}, each at {views['state_model']}'s top {views['m']} release points, "
        f"{views['noise_mm']} mm placement noise"
    )


def calibrated_poses(attrs, n: int) -> np.ndarray:
    """The dataset's `camera` attribute's pose, once for each of n samples [n, 4, 4]."""
    pose = np.asarray(attrs["camera"]["world_from_camera"], np.float32)
    return np.broadcast_to(pose, (n, 4, 4)).copy()


def describe_camera_moves(randomise: dict) -> str:
    """The config's camera randomisation in words ('' where the camera stays put)."""
    shift = tuple(randomise.get("camera_shift_m", (0.0, 0.0)))
    turn = tuple(randomise.get("camera_turn_deg", (0.0, 0.0)))
    if shift == (0.0, 0.0) and turn == (0.0, 0.0):
        return ""
    return f"; moved per trial: shift {list(shift)} m, turn {list(turn)} deg per axis"


def describe_garment_scales(randomise: dict) -> str:
    """The config's garment size randomisation in words ('' where it is off)."""
    words = {"garment_size_scale": "size", "garment_aspect_scale": "aspect"}
    return _describe_factors(randomise, words, "resized per trial")


def describe_material_scales(randomise: dict) -> str:
    """The config's material randomisation in words ('' where every trial has the
    config's material)."""
    words = {"stretch_compliance_scale": "stretch", "bend_compliance_scale": "bend",
             "friction_scale": "friction", "thickness_scale": "thickness"}  # fmt: skip
    return _describe_factors(randomise, words, "material per trial")


def _describe_factors(randomise: dict, words: dict, lead: str) -> str:
    """'; lead x word [min, max], ...' for the factor ranges `words` that are not
    [1, 1]; '' where all are."""
    ranges = {name: tuple(randomise.get(name, (1.0, 1.0))) for name in words}
    varied = [f"x {words[name]} {list(r)}" for name, r in ranges.items() if r != (1.0, 1.0)]
    return f"; {lead} {', '.join(varied)}" if varied else ""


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


def _every_sample(value: np.ndarray, n: int) -> np.ndarray:
    return np.broadcast_to(value, (n, *value.shape)).copy()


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
        if path.exists():
            group = _open_existing_for_resume(path, cfg, n)
            return DatasetWriter(group, cfg)
        import zarr

        group = zarr.open_group(str(path), mode="w-", zarr_format=3)
        cam = attrs["camera"]
        specs = array_specs(n, cam["height"], cam["width"], n_vertices, cfg.protocol.n_frames)
        chunk = cfg.generation.chunk_size
        for name, (dtype, shape) in specs.items():
            group.create_array(
                name, shape=shape, chunks=(chunk, *shape[1:]), dtype=dtype, fill_value=0
            )
        group.attrs.update({**attrs, "hangnet_format": FORMAT, "n": n, "garments": GARMENTS})
        return DatasetWriter(group, cfg)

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
        stop = start + len(batch.status)
        for f in fields(batch):
            if f.name not in ("status", "camera_pose", *MATERIAL_COLUMNS):
                self.group[f.name][start:stop] = getattr(batch, f.name)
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
                    column = _every_sample(defaults[name], stop - start)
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
                raise HangnetError(f"{self.path} is not a readable Zarr dataset ({exc})") from None
        return self._group

    @property
    def config(self) -> Config:
        """The generation config, validated on first use."""
        if self._config is None:
            from hangnet.config import config_from_dict

            self._config = config_from_dict(self.attrs["config"], source=f"{self.path} config")
        return self._config

    def __getitem__(self, name: str) -> np.ndarray:
        whole = plain_zarr.read_array(self.path / name)
        return whole if whole is not None else self.group[name][:]

    def __contains__(self, name: str) -> bool:
        if self._plain:  # every node of a v3 store has its zarr.json
            return plain_zarr.has_array(self.path / name)
        return name in self.group

    def __len__(self) -> int:
        return int(self.attrs["n"])

    @property
    def status(self) -> np.ndarray:
        return self["status"]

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
        return _every_sample(material_defaults(self.attrs["config"])[name], len(self))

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
        from hangnet.data.split import split_indices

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
        """What `hangnet info` prints: counts, hang rate, the config's gist, failures."""
        status = self.status
        s = self.summary(status)
        c = self._described_config()
        cam = self.attrs["camera"]
        g = c["garment"]
        version = self.attrs["hangnet_version"]
        fps = 1 / self.attrs["frame_dt_s"]
        lines = [
            f"dataset   {self.path}  (hangnet format {FORMAT}, written by {version})",
            f"engine    {c['engine']['name']} {c['engine']['version'] or version}",
            f"samples   {s['n']}  written {s['written']}  ok {s['ok']}  failed {s['failed']}",
            f"hang rate {s['hang_rate']:.1%} of ok samples "
            f"(floor threshold {self.attrs['floor_threshold_m']} m)",
            f"garment   {self._describe_garment(g)}"
            + describe_material_scales(c.get("randomise", {}))
            + describe_garment_scales(c.get("randomise", {})),
            f"pins      {_describe_pins(self.attrs, c)}",
            f"camera    {cam['width']}x{cam['height']} px, range {cam['max_range_m']} m"
            + describe_camera_moves(c.get("randomise", {})),
            f"frames    {self.attrs['n_frames']} at {fps:.0f} fps; seed {c['seed']}",
        ]
        if "split" in self:
            counts = np.bincount(self["split"][status == STATUS_OK], minlength=3)
            lines.append(f"split     train {counts[0]}  val {counts[1]}  test {counts[2]}")
        if "resim" in self.attrs and "resim_status" in self:
            lines += self._describe_redrops(status)
        if s["failed"]:
            failed = np.flatnonzero(status == STATUS_FAILED)
            lines.append(
                f"failures  {s['failed']}: samples {', '.join(map(str, failed[:10]))}"
                + (" ..." if len(failed) > 10 else "")
            )
        return "\n".join(lines)

    def _describe_garment(self, g: dict) -> str:
        if g["kind"] == "towel":
            grid = f"{g['resolution'][0]}x{g['resolution'][1]} vertices"
        else:
            grid = f"{self.group['verts_release'].shape[1]} vertices"
        return f"{g['kind']} {g['width_m']}x{g['height_m']} m, {grid}, {g['mass_kg']} kg"

    def _described_config(self) -> dict:
        """The config as `info` prints it: the stored dict, a full dump of the config,
        where it holds every key printed (no pydantic import); else the validated config."""
        c = self.attrs["config"]
        try:
            for section, keys in DESCRIBED.items():
                for key in keys:
                    c[section][key]  # noqa: B018 - a missing key raises
            c["seed"]  # noqa: B018
        except (KeyError, TypeError):
            c = self.config.to_dict()
        return c

    def _describe_redrops(self, status: np.ndarray) -> list[str]:
        from hangnet.data.resim import agreement

        r = self.attrs["resim"]
        ok = status == STATUS_OK
        a = agreement(self["floor"][ok], self["p_floor_sim"][ok])
        todo = int(((self["resim_status"] == 0) & ok).sum())
        line = f"re-drops  {r['k']} per sample, {r['sigma_mm']} mm noise"
        if not a:
            return [line + f": none yet ({todo} samples to go)"]
        auc = "n/a" if a["majority_auc"] is None else f"{a['majority_auc']:.3f}"
        return [
            line + f": {a['samples']} samples" + (f" ({todo} to go)" if todo else ""),
            f"          labels kept {a['labels_kept']:.1%}, mixed outcomes {a['mixed']:.1%}; "
            f"majority of re-drops: ROC-AUC {auc}, F1 hanged {a['majority_f1_hanged']:.2f}, "
            f"floor {a['majority_f1_floor']:.2f}",
        ]


def dataset_attrs(cfg: Config, camera_attrs: dict) -> dict:
    from hangnet import __version__

    return {
        "hangnet_version": __version__,
        "config": json.loads(json.dumps(cfg.to_dict())),
        "camera": camera_attrs,
        "frame_dt_s": cfg.protocol.frame_dt_s,
        "n_frames": cfg.protocol.n_frames,
        "floor_threshold_m": cfg.protocol.floor_threshold_m,
    }
