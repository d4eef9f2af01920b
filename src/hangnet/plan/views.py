"""The image planner's views as a dataset (`hangnet plan-views`): what its camera
sees at the candidates it visits, and what happens when the garment is let go there.

An image model trained on random releases tells a hanging garment from a
falling one across the whole release region, but the image planner asks a
narrower question: which of one grasp's best candidates to let go at. Those
views look alike, and the paper classifier trained on random releases ranks
them poorly (`benchmarks/plan_views.py`). Fine-tuned on these views
(`hangnet train --init`), it makes the planner hang more garments
(`pretrained/paper-views-classify`, docs/planner.md).

Each trial draws a grasp as `hangnet plan --grasp given` does; its M views
are the state model's top M candidates for it, each with its own placement
noise (`planners.visit_noise`), as the image planner visits them. A view is
a sample of the dataset format (docs/dataset.md): its depth image, its
drop's centre of mass, its label (eq. 2), with the grasp as `pin_vertex`
and the visited point as `pin_xyz`.
The config is the state model's, so that a model trained on the views pairs
with it in `hangnet plan`; the `views` attribute says how they were drawn.
Trials are written in whole chunks by the shard runtime's workers
(`data/runtime.py`), so a killed run resumes where it stopped.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from hangnet.data.runtime import LocalExecutor, Worker
from hangnet.errors import HangnetError
from hangnet.outputs import claim_folder, say


def plan_views(state_dir, out, *, trials: int, seed: int, m: int = 16, noise_mm: float = 5.0,
               workers: int = 1, progress: bool = True, force: bool = False) -> dict:  # fmt: skip
    """Write (or finish) the views of `trials` trials at `out`; returns its summary.
    `out` holding anything but these views is refused, unless `force` replaces it."""
    from tqdm import tqdm

    from hangnet.config import check_seed
    from hangnet.data.dataset import Dataset
    from hangnet.plan.planners import check_count

    check_seed(seed)
    for name, value in (("--trials", trials), ("--m", m), ("--workers", workers)):
        check_count(name, value)
    if noise_mm < 0:
        raise HangnetError(f"--noise-mm must be non-negative (got {noise_mm})")
    spec = {"state_model": str(state_dir), "trials": trials, "seed": seed, "m": m,
            "noise_mm": float(noise_mm)}  # fmt: skip
    if _held_views(Path(out)) not in (None, spec) and not force:
        raise HangnetError(
            f"{out} holds other views: give another --out, the same options to "
            "resume it, or --force to replace it"
        )
    if claim_folder(out, lambda path: _held_views(path) == spec, force, progress) and progress:
        say(f"resuming the views at {out}")
    t0 = time.perf_counter()
    writer = _open(out, spec)
    per = trials_per_batch(m, writer.chunk)
    batches = [(lo, min(lo + per, trials)) for lo in range(0, trials, per)]
    status = writer.group["status"][:]
    todo = [(lo, hi) for lo, hi in batches if (status[lo * m : hi * m] == 0).any()]
    bar = tqdm(total=sum(hi - lo for lo, hi in todo), desc="views", unit="trial",
               disable=not progress)  # fmt: skip
    if todo:  # the batches are the runtime's shards: each worker writes its own
        run = LocalExecutor(min(workers, len(todo)), _ViewWorker, (str(out), spec))
        try:
            for done in run.run_shards(todo):
                bar.update(done)
        finally:
            run.shutdown()
    bar.close()
    summary = Dataset(out).summary()
    return {**summary, "seconds": time.perf_counter() - t0}


def trials_per_batch(m: int, chunk: int) -> int:
    """Trials whose m views fill whole chunks (so that no two batches share one)."""
    return chunk // math.gcd(chunk, m)


def _held_views(path: Path) -> dict | None:
    """The `views` spec of the views dataset at `path`, or None."""
    from hangnet.data import plain_zarr

    return (plain_zarr.group_attrs(path) or {}).get("views")


def _open(out, spec: dict):
    """Create the dataset of the views, or reopen one of the same views to finish it."""
    from hangnet.data.layout import dataset_attrs
    from hangnet.data.writer import DatasetWriter
    from hangnet.models.files import load_model
    from hangnet.plan import model_config
    from hangnet.plan.planners import check_task
    from hangnet.sim.camera import Camera
    from hangnet.sim.garment import build_garment

    state = load_model(spec["state_model"])
    check_task(state, ("state",), "hangnet plan-views")
    cfg = model_config(state)
    n = spec["trials"] * spec["m"]
    attrs = {**dataset_attrs(cfg, Camera.from_config(cfg.camera).attrs()), "views": spec}
    n_vertices = build_garment(cfg.garment, cfg.material).n_vertices
    return DatasetWriter.open(out, cfg, n, attrs, n_vertices)


class _ViewWorker(Worker):
    """One process's simulator, state model and writer."""

    def __init__(self, out: str, spec: dict):
        import torch

        from hangnet.data.writer import DatasetWriter
        from hangnet.models.files import load_model
        from hangnet.plan import model_config
        from hangnet.plan.closed_loop import trial_grasps
        from hangnet.plan.region import ReleaseRegion, candidate_points
        from hangnet.sim.sampling import sample_seeds
        from hangnet.sim.trial import Simulator

        torch.set_num_threads(1)
        import zarr

        self.state = load_model(spec["state_model"])
        cfg = model_config(self.state)
        self.sim = Simulator(cfg, compile=True)
        self.m, self.noise_m = spec["m"], spec["noise_mm"] / 1000
        self.grid = candidate_points(cfg, ReleaseRegion.default(cfg))
        self.seeds = sample_seeds(spec["seed"], np.arange(spec["trials"]))
        self.grasps = trial_grasps(self.sim, self.seeds, "given")
        self.writer = DatasetWriter(zarr.open_group(out, mode="r+"), cfg)

    def shards(self, tasks):
        """Write the views of each batch (lo, hi) of trials; yields its trial count."""
        for lo, hi in tasks:
            yield self.write(lo, hi)

    def write(self, lo: int, hi: int) -> int:
        """Visit, photograph and let go the views of trials lo..hi-1; write them."""
        from hangnet.plan.execute import trials_at
        from hangnet.plan.image_planner import visit_noise
        from hangnet.plan.planners import top_candidates

        vertex, xyz, seed = [], [], []
        for i in range(lo, hi):
            grasp = int(self.grasps[i])
            aims = top_candidates(self.state, grasp, self.grid, self.m)
            vertex.append(np.full(self.m, grasp))
            xyz.append(aims + visit_noise(int(self.seeds[i]), self.m, self.noise_m))
            seed.append(np.full(self.m, self.seeds[i]))
        vertex, xyz, seed = np.concatenate(vertex), np.concatenate(xyz), np.concatenate(seed)
        self.writer.write(lo * self.m, trials_at(self.sim, vertex, xyz, seed))
        return hi - lo
