"""The chosen grasp's release map, simulated: where along the bar and how high it hangs.

    .venv/bin/python benchmarks/grasp_sweep.py [--models paper] [--drops 48]
        [--y-step 0.08] [--z-step 0.05] [--png docs/plan-paper-500/grasp-sweep.png]

For the grasp that the `state` planner chooses (`--grasp choose`), it lets the
garment go `--drops` times at each point of a grid along the bar (y) against
height (z), at the planner's own distance across the bar (x), each drop with
5 mm of placement noise, and prints the fraction that hung beside the state
model's P(hang). The state planner's choice is marked. This is the ground
truth that the planner's rule for a chosen grasp (the point nearest the
bar's middle among those the model rates as good as its best) is judged by.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from hangnet.models.files import load_model
from hangnet.plan import model_config
from hangnet.plan.execute import hanged, simulate_releases
from hangnet.plan.planners import StatePlanner

ROOT = Path(__file__).resolve().parent.parent
NOISE_M = 0.005


def sweep_points(planner: StatePlanner, x: float, y_step: float, z_step: float) -> np.ndarray:
    """Grid points [K, 3] over the region's length and height at distance x across the bar."""
    ys = np.arange(planner.region.y[0], planner.region.y[1] + 1e-9, y_step)
    zs = np.arange(planner.region.z[0], planner.region.z[1] + 1e-9, z_step)
    return np.array([(x, y, z) for y in ys for z in zs]).round(4)


def hang_rates(sim, vertex: int, points: np.ndarray, drops: int, seed: int) -> np.ndarray:
    """The fraction [K] of `drops` noisy releases at each point that hung."""
    rng = np.random.default_rng(seed)
    aims = points[:, None] + rng.standard_normal((len(points), drops, 3)) * NOISE_M
    floor, status = simulate_releases(
        sim, np.full(len(points) * drops, vertex), aims.reshape(-1, 3)
    )
    return hanged(floor, status).reshape(len(points), drops).mean(1)


def print_table(points, values, fmt: str, title: str) -> None:
    ys, zs = np.unique(points[:, 1]), np.unique(points[:, 2])
    print(f"\n{title}\n  y \\ z  " + " ".join(f"{z:5.2f}" for z in zs))
    for y in ys:
        row = [values[(points[:, 1] == y) & (points[:, 2] == z)][0] for z in zs]
        print(f"{y:+7.2f}  " + " ".join(format(v, fmt) for v in row))


def plot(points, rate, log_floor, choice, path: Path, vertex: int, drops: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ys, zs = np.unique(points[:, 1]), np.unique(points[:, 2])
    extent = (ys[0], ys[-1], zs[0], zs[-1])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    panels = [
        (rate, f"simulated: hanged of {drops} drops (5 mm noise)", (0, 1)),
        (log_floor, "state model: log10 P(floor)", None),
    ]
    for ax, (values, title, lim) in zip(axes, panels):
        grid = values.reshape(len(ys), len(zs)).T
        vmin, vmax = lim or (None, None)
        im = ax.imshow(grid, origin="lower", extent=extent, aspect="auto", vmin=vmin, vmax=vmax)
        ax.plot(choice[1], choice[2], "r*", ms=14, label="state planner's choice")
        ax.set(xlabel="y along the bar (m)", ylabel="release height z (m)", title=title)
        fig.colorbar(im, ax=ax)
    axes[0].legend(loc="lower left")
    fig.suptitle(f"grasp vertex {vertex}, released at x = {choice[0]:.3f} m")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"\nwrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="paper", choices=("paper", "paper-text"))
    parser.add_argument("--drops", type=int, default=48)
    parser.add_argument("--y-step", type=float, default=0.08)
    parser.add_argument("--z-step", type=float, default=0.05)
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--png", type=Path, default=None)
    args = parser.parse_args()

    from hangnet.sim.trial import Simulator

    state = load_model(ROOT / "pretrained" / f"{args.models}-state")
    cfg = model_config(state)
    planner = StatePlanner(cfg, state)
    vertex, choice, p_choice, _ = planner.decide(-1, 0)
    print(f"state planner: grasp {vertex} at {np.round(choice, 4)} m, P(hang) {p_choice:.5f}")
    points = sweep_points(planner, float(choice[0]), args.y_step, args.z_step)
    t0 = time.perf_counter()
    sim = Simulator(cfg, compile=True)
    rate = hang_rates(sim, vertex, points, args.drops, args.seed)
    at_choice = hang_rates(sim, vertex, choice[None], args.drops, args.seed + 1)[0]
    print(f"{len(points)} points x {args.drops} drops in {time.perf_counter() - t0:.0f} s")
    p_floor = state.predict(np.full(len(points), vertex), points)["p_floor"]
    print_table(points, rate, "5.2f", "simulated: fraction hanged")
    log_floor = np.log10(np.maximum(p_floor, 1e-6))
    print_table(points, log_floor, "+5.1f", "state model: log10 P(floor)")
    print(f"\nhanged: over the map {rate.mean():.3f}, at its best point {rate.max():.3f}, "
          f"at the state planner's choice {at_choice:.3f}")  # fmt: skip
    if args.png:
        plot(points, rate, log_floor, choice, args.png, vertex, args.drops)


if __name__ == "__main__":
    main()
