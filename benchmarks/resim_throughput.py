"""Re-drop throughput (`hangnet resim`): copies per second, and 15,000 x 8 projected.

    .venv/bin/python benchmarks/resim_throughput.py [--trials 512] [--k 8] [--sigma-mm 1]

On the paper-text preset, one worker on one thread, as `hangnet resim
--workers W` runs one per core.
It re-runs the trials up to the release (the settle, timed apart), then drops
K copies of each with the early stop and, for comparison, the same copies to
the end (`--trajectories`). The issue's goal is printed as a ratio (above 1:
met): K = 8 copies of 15,000 samples in 20 minutes on the 2-core machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from hangnet.presets import preset
from hangnet.sim.replicas import replicate_outcomes
from hangnet.sim.sampling import sample_seeds
from hangnet.sim.trial import Simulator

GOAL_S = 20 * 60
SAMPLES, CORES = 15_000, 2


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=512)
    parser.add_argument("--k", type=int, default=8)
    parser.add_argument("--sigma-mm", type=float, default=1.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    sim = Simulator(preset("paper-text"))
    sim.run(sample_seeds(99, np.arange(32)))  # warm-up: kernels compiled, caches filled
    seeds = sample_seeds(7, np.arange(args.trials))
    t0 = time.perf_counter()
    pending = list(sim.settle_batches([((0, args.trials), seeds)]))[0]
    settle_s = time.perf_counter() - t0
    ok = pending.settled
    rows = {}
    for name, full in (("early stop", False), ("to the end", True)):
        t0 = time.perf_counter()
        out = replicate_outcomes(sim, pending.shape, seeds, args.k, args.sigma_mm / 1000, ok,
                                 trajectories=full)  # fmt: skip
        rows[name] = (time.perf_counter() - t0, out)
    print(f"{args.trials} paper-text trials, K = {args.k}, sigma {args.sigma_mm} mm, one thread")
    print(
        f"settle (re-run to the release): {settle_s:.1f} s, {args.trials / settle_s:.1f} trials/s"
    )
    print(f"{'drops':<12}{'s':>8}{'copies/s':>10}{'frames/copy':>13}{'15k x K (min)':>15}"
          f"{'goal ratio':>12}")  # fmt: skip
    for name, (seconds, out) in rows.items():
        copies = int(out.ok.sum())
        per_sample = (settle_s + seconds) / args.trials  # one core
        projected = per_sample * SAMPLES / CORES
        print(f"{name:<12}{seconds:>8.1f}{copies / seconds:>10.1f}"
              f"{out.lane_frames / max(copies, 1):>13.1f}{projected / 60:>15.1f}"
              f"{GOAL_S / projected:>12.2f}")  # fmt: skip
    same = np.array_equal(rows["early stop"][1].floor, rows["to the end"][1].floor)
    print(f"outcomes identical with and without the early stop: {same}")


if __name__ == "__main__":
    main()
