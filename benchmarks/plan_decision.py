"""The release planner's compute per decision, on the shipped models, one core.

    .venv/bin/python benchmarks/plan_decision.py [--decisions 50] [--threads 1]
        [--models paper]    # or paper-text: pretrained/{models}-state, -classify

Times what `hangnet plan` counts as compute (never the simulation, which on a
robot is real time):
- `state`, release only: `plan_release` for random grasp vertices;
- `state`, grasp and release: the first decision (the grasp search), from a
  fresh planner each time;
- `image`: one `ImageSearch.observe` (the classifier on one depth image),
  on the shipped example images.
The goals are printed as ratios (above 1: met): 1 s per state decision, 0.2 s
per image.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

import hangnet
from hangnet.models.depth_input import read_depth_file
from hangnet.plan import model_config
from hangnet.plan.image_planner import ImageSearch
from hangnet.plan.planners import StatePlanner

ROOT = Path(__file__).resolve().parent.parent
PRETRAINED = ROOT / "pretrained"


def example_images(models: str) -> list:
    folder = PRETRAINED / ("examples" if models == "paper" else f"{models}-examples")
    return [read_depth_file(p) for p in sorted(folder.glob("*.png"))]


def seconds(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def report(name: str, times: list[float], goal_s: float) -> None:
    median, worst = statistics.median(times), max(times)
    print(f"{name:<34} median {median * 1000:8.1f} ms   max {worst * 1000:8.1f} ms   "
          f"goal {goal_s:.1f} s: x{goal_s / worst:.1f}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--models", default="paper", choices=("paper", "paper-text"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    state = hangnet.load_model(PRETRAINED / f"{args.models}-state")
    image = hangnet.load_model(PRETRAINED / f"{args.models}-classify")
    cfg = model_config(state)
    rng = np.random.default_rng(0)
    hangnet.plan_release(state, 0)  # warm up (grid, reachability)
    vertices = iter(rng.integers(0, state.n_vertices, args.decisions))
    report("state, release only", seconds(lambda: hangnet.plan_release(state, next(vertices)),
                                          args.decisions), 1.0)  # fmt: skip
    first = seconds(lambda: StatePlanner(cfg, state).choose(np.array([-1]), np.zeros(1, np.uint64)),
                    5)  # fmt: skip
    report("state, grasp and release (first)", first, 1.0)
    images = example_images(args.models)
    search = ImageSearch(image, np.zeros((args.decisions * len(images) + 1, 3)), stop_at=None)
    search.observe(images[0])  # warm up
    per_image = []
    for _ in range(args.decisions):
        for depth in images:
            t0 = time.perf_counter()
            search.observe(depth)
            per_image.append(time.perf_counter() - t0)
    report("image, one observation", per_image, 0.2)
    print(f"threads {torch.get_num_threads()}, torch {torch.__version__}")


if __name__ == "__main__":
    main()
