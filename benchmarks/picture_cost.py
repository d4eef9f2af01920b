"""What drawing the robot and the room costs a trial: `paper` against `paper-robot`.

    .venv/bin/python benchmarks/picture_cost.py [--trials 512] [--batch 256] [--rounds 3]

One worker on one thread (as each generator worker runs) simulates the same
trials of both presets in turn, A B A B, after a warm-up of each; the two
differ only in their pictures (tests/test_picture.py). It prints each round's
seconds per trial, the depth phase's share, and the ratio paper-robot / paper
against its goal: at most 1.10 (ratio of goal to measured above 1: met).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from hangnet.presets import preset
from hangnet.sim.sampling import sample_seeds
from hangnet.sim.trial import Simulator

GOAL = 1.10


def seconds_per_trial(sim: Simulator, batches) -> tuple[float, float]:
    """(whole, depth phase) seconds per trial over `batches`."""
    timings: dict[str, float] = {}
    start = time.perf_counter()
    n = 0
    for _, out in sim.run_batches(batches, timings=timings):
        n += len(out.status)
    return (time.perf_counter() - start) / n, timings.get("depth", 0.0) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=512)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    names = ("paper", "paper-robot")
    sims = {name: Simulator(preset(name).with_batch(args.batch)) for name in names}
    batches = [(s, sample_seeds(0, np.arange(s, s + args.batch)))
               for s in range(0, args.trials, args.batch)]  # fmt: skip
    for sim in sims.values():  # warm-up: Numba's caches, the first shard's allocations
        sim.run(sample_seeds(99, np.arange(16)))
    ratios = []
    for r in range(args.rounds):
        row = {name: seconds_per_trial(sim, batches) for name, sim in sims.items()}
        ratios.append(row["paper-robot"][0] / row["paper"][0])
        cells = "  ".join(f"{name} {whole * 1000:.1f} ms/trial (depth {depth * 1000:.1f})"
                          for name, (whole, depth) in row.items())  # fmt: skip
        print(f"round {r + 1}: {cells}  ratio {ratios[-1]:.3f}")
    median = statistics.median(ratios)
    print(f"paper-robot / paper: median {median:.3f} over {args.rounds} rounds "
          f"(goal at most {GOAL}: x{GOAL / median:.2f})")  # fmt: skip


if __name__ == "__main__":
    main()
