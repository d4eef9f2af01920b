"""The shard runtime: workers that take a dataset's shards from one shared queue, in
this process, in spawned processes or on Ray actors, and write each shard themselves.

Drivers (`generate`, `resim`, `plan-views`, `crosscheck`) cut their work into
shards (start, stop) aligned to the Zarr chunks, so that every chunk has
exactly one writer, and give every worker the same job. Workers, one CPU
thread each, report each shard's counts once it is written; finished shards
survive a kill, and the driver's next run hands out only the missing ones.
The workers and the queues' manager die with the process that started them
(`exit_with_parent`), so that a killed run leaves nobody writing behind it.
"""

from __future__ import annotations

import ctypes
import os
import queue
import signal
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from multiprocessing.managers import SyncManager
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from hangnet.config import Config
from hangnet.data.writer import DatasetWriter
from hangnet.errors import HangnetError
from hangnet.sim.engine import Engine, make_engine
from hangnet.sim.garment import build_garment
from hangnet.sim.rest import RestShapes, load_rest, rest_cache_path, save_rest, uses_rest_shapes
from hangnet.sim.sampling import sample_seeds

# --- workers -----------------------------------------------------------------------


class Worker:
    """What the runtime runs on every process or Ray actor: `shards` takes shards from
    an iterator and yields one result per shard, once it is written."""

    def shards(self, tasks, *args):
        raise NotImplementedError

    def run_shards(self, tasks, done, *args) -> None:
        """`shards` on the queue `tasks`, for another process: each result goes to the
        queue `done`."""
        for result in self.shards(_drain(tasks), *args):
            done.put(result)


class Job:
    """What a `ShardWorker` does with its shards: simulate them, drop their garments
    again, or both (`generate.SimulateJob`, `resim.RedropJob`)."""

    def run(self, worker: ShardWorker, writer: DatasetWriter, shards):
        """Run the shards (start, stop) of the iterator `shards` with the worker's
        engine; yields each one's (ok, failed) counts once written."""
        raise NotImplementedError


class ShardWorker(Worker):
    """Holds one simulator and runs a dataset's shards with it, on one CPU thread."""

    def __init__(self, cfg_json: str, device: str = "cpu", compile: bool = False):
        torch.set_num_threads(1)
        self.cfg = Config.model_validate_json(cfg_json)
        self.device = device
        self.compile = compile
        self.sim: Engine | None = None

    def rest_group(self, rows: np.ndarray):
        shapes, secs = RestShapes.compute_group(self.cfg, rows, self.device, self.compile)
        return rows, shapes, secs

    def shards(self, tasks, out: str, rest, job: Job):
        """Run `job` on the shards of `tasks`, writing into the dataset at `out`; yields
        each shard's (ok, failed) counts once written.

        The hangnet engine takes a shard only when its settling pool runs low
        (`Simulator.run_batches`), so several shards can be in flight at once.
        """
        writer = DatasetWriter(_open_group(out), self.cfg)
        self.engine(rest)
        yield from job.run(self, writer, tasks)

    def engine(self, rest) -> Engine:
        """The config's engine, made once; `rest` (hangnet's engine only) is the rest
        shapes' cache path or its arrays (`rest_argument`)."""
        if self.sim is None:
            rest_shapes = None
            if rest is not None:
                shapes, secs = load_rest(rest) if isinstance(rest, str) else rest
                rest_shapes = RestShapes.from_arrays(shapes, secs, self.device)
            self.sim = make_engine(self.cfg, self.device, self.compile, rest_shapes=rest_shapes)
        return self.sim

    def shard_seeds(self, shards):
        """(shard, seeds) per shard; padded to a full batch where trials are not independent,
        so that every shard runs the same kernels."""
        for shard in shards:
            seeds = sample_seeds(self.cfg.seed, np.arange(*shard))
            if not self.sim.trials_are_independent:
                seeds = np.resize(seeds, self.cfg.generation.batch_size)
            yield shard, seeds

    def replicate(self, released, seeds, ok, spec):
        """The outcomes (`sim.replicas.Outcomes`) of `spec.k` perturbed copies of each
        ok garment of `released` (`spec`: a `data.resim.ResimSpec`)."""
        from hangnet.sim.replicas import replicate_outcomes

        # Each copy is of its trial's own size and material, drawn again from its seed.
        own = self.sim.physics(*self.sim.draw_physics(seeds, len(seeds)))
        return replicate_outcomes(self.sim, released, seeds, spec.k, spec.sigma_mm / 1000, ok,
                                  trajectories=spec.trajectories, physics=own)  # fmt: skip


def _drain(tasks):
    """The items of a queue, taken one by one until it is empty."""
    while True:
        try:
            yield tasks.get_nowait()
        except queue.Empty:
            return


def _open_group(out: str):
    import zarr

    return zarr.open_group(out, mode="r+")


_WORKER: Worker | None = None


def _init_worker(worker_class: type[Worker], worker_args: tuple) -> None:
    global _WORKER
    _WORKER = worker_class(*worker_args)


def _init_process(parent: int, worker_class: type[Worker], worker_args: tuple) -> None:
    exit_with_parent(parent)
    _init_worker(worker_class, worker_args)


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


# --- executors ---------------------------------------------------------------------


class LocalExecutor:
    """Runs `worker_class(*worker_args)`'s calls in this process (one worker) or in a
    pool of spawned processes, one worker each."""

    def __init__(self, workers: int, worker_class: type[Worker], worker_args: tuple):
        self.workers = workers
        self.ctx = get_context("spawn")  # no forked torch thread pools
        if workers == 1:
            self.pool = None
            _init_worker(worker_class, worker_args)
        else:
            self.pool = ProcessPoolExecutor(
                workers,
                self.ctx,
                initializer=_init_process,
                initargs=(os.getpid(), worker_class, worker_args),
            )

    def map(self, method: str, arg_list):
        if self.pool is None:
            for args in arg_list:
                yield _call(method, *args)
            return
        futures = [self.pool.submit(_call, method, *args) for args in arg_list]
        for fut in as_completed(futures):
            yield fut.result()

    def run_shards(self, shards, *args):
        """Every worker takes shards from one shared queue and runs `shards(tasks, *args)`;
        yields one result per shard, in the order they are written."""
        if self.pool is None:
            yield from _WORKER.shards(_drain(_queue_of(queue.Queue(), shards)), *args)
            return
        manager = SyncManager(ctx=self.ctx)
        manager.start(exit_with_parent, (os.getpid(),))
        with manager:  # queues the pool's processes share
            tasks, done = _queue_of(manager.Queue(), shards), manager.Queue()
            futures = [
                self.pool.submit(_call, "run_shards", tasks, done, *args)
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

    def __init__(self, workers: int, worker_class: type[Worker], worker_args: tuple,
                 address=None, gpus: int = 0):  # fmt: skip
        import ray

        if not ray.is_initialized():
            kwargs = {"address": address} if address else {"num_cpus": workers}
            ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
        actor = ray.remote(num_cpus=1, num_gpus=gpus)(worker_class)
        self.actors = [actor.remote(*worker_args) for _ in range(workers)]
        self.ray = ray

    def map(self, method: str, arg_list):
        pool = self.ray.util.ActorPool(self.actors)
        yield from pool.map_unordered(
            lambda a, args: getattr(a, method).remote(*args), list(arg_list)
        )

    def run_shards(self, shards, *args):
        from ray.util.queue import Queue

        tasks, done = _queue_of(Queue(), shards), Queue()
        refs = [a.run_shards.remote(tasks, done, *args) for a in self.actors]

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


def make_executor(cfg: Config, workers: int, device: str = "cpu", compile: bool = False,
                  kind: str = "local", address: str | None = None):  # fmt: skip
    """`workers` simulator workers (`ShardWorker`) of `cfg`: local processes or Ray actors."""
    args = (cfg.model_dump_json(), device, compile)
    if check_executor(kind) == "local":
        return LocalExecutor(workers, ShardWorker, args)
    return RayExecutor(workers, ShardWorker, args, address, 1 if device == "cuda" else 0)


def check_executor(kind: str) -> str:
    """`kind`, or a one-line error: checked before anything is written."""
    if kind not in ("local", "ray"):
        raise HangnetError(f"unknown executor {kind!r}: use local or ray")
    return kind


# --- the rest shapes' hand-over ------------------------------------------------------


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


def rest_argument(rest: Path | None, executor: str):
    """How workers get the rest shapes: a path on this machine, the arrays for Ray,
    or None without any."""
    if rest is None:
        return None
    return str(rest) if executor == "local" else load_rest(str(rest))
