"""The dataset generator: shards of trials, run by local processes or Ray actors.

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

import ctypes
import errno
import os
import queue
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from multiprocessing.managers import SyncManager
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from hangnet.config import Config
from hangnet.data.dataset import Dataset, DatasetWriter, dataset_attrs
from hangnet.errors import HangnetError
from hangnet.sim.camera import Camera
from hangnet.sim.engine import Engine, check_device, make_engine
from hangnet.sim.garment import build_garment, check_self_contact_sizes
from hangnet.sim.rest import RestShapes, load_rest, rest_cache_path, save_rest, uses_rest_shapes
from hangnet.sim.sampling import sample_seeds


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
class Job:
    """What workers do with their shards: simulate them, drop their garments again, or both.

    `simulate`: run the trials and write them. `resim` (a `data.resim.ResimSpec`):
    drop K perturbed copies of each ok garment and write the outcomes; without
    `simulate`, the trials are first re-run up to the release.
    """

    simulate: bool = True
    resim: object | None = None


SIMULATE = Job()


# --- the worker: one per process or Ray actor ----------------------------------


class ShardWorker:
    """Holds one simulator and runs shards with it, on one CPU thread."""

    def __init__(self, cfg_json: str, device: str = "cpu", compile: bool = False):
        torch.set_num_threads(1)
        self.cfg = Config.model_validate_json(cfg_json)
        self.device = device
        self.compile = compile
        self.sim: Engine | None = None

    def rest_group(self, rows: np.ndarray):
        shapes, secs = RestShapes.compute_group(self.cfg, rows, self.device, self.compile)
        return rows, shapes, secs

    def shards(self, out: str, tasks, rest, job: Job = SIMULATE):
        """Run the shards (start, stop) taken from the queue `tasks` until it is empty;
        yields each one's (ok, failed) counts once written.

        The hangnet engine takes a shard only when its settling pool runs low
        (`Simulator.run_batches`), so several shards can be in flight at once.
        """
        writer = DatasetWriter(_open_group(out), self.cfg)
        if not job.simulate:
            yield from self._resim_shards(writer, _drain(tasks), rest, job.resim)
            return
        for (start, stop), batch in self._simulate(_drain(tasks), rest):
            n = stop - start
            outcomes = None
            if job.resim is not None:
                outcomes = self._replicate(batch.released[:n], batch.seed[:n],
                                           batch.status[:n] == 1, job.resim)  # fmt: skip
            batch = batch.head(n)
            if outcomes is None:
                writer.write(start, batch)
            else:
                writer.write(start, batch, outcomes)
            yield int((batch.status == 1).sum()), int((batch.status == 2).sum())

    def run_shards(self, out: str, tasks, done, rest, job: Job = SIMULATE) -> None:
        """`shards`, for another process: each shard's counts go to the queue `done`."""
        for counts in self.shards(out, tasks, rest, job):
            done.put(counts)

    def _engine(self, rest) -> Engine:
        """The config's engine, made once; `rest` (hangnet's engine only) is the rest
        shapes' cache path or its arrays (`rest_argument`)."""
        if self.sim is None:
            rest_shapes = None
            if rest is not None:
                shapes, secs = load_rest(rest) if isinstance(rest, str) else rest
                rest_shapes = RestShapes.from_arrays(shapes, secs, self.device)
            self.sim = make_engine(self.cfg, self.device, self.compile, rest_shapes=rest_shapes)
        return self.sim

    def _shard_seeds(self, shards):
        """(shard, seeds) per shard; padded to a full batch where trials are not independent,
        so that every shard runs the same kernels."""
        for shard in shards:
            seeds = sample_seeds(self.cfg.seed, np.arange(*shard))
            if not self.sim.trials_are_independent:
                seeds = np.resize(seeds, self.cfg.generation.batch_size)
            yield shard, seeds

    def _simulate(self, shards, rest):
        """(shard, TrialBatch) for each shard, in the order they finish."""
        yield from self._engine(rest).run_batches(self._shard_seeds(shards))

    def _replicate(self, released, seeds, ok, spec):
        from hangnet.sim.replicas import replicate_outcomes

        # Each copy is of its trial's own size and material, drawn again from its seed.
        own = self.sim.physics(*self.sim.draw_physics(seeds, len(seeds)))
        return replicate_outcomes(self.sim, released, seeds, spec.k, spec.sigma_mm / 1000, ok,
                                  trajectories=spec.trajectories, physics=own)  # fmt: skip

    def _resim_shards(self, writer: DatasetWriter, shards, rest, spec):
        """Re-run each shard's trials up to the release, check them, and drop copies."""
        from hangnet.data.resim import check_release, selected

        sim = self._engine(rest)  # hangnet's: --resim needs it
        group = writer.group
        ds = Dataset(writer.path)
        for pending in sim.settle_batches(self._shard_seeds(shards)):
            start, stop = pending.key
            n = stop - start
            stored = {name: group[name][start:stop] for name in
                      ("status", "pin_vertex", "pin_xyz", "verts_release")}  # fmt: skip
            stored["version"] = group.attrs.get("hangnet_version")
            check_release(stored, pending, slice(0, n), writer.path)
            chosen = selected(ds, spec.split, start, stop)
            ok = (stored["status"] == 1) & chosen
            outcomes = self._replicate(pending.shape[:n], pending.seeds[:n], ok, spec)
            writer.write_resim(start, outcomes, chosen)
            yield int(ok.sum()), int((chosen & ~ok).sum())


def _drain(tasks):
    """The items of a queue, taken one by one until it is empty."""
    while True:
        try:
            yield tasks.get_nowait()
        except queue.Empty:
            return


_WORKER: ShardWorker | None = None


def _init_worker(cfg_json: str, device: str, compile: bool) -> None:
    global _WORKER
    _WORKER = ShardWorker(cfg_json, device, compile)


def _init_process(parent: int, *worker_args) -> None:
    exit_with_parent(parent)
    _init_worker(*worker_args)


def exit_with_parent(parent: int) -> None:
    """Have the kernel kill this process when `parent` dies (Linux).

    The workers write shards themselves, from a queue that outlives a killed
    parent in the manager process: without this, a `kill -9` of `hangnet
    generate` left both running, and the workers went on through every
    shard, beside the resumed run that then did the same ones again.
    """
    if sys.platform.startswith("linux"):
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # it died before the request was in place
        os._exit(1)


def _call(method: str, *args):
    return getattr(_WORKER, method)(*args)


def _open_group(out: str):
    import zarr

    return zarr.open_group(out, mode="r+")


# --- executors ---------------------------------------------------------------


class LocalExecutor:
    """Runs worker calls in this process (one worker) or in a process pool."""

    def __init__(self, cfg: Config, workers: int, device: str, compile: bool):
        args = (cfg.model_dump_json(), device, compile)
        self.workers = workers
        self.ctx = get_context("spawn")  # no forked torch thread pools
        if workers == 1:
            self.pool = None
            _init_worker(*args)
        else:
            self.pool = ProcessPoolExecutor(
                workers, self.ctx, initializer=_init_process, initargs=(os.getpid(), *args)
            )

    def map(self, method: str, arg_list):
        if self.pool is None:
            for args in arg_list:
                yield _call(method, *args)
            return
        futures = [self.pool.submit(_call, method, *args) for args in arg_list]
        for fut in as_completed(futures):
            yield fut.result()

    def run_shards(self, out: str, shards, rest, job: Job = SIMULATE):
        """Every worker takes shards from one shared queue; yields (ok, failed) per shard."""
        if self.pool is None:
            yield from _WORKER.shards(out, _queue_of(queue.Queue(), shards), rest, job)
            return
        manager = SyncManager(ctx=self.ctx)
        manager.start(exit_with_parent, (os.getpid(),))
        with manager:  # queues the pool's processes share
            tasks, done = _queue_of(manager.Queue(), shards), manager.Queue()
            futures = [
                self.pool.submit(_call, "run_shards", out, tasks, done, rest, job)
                for _ in range(self.workers)
            ]

            def check():  # a worker's exception, raised here
                for fut in futures:
                    if fut.done():
                        fut.result()

            yield from _collect(done, len(shards), check)
            for fut in futures:  # each worker returns once the queue is empty
                fut.result()

    def shutdown(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)


class RayExecutor:
    """The same worker calls on Ray actors, on this machine or a cluster at `address`.

    On a cluster the output path must be on storage every node can write.
    """

    def __init__(self, cfg: Config, workers: int, device: str, compile: bool, address=None):
        import ray

        if not ray.is_initialized():
            kwargs = {"address": address} if address else {"num_cpus": workers}
            ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
        actor = ray.remote(num_cpus=1, num_gpus=1 if device == "cuda" else 0)(ShardWorker)
        self.actors = [actor.remote(cfg.model_dump_json(), device, compile) for _ in range(workers)]
        self.ray = ray

    def map(self, method: str, arg_list):
        pool = self.ray.util.ActorPool(self.actors)
        yield from pool.map_unordered(
            lambda a, args: getattr(a, method).remote(*args), list(arg_list)
        )

    def run_shards(self, out: str, shards, rest, job: Job = SIMULATE):
        from ray.util.queue import Queue

        tasks, done = _queue_of(Queue(), shards), Queue()
        refs = [a.run_shards.remote(out, tasks, done, rest, job) for a in self.actors]

        def check():  # a worker's exception, raised here
            ready, _ = self.ray.wait(refs, num_returns=len(refs), timeout=0)
            self.ray.get(ready)

        yield from _collect(done, len(shards), check)
        self.ray.get(refs)

    def shutdown(self) -> None:
        for a in self.actors:
            self.ray.kill(a)


def _queue_of(q, items):
    for item in items:
        q.put(item)
    return q


def _collect(done, n: int, check):
    """The n items workers put on the queue `done`; `check` raises a failed worker's error."""
    for _ in range(n):
        while True:
            try:
                yield done.get(timeout=0.5)
                break
            except queue.Empty:
                check()


# --- rest-shape cache ----------------------------------------------------------


def ensure_rest_shapes(cfg: Config, executor, progress: bool, device: str = "cpu") -> Path | None:
    """The rest shapes' cache file for `cfg`, computed first by the executor's workers
    (a group of pins each) if it is not there yet; None where the trials use none
    (a flat start, or Blender)."""
    if not uses_rest_shapes(cfg):
        return None
    path = rest_cache_path(cfg, device)
    if path.exists():
        return path
    garment = build_garment(cfg.garment, cfg.material)
    groups = RestShapes.groups(cfg, garment)
    bar = tqdm(total=sum(map(len, groups)), desc="rest shapes", unit="pin", disable=not progress)
    parts = []
    for part in executor.map("rest_group", [(g,) for g in groups]):
        parts.append(part)
        bar.update(len(part[0]))
    bar.close()
    save_rest(path, *RestShapes.assemble(garment, parts))
    return path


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
    resim=None,
) -> Summary:
    """Generate (or finish) the dataset of `n` samples at `out`; returns its summary.

    `resim` (a `data.resim.ResimSpec`) also drops K perturbed copies of each
    garment in the same pass (`hangnet generate --resim K`), and of samples
    written before without them.
    """
    if resim is not None:
        resim.check()
        if cfg.engine.name != "hangnet":
            raise HangnetError("--resim re-drops garments in hangnet's own engine only")
    if n <= 0:
        raise HangnetError(f"--n must be positive (got {n})")
    if workers <= 0:
        raise HangnetError(f"--workers must be positive (got {workers})")
    check_device(device)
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
            from hangnet.data.resim import prepare

            prepare(writer.group, resim, out)
        missing = writer.missing()
        size = cfg.generation.batch_size
        shard_starts = np.unique(missing // size * size)
        shards = [(s, min(n, s + size)) for s in shard_starts]
        todo = sum(b - a for a, b in shards)
        if shards:
            run = make_executor(cfg, min(workers, len(shards)), device, compile, executor, address)
            try:
                rest = ensure_rest_shapes(cfg, run, progress, device)
                rest_arg = rest_argument(rest, executor)
                bar = tqdm(total=todo, desc="trials", unit="trial", disable=not progress)
                job = Job(simulate=True, resim=resim)
                for ok, failed in run.run_shards(out, shards, rest_arg, job):
                    bar.update(ok + failed)
                bar.close()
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
        from hangnet.data.resim import resim as finish_resim

        finish_resim(out, resim.k, resim.sigma_mm, workers, executor, address, progress,
                     trajectories=resim.trajectories)  # fmt: skip
    s = Dataset(out).summary()
    return Summary(s["n"], s["ok"], s["failed"], s["hang_rate"], time.perf_counter() - t0, todo)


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


def rest_argument(rest: Path, executor: str):
    """How workers get the rest shapes: a path on this machine, the arrays for Ray,
    or None without any."""
    if rest is None:
        return None
    return str(rest) if executor == "local" else load_rest(str(rest))


def make_executor(cfg, workers, device, compile, kind, address):
    if kind == "local":
        return LocalExecutor(cfg, workers, device, compile)
    if kind == "ray":
        return RayExecutor(cfg, workers, device, compile, address)
    raise HangnetError(f"unknown executor {kind!r}: use local or ray")
