"""`hangnet resim`: each sample's outcome probability, from perturbed re-drops.

For every ok sample of a dataset, the garment is brought to its release
state again (the trial is re-run from its seed up to the release, and the
state is checked against the stored `verts_release`), then dropped K times,
each copy with its own Gaussian noise on every vertex (`sim/replicas.py`).
The dataset gains (docs/dataset.md, "Re-simulated outcomes"):

    p_floor_sim  float32 [N]  fraction of ok copies that ended on the floor (NaN: none)
    resim_ok     uint8 [N]    copies that ran without failing
    resim_status uint8 [N]    1 once the sample's copies are written (written last)

and the attribute `resim` = {k, sigma_mm, ...}. Work goes out in the
generator's shards, to the shard runtime's workers (`data/runtime.py`: local
processes or Ray), and a killed run resumes where it stopped. `hangnet
generate --resim K` drops the copies of each new shard in the same pass,
from the garments in memory. How far the copies bear out the labels is
`data.scores.agreement`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from hangnet.data.dataset import Dataset
from hangnet.data.layout import SPLIT_NAMES, config_difference
from hangnet.data.runtime import (
    Job,
    ShardWorker,
    ensure_rest_shapes,
    make_executor,
    rest_argument,
)
from hangnet.data.writer import DatasetWriter
from hangnet.errors import HangnetError

ARRAYS = {  # name -> (dtype, fill value)
    "p_floor_sim": ("float32", float("nan")),
    "resim_ok": ("uint8", 0),
    "resim_status": ("uint8", 0),
}
TRAJECTORY_ARRAYS = ("com_sim_mean", "com_sim_std")  # float32 [N, T, 3], with trajectories
MAX_K = 255  # resim_ok is uint8


@dataclass(frozen=True)
class ResimSpec:
    """What a dataset's re-drops are: the copies per sample and the noise on each vertex.

    `split` ("train", "val" or "test") limits a run to one split's samples,
    for example to measure the ceiling on a test split; the others are left
    for a later run. `trajectories` runs every copy for all frames and keeps
    the copies' CoM, mean and spread per frame (`com_sim_mean`, `com_sim_std`).
    """

    k: int
    sigma_mm: float
    split: str | None = None
    trajectories: bool = False

    def check(self, flag: str = "--k") -> ResimSpec:
        """The spec, or an error naming the command's `flag` for K."""
        if not 1 <= self.k <= MAX_K:
            raise HangnetError(f"{flag} must lie in 1..{MAX_K} (got {self.k})")
        if not self.sigma_mm >= 0:  # also refuses NaN
            raise HangnetError(f"--sigma-mm must be zero or positive (got {self.sigma_mm})")
        return self

    def attrs(self) -> dict:
        from hangnet.sim.replicas import DECIDED_MARGIN_M
        from hangnet.version import __version__

        return {
            "k": self.k,
            "sigma_mm": self.sigma_mm,
            "noise": "gaussian, independent per vertex and axis, on the released positions",
            "stop_margin_m": None if self.trajectories else DECIDED_MARGIN_M,
            "trajectories": self.trajectories,
            "hangnet_version": __version__,
        }

    def key(self) -> dict:
        """What binds a dataset's re-drops: a resumed run must match it."""
        return {"k": self.k, "sigma_mm": self.sigma_mm, "trajectories": self.trajectories}


@dataclass
class ResimSummary:
    samples: int  # ok samples with copies
    mixed: float  # fraction of them whose copies disagree
    copies_run: int
    wall_s: float

    def __str__(self) -> str:
        rate = self.copies_run / self.wall_s if self.wall_s > 0 else float("nan")
        return (
            f"{self.samples} samples with re-drops, {self.mixed:.1%} with mixed outcomes  "
            f"wall {self.wall_s:.1f} s  ({self.copies_run} copies dropped, {rate:.1f} copies/s)"
        )


def prepare(group: zarr.Group, spec: ResimSpec, path) -> None:
    """Create the re-drop arrays, or check that the ones there were made with `spec`.

    Only re-drops already written bind the setting: arrays left empty by a
    run that stopped at once take the new one.
    """
    existing = group.attrs.get("resim")
    started = "resim_status" in group and bool((group["resim_status"][:] == 1).any())
    if existing is not None and started:
        stored = {key: existing.get(key, False) for key in spec.key()}
        diff = config_difference(stored, spec.key())
        if diff:
            flags = f"--k {existing['k']} --sigma-mm {existing['sigma_mm']}"
            flags += " --trajectories" if stored["trajectories"] else ""
            raise HangnetError(
                f"{path} holds re-drops made with another setting (resim.{diff}): "
                f"pass {flags} to finish them"
            )
    n, chunk = group["status"].shape[0], group["status"].chunks[0]
    for name, (dtype, fill) in ARRAYS.items():
        if name not in group:
            group.create_array(name, shape=(n,), chunks=(chunk,), dtype=dtype, fill_value=fill)
    if spec.trajectories:
        frames = group["com"].shape[1]
        for name in TRAJECTORY_ARRAYS:
            if name not in group:
                group.create_array(name, shape=(n, frames, 3), chunks=(chunk, frames, 3),
                                   dtype="float32", fill_value=float("nan"))  # fmt: skip
    if not started:
        group.attrs["resim"] = spec.attrs()


def open_for_resim(path: str | Path, spec: ResimSpec) -> Dataset:
    """The dataset at `path`, ready for re-drops; every reason it is not is one line."""
    ds = Dataset(path)
    cfg = ds.config
    if cfg.engine.name != "hangnet":
        raise HangnetError(
            f"{path} was simulated by {cfg.engine.name}; resim re-runs trials in hangnet's "
            "own engine only"
        )
    if "verts_release" not in ds.group:
        raise HangnetError(f"{path} has no verts_release array to check the re-run against")
    unwritten = int((ds.status == 0).sum())
    if unwritten:
        raise HangnetError(
            f"{path} has {unwritten} unwritten samples: finish it (rerun the same "
            "hangnet generate command) before resim"
        )
    prepare(zarr.open_group(str(path), mode="r+"), spec, path)
    return Dataset(path)


def selected(ds: Dataset, split: str | None, start: int = 0, stop: int | None = None):
    """[stop - start] bool: the samples a run with `split` re-drops."""
    status = ds.group["status"][start:stop]
    if split is None:
        return np.ones(len(status), bool)
    if split not in SPLIT_NAMES:
        raise HangnetError(f"unknown --split {split!r}: use one of {', '.join(SPLIT_NAMES)}")
    if "split" not in ds.group:
        raise HangnetError(f"{ds.path} has no split: run `hangnet split {ds.path}` first")
    return ds.group["split"][start:stop] == SPLIT_NAMES[split]


def pending_shards(ds: Dataset, split: str | None = None) -> list[tuple[int, int]]:
    """The generator's shards (start, stop) that still lack (some of) their re-drops."""
    n, size = len(ds), ds.config.generation.batch_size
    todo = np.flatnonzero((ds["resim_status"] == 0) & selected(ds, split))
    return [(int(s), min(n, int(s) + size)) for s in np.unique(todo // size * size)]


@dataclass(frozen=True)
class RedropJob(Job):
    """Re-run each shard's trials up to the release, check them against the stored
    release states, and drop `spec.k` copies of each chosen ok garment."""

    spec: ResimSpec

    def run(self, worker: ShardWorker, writer: DatasetWriter, shards):
        sim = worker.sim  # hangnet's: resim needs it
        group = writer.group
        ds = Dataset(writer.path)
        for pending in sim.settle_batches(worker.shard_seeds(shards)):
            start, stop = pending.key
            n = stop - start
            stored = {name: group[name][start:stop] for name in
                      ("status", "pin_vertex", "pin_xyz", "verts_release")}  # fmt: skip
            stored["version"] = group.attrs.get("hangnet_version")
            check_release(stored, pending, slice(0, n), writer.path)
            chosen = selected(ds, self.spec.split, start, stop)
            ok = (stored["status"] == 1) & chosen
            outcomes = worker.replicate(pending.shape[:n], pending.seeds[:n], ok, self.spec)
            writer.write_resim(start, outcomes, chosen)
            yield int(ok.sum()), int((chosen & ~ok).sum())


def resim(
    path: str | Path,
    k: int = 8,
    sigma_mm: float = 1.0,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
    progress: bool = True,
    split: str | None = None,
    trajectories: bool = False,
) -> ResimSummary:
    """Re-drop every ok sample of the dataset at `path` K times (or finish doing so);
    with `split`, only that split's samples; with `trajectories`, keep the copies' CoM."""
    from tqdm import tqdm

    spec = ResimSpec(k, sigma_mm, split, trajectories).check()
    if workers <= 0:
        raise HangnetError(f"--workers must be positive (got {workers})")
    t0 = time.perf_counter()
    selected(Dataset(path), split)  # an unknown or missing split: before anything is written
    ds = open_for_resim(path, spec)
    shards = pending_shards(ds, split)
    copies = 0
    if shards:
        cfg = ds.config
        run = make_executor(cfg, min(workers, len(shards)), "cpu", False, executor, address)
        try:
            rest = ensure_rest_shapes(cfg, run, progress)
            bar = tqdm(total=sum(int(selected(ds, split, a, b).sum()) for a, b in shards),
                       desc="re-drops", unit="sample", disable=not progress)  # fmt: skip
            job = RedropJob(spec)
            for ok, failed in run.run_shards(shards, str(path), rest_argument(rest, executor), job):
                bar.update(ok + failed)
            bar.close()
        finally:
            run.shutdown()
        copies = int(Dataset(path)["resim_ok"][selected(ds, split)].sum())
    return summarise(Dataset(path), copies, time.perf_counter() - t0)


def summarise(ds: Dataset, copies_run: int, wall_s: float) -> ResimSummary:
    p = ds["p_floor_sim"]
    has = np.isfinite(p)
    mixed = float(((p[has] > 0) & (p[has] < 1)).mean()) if has.any() else float("nan")
    return ResimSummary(int(has.sum()), mixed, copies_run, wall_s)


def check_release(stored: dict, pending, rows: slice, path: str) -> None:
    """Refuse re-drops of garments that are not the dataset's: the code or config changed.

    The re-run must give the stored pins and, rounded as stored, the stored
    release positions of every ok sample.
    """
    ok = stored["status"] == 1
    same_pins = np.array_equal(
        stored["pin_vertex"][ok], pending.vertex[rows][ok]
    ) and np.array_equal(stored["pin_xyz"][ok], pending.xyz[rows][ok].astype(np.float32))
    released = pending.shape[rows].cpu().numpy().astype(np.float16)
    if not same_pins or not np.array_equal(stored["verts_release"][ok], released[ok]):
        raise HangnetError(
            f"{path}: re-running its trials does not give the stored release states, so this "
            "hangnet's simulator differs from the one that wrote it: resim with the hangnet "
            f"version that wrote it ({stored['version']})"
        )
