"""The cross-engine check: the same trials in hangnet's solver and in Blender's cloth.

Both engines get the same N initial states (pin vertex, pin location, yaw),
drawn from the config and seed exactly as the generator draws them. The
report says how often their labels agree, how their hang rates and centre-of-
mass trajectories differ, how deep each lets the cloth sink into the floor and
the hanger, and how the hang probability falls with the pin's offset along
the bar. Cloth dropping onto a bar is chaotic, so full agreement is not the
goal: Blender agrees with itself on 28 of 30 labels between quality 3 and 5.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from hangnet.config import ENGINES, Config  # noqa: E402
from hangnet.sim.records import STATUS_OK, TrialBatch  # noqa: E402
from hangnet.sim.sampling import sample_seeds  # noqa: E402
from hangnet.sim.world import World  # noqa: E402

OFFSET_BINS = np.arange(0.0, 1.3, 0.1)  # |y| of the pin, m: the paper's spread is 0.4


# --- running both engines --------------------------------------------------------


def run_engine(cfg: Config, name: str, seeds, workers: int, progress: bool):
    """Engine `name` on `seeds`, with every frame kept, in batches of the config's size.

    hangnet's engine takes its rest shapes from the cache (computed first, by
    `workers` processes, if missing) and runs on `workers` threads; Blender
    runs `workers` processes.
    """
    from hangnet.sim.engine import make_engine
    from hangnet.sim.rest import RestShapes

    cfg = _with_engine(cfg, name)
    rest = None
    if name == "hangnet":
        from hangnet.data.runtime import ensure_rest_shapes, make_executor

        pool = make_executor(cfg, workers, "cpu", compile=False)
        try:
            path = ensure_rest_shapes(cfg, pool, progress)
            rest = None if path is None else RestShapes.load(path)
        finally:
            pool.shutdown()
        torch.set_num_threads(workers)
    engine = make_engine(cfg, "cpu", rest_shapes=rest, workers=workers)
    size = cfg.generation.batch_size
    bar = tqdm(total=len(seeds), desc=f"{name} trials", unit="trial", disable=not progress)
    parts = [
        engine.run(seeds[k : k + size], record_frames=True, on_done=bar.update)
        for k in range(0, len(seeds), size)
    ]
    bar.close()
    return _concat(parts)


def _concat(parts: list[TrialBatch]) -> TrialBatch:
    """The parts' trials and their frames, in order."""
    batch = TrialBatch.concat(parts)
    batch.frames = np.concatenate([p.frames for p in parts], axis=1)
    return batch


# --- comparing ---------------------------------------------------------------------


def penetration(frames: np.ndarray, world: World) -> dict:
    """Deepest sinking (m) of any vertex into the floor and into the hanger, per trial.

    `frames` is [T, B, V, 3]. Depth is measured from the solid's surface
    (the cloth's thickness, outside it, is not counted).
    """
    x = torch.tensor(frames, dtype=torch.float32).permute(3, 0, 1, 2)  # [3, T, B, V]
    floor = torch.zeros(frames.shape[1])
    hanger = torch.zeros(frames.shape[1])
    floors = World(world.planes, (), (), world.gravity)
    hangers = World((), world.capsules, world.boxes, world.gravity)
    for part, out in ((floors, floor), (hangers, hanger)):
        if part.empty:
            continue
        sd, _ = part.signed_distance(x)
        out += (-sd).clamp_min(0).amax(dim=(0, 2))
    return {"floor": floor.numpy(), "hanger": hanger.numpy()}


def _quantiles(values: np.ndarray) -> dict:
    if len(values) == 0:
        return {"median": None, "p90": None, "max": None}
    return {
        "median": float(np.median(values)),
        "p90": float(np.quantile(values, 0.9)),
        "max": float(values.max()),
    }


def compare(cfg: Config, runs: dict[str, TrialBatch]) -> dict:
    """The cross-check's numbers, as a JSON-ready dict."""
    h, b = runs["hangnet"], runs["blender"]
    both = (h.status == STATUS_OK) & (b.status == STATUS_OK)
    # Rows: hangnet's label; columns: Blender's (0 hanged, 1 floor).
    confusion = np.zeros((2, 2), dtype=int)
    np.add.at(confusion, (h.floor[both], b.floor[both]), 1)
    gap = np.linalg.norm(h.com[both] - b.com[both], axis=-1)  # [K, T]
    world = World.from_config(cfg.scene)
    engines = {}
    for name, run in runs.items():
        ok = run.status == STATUS_OK
        sink = penetration(run.frames[:, ok], world)
        engines[name] = {
            "ok": int(ok.sum()),
            "failed": int((~ok).sum()),
            "hang_rate": float(1 - run.floor[ok].mean()) if ok.any() else None,
            "penetration_floor_m": _quantiles(sink["floor"]),
            "penetration_hanger_m": _quantiles(sink["hanger"]),
            "hang_by_offset": _hang_by_offset(run, ok),
            "failure_reasons": _reasons(run),
        }
    agreement, chance = _agreement(confusion)
    return {
        "n": int(len(h.status)),
        "seed": cfg.seed,
        "both_ok": int(both.sum()),
        "agreement": agreement,
        # What two independent labellers with these hang rates would agree on,
        # and Cohen's kappa: 0 is no better than that, 1 is full agreement.
        "chance_agreement": chance,
        "kappa": (agreement - chance) / (1 - chance) if chance is not None and chance < 1 else None,
        "confusion": confusion.tolist(),
        "com_gap_m": {
            "t": list(range(gap.shape[1])),
            "median": np.median(gap, 0).tolist() if len(gap) else [],
            "p90": np.quantile(gap, 0.9, axis=0).tolist() if len(gap) else [],
        },
        "engines": engines,
        "blender_version": cfg.engine.version,
        "bar_end_m": _bar_end(world),
    }


def _bar_end(world: World):
    """Where the bar's surface ends along y, for the offset plot: its farther
    end point plus its cap (the radius)."""
    bar = world.bar()
    if bar is None:
        return None
    return float(max(abs(bar.start[1]), abs(bar.end[1])) + bar.radius)


def _agreement(confusion: np.ndarray):
    total = confusion.sum()
    if total == 0:
        return None, None
    observed = np.trace(confusion) / total
    rows, cols = confusion.sum(1) / total, confusion.sum(0) / total
    return float(observed), float(rows @ cols)


def _reasons(run: TrialBatch) -> dict:
    """How many failed trials gave each reason (Blender names them; hangnet does not)."""
    counts: dict[str, int] = {}
    for status, reason in zip(run.status, getattr(run, "reasons", [""] * len(run.status))):
        if status != STATUS_OK:
            key = reason or "diverged or not static"
            counts[key] = counts.get(key, 0) + 1
    return counts


def _hang_by_offset(run: TrialBatch, ok: np.ndarray) -> dict:
    """Hang rate and count per bin of the pin's |y| (its offset along the bar)."""
    offset = np.abs(run.pin_xyz[ok, 1])
    hanged = run.floor[ok] == 0
    which = np.digitize(offset, OFFSET_BINS) - 1
    rate, count = [], []
    for k in range(len(OFFSET_BINS)):
        sel = which == k
        count.append(int(sel.sum()))
        rate.append(float(hanged[sel].mean()) if sel.any() else None)
    return {"bin_start_m": OFFSET_BINS.tolist(), "hang_rate": rate, "count": count}


# --- the report ----------------------------------------------------------------------


def plot_offset(summary: dict, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, colour in zip(ENGINES, ("tab:blue", "tab:orange")):
        by = summary["engines"][name]["hang_by_offset"]
        centres = np.asarray(by["bin_start_m"]) + 0.05
        rate = np.array([np.nan if r is None else r for r in by["hang_rate"]])
        count = np.maximum(np.asarray(by["count"]), 1)
        err = np.sqrt(np.nan_to_num(rate) * (1 - np.nan_to_num(rate)) / count)
        ax.errorbar(centres, rate, yerr=err, marker="o", capsize=3, color=colour, label=name)
    bar_end = summary.get("bar_end_m")
    if bar_end is not None:
        ax.axvline(bar_end, color="grey", ls="--", lw=1)
        ax.text(bar_end + 0.01, 0.95, "bar end", color="grey", va="top",
                transform=ax.get_xaxis_transform())  # fmt: skip
    ax.set_xlabel("pin offset along the bar |y| (m)")
    ax.set_ylabel("hang probability")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"Hang probability against pin offset ({summary['n']} trials)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_com_gap(summary: dict, dt: float, path: Path) -> None:
    gap = summary["com_gap_m"]
    t = np.asarray(gap["t"]) * dt
    fig, ax = plt.subplots(figsize=(6, 4))
    if gap["median"]:
        ax.plot(t, gap["median"], label="median")
        ax.plot(t, gap["p90"], label="90th percentile")
        ax.legend()
    else:  # no trial finished in both engines: an empty plot, not a crash that loses the run
        ax.text(0.5, 0.5, "no trial finished in both engines", ha="center", va="center",
                transform=ax.transAxes)  # fmt: skip
    ax.set_xlabel("time after release (s)")
    ax.set_ylabel("|CoM hangnet - CoM Blender| (m)")
    ax.set_title(f"Centre-of-mass gap between engines ({summary['both_ok']} trials)")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _pct(x) -> str:
    return "–" if x is None else f"{x:.1%}"


def _cm(q: dict) -> str:
    if q["median"] is None:
        return "–"
    return f"{100 * q['median']:.1f} / {100 * q['p90']:.1f} / {100 * q['max']:.1f}"


def report_markdown(summary: dict, wall: dict) -> str:
    (hh, hf), (fh, ff) = summary["confusion"]
    e = summary["engines"]
    gap = summary["com_gap_m"]
    agreement = summary["agreement"]
    kappa = "–" if summary["kappa"] is None else f"{summary['kappa']:.2f}"
    lines = [
        f"# Cross-engine check: hangnet against Blender {summary['blender_version']}",
        "",
        f"{summary['n']} trials (seed {summary['seed']}), the same pins in both engines; "
        f"{summary['both_ok']} finished in both.",
        "",
        f"**Label agreement: {_pct(agreement)}** ({hh + ff} of {summary['both_ok']}). "
        f"Two independent labellers with these hang rates would agree on "
        f"{_pct(summary['chance_agreement'])}, so Cohen's kappa is {kappa}.",
        "",
        "| hangnet \\ Blender | hanged | floor |",
        "|---|---|---|",
        f"| hanged | {hh} | {hf} |",
        f"| floor | {fh} | {ff} |",
        "",
        "| engine | ok | failed | hang rate | floor sinking, cm (median / p90 / max) "
        "| hanger sinking, cm | wall s |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in ENGINES:
        s = e[name]
        rate = "–" if s["hang_rate"] is None else f"{s['hang_rate']:.1%}"
        lines.append(
            f"| {name} | {s['ok']} | {s['failed']} | {rate} | {_cm(s['penetration_floor_m'])} "
            f"| {_cm(s['penetration_hanger_m'])} | {wall[name]:.0f} |"
        )
    if gap["median"]:
        last = len(gap["t"]) - 1
        picks = sorted({k for k in (0, 12, 24, 36) if k < last} | {last})
        lines += [
            "",
            "Centre-of-mass gap between the engines (m), over trials that finished in both:",
            "",
            "| frame | " + " | ".join(str(gap["t"][k]) for k in picks) + " |",
            "|---|" + "---|" * len(picks),
            "| median | " + " | ".join(f"{gap['median'][k]:.3f}" for k in picks) + " |",
            "| p90 | " + " | ".join(f"{gap['p90'][k]:.3f}" for k in picks) + " |",
        ]
    for name in ENGINES:
        for reason, count in e[name]["failure_reasons"].items():
            lines.append(f"\n{name}: {count} failed: {reason}")
    lines += [
        "",
        "![hang probability against offset](offset.png)",
        "",
        "![centre-of-mass gap](com_gap.png)",
        "",
        "Sinking is the deepest any vertex went below the surface of the floor or of the "
        "hanger's bar and posts, in any frame. Frame 0 is the release.",
    ]
    return "\n".join(lines) + "\n"


def crosscheck(
    cfg: Config,
    n: int,
    out: str | Path,
    workers: int = 1,
    progress: bool = True,
) -> dict:
    """Run both engines on the same n trials and write the report to `out`."""
    from hangnet.data.generate import with_engine_version
    from hangnet.errors import HangnetError

    if n <= 0:
        raise HangnetError(f"--n must be positive (got {n})")
    if workers <= 0:
        raise HangnetError(f"--workers must be positive (got {workers})")
    cfg = with_engine_version(_with_engine(cfg, "blender"))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = sample_seeds(cfg.seed, np.arange(n))
    runs, wall = {}, {}
    for name in ENGINES:
        t0 = time.perf_counter()
        runs[name] = run_engine(cfg, name, seeds, workers, progress)
        wall[name] = time.perf_counter() - t0
    summary = compare(cfg, runs)
    summary["wall_s"] = wall
    (out / "crosscheck.json").write_text(json.dumps(summary, indent=2))
    plot_offset(summary, out / "offset.png")
    plot_com_gap(summary, cfg.protocol.frame_dt_s, out / "com_gap.png")
    (out / "report.md").write_text(report_markdown(summary, wall))
    kept = ("com", "floor", "status", "pin_xyz", "pin_vertex")
    arrays = {f"{name}_{k}": getattr(runs[name], k) for name in ENGINES for k in kept}
    np.savez_compressed(out / "trials.npz", **arrays)
    return summary


def _with_engine(cfg: Config, name: str) -> Config:
    """The config with `engine.name` set to `name`, the rest of `engine` kept."""
    return cfg.model_copy(update={"engine": cfg.engine.model_copy(update={"name": name})})
