"""What the pin alone can tell: the outcome's ceiling for a model that sees only the placement.

    .venv/bin/python benchmarks/placement_ceiling.py [--preset paper] [--n 2000]
        [--seed 20261219] [--k 8] [--sigma-mm 1] [--workers 2]

`hangnet resim` measures the chaos of the drop: it re-drops the released
garment with noise on its vertices. A state model (HANGstate) knows less
than the released garment: it knows the pin vertex and where the pin was
placed, and with a flat start (the `paper` preset) the garment still swings
from flat to the release. So its ceiling is lower. This script measures both
on the same fresh trials, drawn as `hangnet generate` draws them:

- the trial itself (its label);
- K re-drops of its released garment with `--resim-sigma-mm` of noise on
  every vertex (the released-state ceiling, as `hangnet resim`);
- K whole trials with the pin placed `--sigma-mm` off, per axis, and the
  garment simulated from the start (the placement ceiling).

For each it prints the labels kept, the share of trials whose copies end
both ways, and the majority-of-copies predictor's ROC-AUC and F1 per class
against the trial's own label (as the report's physics-ceiling row).
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

COPY_STREAM = 0x7069_6E73  # the placement copies' own noise stream


def run_chunk(job: dict) -> dict:
    """The trials of one chunk: their labels, and their two kinds of copies' outcomes."""
    import hangnet
    from hangnet.plan.execute import hanged, placement_noise, settle_at, simulate_releases
    from hangnet.sim.records import STATUS_OK
    from hangnet.sim.replicas import replicate_outcomes
    from hangnet.sim.sampling import sample_pins, sample_seeds
    from hangnet.sim.trial import Simulator

    sim = Simulator(hangnet.preset(job["preset"]))
    trials = np.arange(job["lo"], job["hi"])
    seeds = sample_seeds(job["seed"], trials)
    vertex, xyz, _ = sample_pins(sim.cfg, seeds, sim.garment.n_vertices)
    settled = settle_at(sim, vertex, xyz)
    released = settled.positions
    floor, status = sim.outcome(settled.settled, sim.drop(released))
    ok = status == STATUS_OK
    k, n = job["k"], len(trials)
    resim = replicate_outcomes(sim, released, seeds, k, job["resim_sigma_m"], which=ok)
    offsets = np.stack([placement_noise(job["seed"], t, job["sigma_m"], k, COPY_STREAM)
                        for t in trials])  # fmt: skip
    copy_floor, copy_status = simulate_releases(
        sim, np.repeat(vertex, k), np.repeat(xyz, k, axis=0) + offsets.reshape(-1, 3)
    )
    copy_ok = (copy_status == STATUS_OK).reshape(n, k)
    copy_hanged = hanged(copy_floor, copy_status).reshape(n, k)
    return {
        "ok": ok,
        "floor": floor,
        "resim_floor": resim.floor,
        "resim_ok": resim.ok,
        "place_floor": (copy_ok & ~copy_hanged).sum(1),
        "place_ok": copy_ok.sum(1),
    }


def summarise(name: str, floor: np.ndarray, copies_floor: np.ndarray, copies_ok: np.ndarray):
    """One table row: labels kept, mixed outcomes, and the majority predictor's metrics."""
    from hangnet.eval.metrics import physics_ceiling

    has = copies_ok > 0
    p = np.where(has, copies_floor / np.maximum(copies_ok, 1), np.nan)
    kept = np.where(floor[has] == 1, p[has], 1 - p[has]).mean()
    mixed = ((copies_floor > 0) & (copies_floor < copies_ok))[has].mean()
    m = physics_ceiling(floor, p)
    f1 = {c: m["per_class"][c]["f1"] for c in m["per_class"]}
    scores = f"{m['roc_auc']:6.3f}  {f1['hanged']:5.2f}  {f1['floor']:5.2f}  {m['accuracy']:6.3f}"
    print(f"{name:34s} {kept:7.1%}  {mixed:7.1%}  {scores}  {m['left_out']}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="paper")
    p.add_argument("--n", type=int, default=2000, help="trials")
    p.add_argument("--seed", type=int, default=20261219, help="a seed no shipped model saw")
    p.add_argument("--k", type=int, default=8, help="copies of each kind per trial")
    p.add_argument("--sigma-mm", type=float, default=1.0, help="placement noise per axis")
    p.add_argument("--resim-sigma-mm", type=float, default=1.0, help="noise per released vertex")
    p.add_argument("--chunk", type=int, default=128)
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    jobs = [
        {"preset": args.preset, "seed": args.seed, "lo": lo, "hi": min(lo + args.chunk, args.n),
         "k": args.k, "sigma_m": args.sigma_mm / 1000, "resim_sigma_m": args.resim_sigma_mm / 1000}
        for lo in range(0, args.n, args.chunk)
    ]  # fmt: skip
    start = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        parts = list(pool.map(run_chunk, jobs))
    got = {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
    ok = got["ok"]
    floor = got["floor"][ok].astype(np.int64)
    print(f"{args.preset} preset, {args.n} trials (seed {args.seed}), {ok.sum()} ok, "
          f"hang rate {1 - floor.mean():.1%}, K = {args.k}, "
          f"{time.perf_counter() - start:.0f} s with {args.workers} workers")  # fmt: skip
    print(f"{'copies':34s} {'kept':>7s}  {'mixed':>7s}  {'AUC':>6s}  "
          f"{'F1 h':>5s}  {'F1 f':>5s}  {'acc':>6s}  failed")  # fmt: skip
    summarise(f"released state, {args.resim_sigma_mm:g} mm per vertex", floor,
              got["resim_floor"][ok], got["resim_ok"][ok])  # fmt: skip
    summarise(f"placement, {args.sigma_mm:g} mm per axis", floor,
              got["place_floor"][ok], got["place_ok"][ok])  # fmt: skip


if __name__ == "__main__":
    main()
