"""`hangnet generate`: a dataset's trials, simulated in shards on the shard runtime
(`data/runtime.py`: local processes or Ray actors).

Work is cut into shards of one batch each, aligned to the Zarr chunks, so
every chunk has exactly one writer. Workers, one CPU thread each, take shards
from one shared queue; a worker's garments still settling from one shard
share kernel blocks with its next shards' (`Simulator.run_batches`). On the
CPU a trial's arrays are its own whatever its batch, so the same config and
seed give bit-identical datasets whatever the worker count. Each shard is
written once its last trial is done; finished shards survive a kill, and
running the same command again finishes only the missing ones.
"""

from __future__ import annotations

import errno
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hangnet.config import Config
from hangnet.data.dataset import Dataset
from hangnet.data.layout import dataset_attrs
from hangnet.data.resim import ResimSpec, prepare
from hangnet.data.resim import resim as finish_resim
from hangnet.data.runtime import (
    Job,
    ShardWorker,
    check_executor,
    ensure_rest_shapes,
    make_executor,
    rest_argument,
)
from hangnet.data.writer import DatasetWriter
from hangnet.errors import HangnetError
from hangnet.outputs import claim_folder, say
from hangnet.sim.backend import check_device
from hangnet.sim.camera import Camera
from hangnet.sim.garment import build_garment, check_self_contact_sizes


@dataclass
class Summary:
    n: int
    ok: int
    failed: int
    hang_rate: float
    wall_s: float
    trials_run: int

    def __str__(self) -> str:
        rate = self.trials_run / self.wall_s if self.wall_s > 0 else float("nan")
        return (
            f"ok {self.ok}  failed {self.failed}  hang rate {self.hang_rate:.1%}  "
            f"wall {self.wall_s:.1f} s  ({self.trials_run} trials run, {rate:.1f} trials/s)"
        )


@dataclass(frozen=True)
class SimulateJob(Job):
    """Simulate each shard's trials and write them; with `resim` (a `data.resim.ResimSpec`),
    also drop K perturbed copies of each ok garment, in the same pass from the
    garments in memory."""

    resim: ResimSpec | None = None

    def run(self, worker: ShardWorker, writer: DatasetWriter, shards):
        for (start, stop), batch in worker.sim.run_batches(worker.shard_seeds(shards)):
            n = stop - start
            outcomes = None
            if self.resim is not None:
                outcomes = worker.replicate(batch.released[:n], batch.seed[:n],
                                            batch.status[:n] == 1, self.resim)  # fmt: skip
            batch = batch.head(n)
            if outcomes is None:
                writer.write(start, batch)
            else:
                writer.write(start, batch, outcomes)
            yield int((batch.status == 1).sum()), int((batch.status == 2).sum())


# --- the generator -------------------------------------------------------------


def generate(
    cfg: Config,
    n: int,
    out: str | Path,
    workers: int = 1,
    device: str = "cpu",
    executor: str = "local",
    address: str | None = None,
    compile: bool = False,
    progress: bool = True,
    resim: ResimSpec | None = None,
    force: bool = False,
) -> Summary:
    """Generate (or finish) the dataset of `n` samples at `out`; returns its summary.

    `resim` (a `data.resim.ResimSpec`) also drops K perturbed copies of each
    garment in the same pass (`hangnet generate --resim K`), and of samples
    written before without them. `out` holding anything but a hangnet dataset
    is refused, unless `force` replaces it.
    """
    if resim is not None:
        resim.check("--resim")
        if cfg.engine.name != "hangnet":
            raise HangnetError("--resim re-drops garments in hangnet's own engine only")
    if n <= 0:
        raise HangnetError(f"--n must be positive (got {n})")
    if workers <= 0:
        raise HangnetError(f"--workers must be positive (got {workers})")
    check_device(device)
    check_executor(executor)
    resuming = claim_folder(out, holds_dataset, force, progress)
    out = str(out)
    t0 = time.perf_counter()
    cfg = with_engine_version(cfg)
    camera = Camera.from_config(cfg.camera)
    garment = build_garment(cfg.garment, cfg.material)
    check_self_contact_sizes(garment, cfg.material, cfg.randomise)  # before anything is written
    n_vertices = garment.n_vertices
    try:
        writer = DatasetWriter.open(out, cfg, n, dataset_attrs(cfg, camera.attrs()), n_vertices)
        if resim is not None:
            prepare(writer.group, resim, out)
        missing = writer.missing()
        if resuming and progress:
            say(f"resuming {out}: {n - len(missing)} of {n} trials already written")
        size = cfg.generation.batch_size
        shard_starts = np.unique(missing // size * size)
        shards = [(s, min(n, s + size)) for s in shard_starts]
        todo = sum(b - a for a, b in shards)
        if shards:
            if progress and cfg.engine.name == "hangnet" and device == "cpu":
                say_if_compiling()
            run = make_executor(cfg, min(workers, len(shards)), device, compile, executor, address)
            try:
                rest = ensure_rest_shapes(cfg, run, progress, device)
                rest_arg = rest_argument(rest, executor)
                job = SimulateJob(resim)
                # Closed on the way out of an interrupt too, so that its last
                # redraw comes before the "interrupted" line, not after it.
                with tqdm(total=todo, desc="trials", unit="trial", disable=not progress) as bar:
                    for ok, failed in run.run_shards(shards, out, rest_arg, job):
                        bar.update(ok + failed)
            finally:
                run.shutdown()
    except OSError as exc:
        if exc.errno == errno.ENOSPC:
            done = Dataset(out).summary()["written"] if Path(out).exists() else 0
            raise HangnetError(
                f"disk full while writing {out}: the {done} samples written are valid; "
                "free space and rerun the same command to finish"
            ) from None
        raise
    if resim is not None:  # samples written earlier without their copies
        finish_resim(out, resim.k, resim.sigma_mm, workers, executor, address, progress,
                     trajectories=resim.trajectories)  # fmt: skip
    s = Dataset(out).summary()
    return Summary(s["n"], s["ok"], s["failed"], s["hang_rate"], time.perf_counter() - t0, todo)


def say_if_compiling() -> None:
    """A first run compiles the simulator's kernels (about a minute) before its first
    shard lands; `make install` compiles them ahead (sim/warmup.py)."""
    from hangnet.sim.warmup import kernels_cached

    if not kernels_cached():
        say("compiling the simulator's kernels, once (about a minute; `python -m "
            "hangnet.sim.warmup` does it ahead)")  # fmt: skip


def holds_dataset(path: Path) -> bool:
    """Whether `path` holds a hangnet dataset (whose config the writer then checks)."""
    from hangnet.data import plain_zarr

    attrs = plain_zarr.group_attrs(path)
    return attrs is not None and "hangnet_format" in attrs


def with_engine_version(cfg: Config) -> Config:
    """The config with its engine's version filled in, so a resume checks it too."""
    if cfg.engine.name != "blender":
        return cfg  # hangnet's own version is in the dataset's hangnet_version
    from hangnet.sim.blender import blender_version

    version = blender_version()
    if cfg.engine.version not in (None, version):
        raise HangnetError(
            f"the config asks for engine {cfg.engine.name} {cfg.engine.version}, "
            f"but {version} is installed: install that version or drop engine.version"
        )
    engine = cfg.engine.model_copy(update={"version": version})
    return cfg.model_copy(update={"engine": engine})
