"""The planner run's report: success rates with intervals, and what the planners saw.

- `success.png`: each planner's success rate with its 95 % interval.
- `maps.png`: for a few grasps, the state model's P(hang) over the release
  region (along the bar against height, across the bar at its centre), the
  simulated outcomes of releases on a coarse grid over it, and the planners'
  choices for that grasp.
- `grasp_map.png`: the best P(hang) the state model finds for each grasp
  vertex, drawn on the flat garment: where to pick it up.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hangnet.plan.execute import simulate_releases  # noqa: E402
from hangnet.plan.planners import GRASP_GRID, best_release  # noqa: E402
from hangnet.plan.region import ReleaseRegion, candidate_points, reachable  # noqa: E402
from hangnet.sim.records import STATUS_OK  # noqa: E402

MAP_GRASPS = 3
MAP_GRID = (41, 33)  # along the bar, up: the model's P(hang)
OUTCOME_GRID = (11, 7)  # along, up: simulated releases


def write_report(out: Path, result: dict, sim, state) -> Path:
    summary, parts = result["summary"], result["parts"]
    plot_success(summary["planners"], out / "success.png")
    lines = [
        "# Release planner: closed loop in simulation",
        "",
        _describe(summary["run"]),
        "",
        "| planner | hanged | success | 95 % interval | failed trials | images / decision "
        "| compute / decision | mean predicted P(hang) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary["planners"].items():
        lo, hi = s["interval_95"]
        p = s["mean_predicted_p_hang"]
        lines.append(
            f"| {name} | {s['hanged']} / {s['trials']} | {s['success_rate']:.1%} | "
            f"{lo:.1%}-{hi:.1%} | {s['failed_trials']} | {s['images_per_decision']:.1f} | "
            f"{s['seconds_per_decision'] * 1000:.1f} ms | {'-' if p is None else f'{p:.3f}'} |"
        )
    if "image" in summary["planners"]:
        lines += ["", _describe_image(summary["run"], summary["planners"]["image"])]
    lines += ["", "![success](success.png)", ""]
    if state is not None:
        grasps = _map_grasps(parts)
        plot_maps(out, sim, state, grasps, parts)
        plot_grasp_map(sim, state, out / "grasp_map.png")
        lines += [
            f"P(hang) under the state model for grasps {', '.join(map(str, grasps))}, beside "
            "simulated releases on a coarse grid (o hanged, x floor), with each planner's "
            "choice for that grasp:",
            "",
            "![maps](maps.png)",
            "",
            "The best P(hang) the state model finds for each grasp vertex, on the flat garment:",
            "",
            "![grasp map](grasp_map.png)",
        ]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _describe(run: dict) -> str:
    grasp = (
        "random grasps (the dataset's pin vertex)"
        if run["grasp"] == "given"
        else ("grasps chosen by the planner (random and centre keep their own)")
    )
    return (
        f"{run['trials']} trials (seed {run['seed']}), {grasp}; placement noise "
        f"{run['noise_mm']} mm per axis; image and simulate planners visit {run['m']} "
        f"candidates, the oracle drops {run['k']} times at each. Compute excludes simulation."
    )


def _describe_image(run: dict, image: dict) -> str:
    if run.get("stop_at") is None:
        return "The image planner saw all its candidates and went back to the best."
    return (
        f"The image planner let go on sight in {image['released_on_sight']} of "
        f"{image['trials']} trials, where a view's P(hang) reached {run['stop_at']}; "
        "in the others it went back to the best of its views."
    )


def plot_success(planners: dict, path: Path) -> None:
    names = list(planners)
    rate = np.array([planners[n]["success_rate"] for n in names])
    lo = np.array([planners[n]["interval_95"][0] for n in names])
    hi = np.array([planners[n]["interval_95"][1] for n in names])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(names, rate * 100, color="tab:green", alpha=0.8)
    below, above = np.clip(rate - lo, 0, None), np.clip(hi - rate, 0, None)
    ax.errorbar(names, rate * 100, yerr=[below * 100, above * 100], fmt="none",
                ecolor="k", capsize=4)  # fmt: skip
    ax.set_ylabel("garments hanged (%)")
    ax.set_ylim(0, 100)
    ax.set_title("Success per planner, with 95 % intervals")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _map_grasps(parts: dict) -> list[int]:
    """The first distinct grasps of the run (the chosen one, when planners choose)."""
    vertices = next(iter(parts.values()))["vertex"]
    for name in ("state", "image", "simulate"):
        if name in parts:
            vertices = np.concatenate([parts[name]["vertex"], vertices])
            break
    return list(dict.fromkeys(int(v) for v in vertices))[:MAP_GRASPS]


def _plane(sim, along: int, up: int) -> tuple[np.ndarray, ReleaseRegion]:
    region = ReleaseRegion.default(sim.cfg)
    x = float(np.mean(region.x))
    flat = ReleaseRegion((x, x), region.y, region.z)
    return flat.grid((1, along, up)), flat


def plot_maps(out: Path, sim, state, grasps: list[int], parts: dict) -> None:
    points, region = _plane(sim, *MAP_GRID)
    coarse, _ = _plane(sim, *OUTCOME_GRID)
    coarse = coarse[reachable(sim.cfg, coarse)]
    fig, axes = plt.subplots(1, len(grasps), figsize=(4.2 * len(grasps), 4), squeeze=False)
    for ax, g in zip(axes[0], grasps):
        _, _, p_hang = best_release(state, g, points)
        ax.imshow(p_hang.reshape(MAP_GRID).T, origin="lower", vmin=0, vmax=1, cmap="viridis",
                  extent=(*region.y, *region.z), aspect="auto")  # fmt: skip
        floor, status = _outcomes(out, sim, g, coarse)
        for mask, marker, colour in ((floor == 0, "o", "w"), (floor == 1, "x", "r")):
            sel = mask & (status == STATUS_OK)
            ax.scatter(coarse[sel, 1], coarse[sel, 2], marker=marker, c=colour, s=18)
        for name, style in (("state", "*"), ("image", "P"), ("simulate", "D")):
            if name in parts and (parts[name]["vertex"] == g).any():
                xyz = parts[name]["xyz"][parts[name]["vertex"] == g][0]
                ax.scatter(xyz[1], xyz[2], marker=style, s=120, c="orange", edgecolors="k",
                           label=name)  # fmt: skip
        ax.set_title(f"grasp vertex {g}")
        ax.set_xlabel("along the bar, y (m)")
        ax.set_ylabel("release height, z (m)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="lower right", fontsize=7)
    fig.suptitle("P(hang) (state model; colour 0-1) and simulated releases (o hanged, x floor)")
    fig.tight_layout()
    fig.savefig(out / "maps.png", dpi=110)
    plt.close(fig)


def _outcomes(out: Path, sim, vertex: int, points: np.ndarray):
    """Simulated releases of `vertex` at `points`, cached in DIR/maps/."""
    path = out / "maps" / f"outcomes-{vertex}.npz"
    if path.exists():
        data = np.load(path)
        if np.array_equal(data["points"], points):
            return data["floor"], data["status"]
    floor, status = simulate_releases(sim, np.full(len(points), vertex), points)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, points=points, floor=floor, status=status)
    return floor, status


def plot_grasp_map(sim, state, path: Path) -> None:
    candidates = candidate_points(sim.cfg, ReleaseRegion.default(sim.cfg), GRASP_GRID)
    best = np.array([best_release(state, v, candidates)[1] for v in range(state.n_vertices)])
    rest = sim.garment.rest_positions.numpy()
    fig, ax = plt.subplots(figsize=(5, 4.3))
    dots = ax.scatter(rest[:, 0], rest[:, 1], c=best, vmin=0, vmax=1, cmap="viridis", s=40,
                      marker="s")  # fmt: skip
    fig.colorbar(dots, ax=ax, label="best P(hang) over release points")
    ax.set_aspect("equal")
    ax.set_xlabel("x on the flat garment (m)")
    ax.set_ylabel("y on the flat garment (m)")
    ax.set_title(f"Where to grasp\n{int((best >= 0.9).sum())} of {len(best)} vertices reach "
                 "P(hang) 0.9", fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
