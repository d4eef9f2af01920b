"""Planners judged in closed loop: every chosen release is simulated (`hangnet plan`).

Trial i of a run with seed S draws its grasp as the dataset draws its pin
vertex (`sample_pins` with the i-th per-sample seed of S), and its placement
noise from its own stream (`plan.execute`); every planner meets the same
grasps and the same noise. A success is a garment that settled, was let go
at the executed point, and hung (eq. 2).

Results are written per planner and chunk of trials under DIR/parts, so a
killed run resumes where it stopped and a finished chunk is never redone.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hangnet.errors import HangnetError
from hangnet.outputs import claim_folder, say
from hangnet.plan.execute import hanged, placement_noise, simulate_releases
from hangnet.plan.image_planner import STOP_AT, ImagePlanner, check_stop_at
from hangnet.plan.planners import (
    PLANNERS,
    CentrePlanner,
    RandomPlanner,
    SimulatePlanner,
    StatePlanner,
    check_count,
)
from hangnet.sim.records import STATUS_OK

CHUNK = 64
RUN_FILE = "plan_run.json"


@dataclass(frozen=True)
class PlanRun:
    """What a run is: its outcome depends on every field (so resuming checks them all)."""

    trials: int
    seed: int
    planners: tuple[str, ...]
    grasp: str  # "given": the trial's vertex; "choose": the planner picks it
    m: int  # candidates the image and simulate planners visit
    k: int  # the oracle's drops per candidate
    noise_mm: float  # placement noise, per axis
    models: tuple[str, ...]
    config: dict
    stop_at: float | None = STOP_AT  # the image planner lets go on sight at this P(hang)

    def check(self) -> PlanRun:
        check_count("--trials", self.trials)
        check_count("--m", self.m)
        check_count("--k", self.k)
        unknown = [p for p in self.planners if p not in PLANNERS]
        if unknown or not self.planners:
            raise HangnetError(f"unknown planner {unknown or '(none)'}: use {', '.join(PLANNERS)}")
        if self.grasp not in ("given", "choose"):
            raise HangnetError(f"--grasp must be given or choose (got {self.grasp!r})")
        if self.noise_mm < 0:
            raise HangnetError(f"--noise-mm must be non-negative (got {self.noise_mm})")
        check_stop_at(self.stop_at)
        return self


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a binomial rate."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # Clamped to contain p: at p = 0 or 1 rounding leaves a bound a hair inside it.
    return (max(min(centre - half, p), 0.0), min(max(centre + half, p), 1.0))


def models_needed(planner: str, grasp: str) -> set[str]:
    """The models ("state", "image") a planner cannot run without: choosing the grasp,
    the image and simulate planners take the state model's."""
    needed = {"state": {"state"}, "image": {"image"}}.get(planner, set())
    if grasp == "choose" and planner in ("image", "simulate"):
        needed = needed | {"state"}
    return needed


def make_planners(run: PlanRun, cfg, sim, state, image) -> dict:
    """The run's planners, each with the models it needs (a one-line error if absent)."""
    given = {"state": state, "image": image}
    for name in run.planners:
        for need in sorted(models_needed(name, run.grasp)):
            if given[need] is None:
                kind = "a state model" if need == "state" else "an image classifier"
                raise HangnetError(f"planner {name} needs {kind}: add its MODEL_DIR")
    make = {
        "random": lambda: RandomPlanner(cfg),
        "centre": lambda: CentrePlanner(cfg),
        "state": lambda: StatePlanner(cfg, state),
        "image": lambda: ImagePlanner(
            cfg, sim, image, state, run.m, stop_at=run.stop_at, noise_m=run.noise_mm / 1000
        ),
        "simulate": lambda: SimulatePlanner(cfg, sim, state, run.m, run.k, run.noise_mm / 1000),
    }
    return {name: make[name]() for name in run.planners}


def trial_grasps(sim, seeds: np.ndarray, grasp: str) -> np.ndarray:
    """Each trial's held vertex (the dataset's draw), or -1 where the planner chooses."""
    from hangnet.sim.sampling import sample_pins

    if grasp == "choose":
        return np.full(len(seeds), -1, np.int64)
    return sample_pins(sim.cfg, seeds, sim.garment.n_vertices)[0]


def run_chunk(run: PlanRun, planner, sim, lo: int, hi: int) -> dict:
    """Plan, execute with placement noise and simulate trials lo..hi-1 for one planner."""
    from hangnet.sim.sampling import sample_seeds

    seeds = sample_seeds(run.seed, np.arange(lo, hi))
    choice = planner.choose(trial_grasps(sim, seeds, run.grasp), seeds)
    noise = np.stack([placement_noise(run.seed, i, run.noise_mm / 1000)[0] for i in range(lo, hi)])
    executed = choice.xyz + noise
    on_sight = np.zeros(hi - lo, bool)
    if choice.released_at is not None:  # let go where it was photographed: that state again
        on_sight = np.isfinite(choice.released_at).all(1)
        executed[on_sight] = choice.released_at[on_sight]
    floor, status = simulate_releases(sim, choice.vertex, executed)
    fields = {k: v for k, v in asdict(choice).items() if k != "released_at"}
    return {**fields, "on_sight": on_sight, "executed": executed, "floor": floor, "status": status}


def summarise(parts: dict) -> dict:
    """Per planner: success rate with its 95 % interval, and what a decision cost."""
    out = {}
    for name, p in parts.items():
        n = len(p["status"])
        hung = int(hanged(p["floor"], p["status"]).sum())
        lo, hi = wilson(hung, n)
        out[name] = {
            "trials": n,
            "hanged": hung,
            "success_rate": hung / n if n else math.nan,
            "interval_95": [lo, hi],
            "failed_trials": int((p["status"] != STATUS_OK).sum()),
            "released_on_sight": int(p["on_sight"].sum()),
            "images_per_decision": float(np.mean(p["images"])) if n else 0.0,
            "seconds_per_decision": float(np.mean(p["seconds"])) if n else 0.0,
            "seconds_per_decision_p95": float(np.quantile(p["seconds"], 0.95)) if n else 0.0,
            "seconds_per_image": (
                float(np.sum(p["seconds"]) / np.sum(p["images"])) if np.sum(p["images"]) else None
            ),
            "mean_predicted_p_hang": (
                float(np.nanmean(p["p_hang"])) if np.isfinite(p["p_hang"]).any() else None
            ),
        }
    return out


def run_plan(run: PlanRun, out: Path, sim, state=None, image=None, progress=True) -> dict:
    """Run (or resume) every planner over the run's trials; write DIR/plan.json."""
    from tqdm import tqdm

    run.check()
    out = Path(out)
    _claim(out, run)
    planners = make_planners(run, sim.cfg, sim, state, image)
    chunks = [(lo, min(lo + CHUNK, run.trials)) for lo in range(0, run.trials, CHUNK)]
    parts = {}
    bar = tqdm(total=len(planners) * run.trials, desc="plan", unit="trial", disable=not progress)
    t0 = time.perf_counter()
    for name, planner in planners.items():
        pieces = []
        for lo, hi in chunks:
            path = out / "parts" / f"{name}-{lo:06d}.npz"
            if not path.exists():
                _save_atomic(path, run_chunk(run, planner, sim, lo, hi))
            pieces.append(dict(np.load(path)))
            bar.update(hi - lo)
        parts[name] = {key: np.concatenate([p[key] for p in pieces]) for key in pieces[0]}
    bar.close()
    summary = {"run": {**asdict(run), "config": None}, "planners": summarise(parts)}
    summary["wall_s"] = time.perf_counter() - t0
    (out / "plan.json").write_text(json.dumps(summary, indent=2, default=_jsonable))
    np.savez(out / "trials.npz", **{f"{n}_{k}": v for n, p in parts.items() for k, v in p.items()})
    return {"summary": summary, "parts": parts}


def _claim(out: Path, run: PlanRun) -> None:
    """Start DIR, or resume it if it holds the same run; refuse another run's DIR."""
    path = out / RUN_FILE
    mine = json.loads(json.dumps(asdict(run), default=_jsonable))
    if path.exists():
        theirs = json.loads(path.read_text())
        if theirs != mine:
            diff = next(k for k in mine if mine[k] != theirs.get(k))
            raise HangnetError(
                f"{out} holds a plan run with another {diff}: give another --out, "
                "or the same options to resume it"
            )
        return
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(mine, indent=2))


def _save_atomic(path: Path, arrays: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)  # a killed run leaves whole chunks only


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(type(x))


def evaluate_planners(
    models: list,
    out,
    *,
    trials: int = 500,
    seed: int = 0,
    planners=None,
    grasp: str = "given",
    m: int = 16,
    k: int = 4,
    noise_mm: float = 5.0,
    stop_at: float | None = STOP_AT,
    progress: bool = True,
    force: bool = False,
) -> dict:
    """Load the models, build the simulator of their setup, run the planners, report.

    `models`: directories of a state model and/or an image classifier
    (classification or multi), trained on the same setup. `planners`: by
    default every planner that the given models allow. `stop_at`: the image
    planner lets go on sight once P(hang) reaches it (None: never, it goes
    back to the best of its M views). `out` resumes the same run killed there;
    holding anything else it is refused, unless `force` replaces it.

    >>> summary = evaluate_planners(["pretrained/paper-state"], "plan", trials=12,
    ...                             seed=3, progress=False)  # doctest: +SKIP
    >>> sorted(summary["planners"])  # doctest: +SKIP
    ['centre', 'random', 'simulate', 'state']
    """
    from hangnet.config import check_seed
    from hangnet.models.files import load_model
    from hangnet.plan import model_config
    from hangnet.plan.report import write_report
    from hangnet.sim.trial import Simulator

    check_seed(seed)
    if claim_folder(out, lambda path: (path / RUN_FILE).is_file(), force, progress) and progress:
        say(f"resuming the plan run at {out}")
    loaded = [load_model(d) for d in models]
    if not loaded:
        raise HangnetError("give at least one MODEL_DIR (a state model or an image classifier)")
    state = [x for x in loaded if x.meta.get("task") == "state"]
    image = [x for x in loaded if x.meta.get("task") in ("classification", "multi")]
    other = [x for x in loaded if x not in state and x not in image]
    if other or len(state) > 1 or len(image) > 1:
        raise HangnetError(
            "give at most one state model and one image classifier (classification or multi); "
            f"{(other or state[1:] or image[1:])[0].directory} is not usable here"
        )
    configs = [model_config(x).to_dict() for x in loaded]
    if any(c != configs[0] for c in configs[1:]):
        raise HangnetError("the models were trained on different setups: give models of one setup")
    cfg = model_config(loaded[0])
    if cfg.sampling.yaw_range_deg > 0:
        raise HangnetError(
            "hangnet plan releases garments at the setup's one orientation; this setup turns "
            f"them (sampling.yaw_range_deg = {cfg.sampling.yaw_range_deg}): use a fixed yaw"
        )
    if planners is None:
        given = {name for name, m in (("state", state), ("image", image)) if m}
        planners = [p for p in PLANNERS if models_needed(p, grasp) <= given]
    run = PlanRun(trials, seed, tuple(planners), grasp, m, k, float(noise_mm),
                  tuple(str(Path(d)) for d in models), configs[0], stop_at).check()  # fmt: skip
    sim = Simulator(cfg, compile=True)
    result = run_plan(run, out, sim, state[0] if state else None, image[0] if image else None,
                      progress)  # fmt: skip
    write_report(Path(out), result, sim, state[0] if state else None)
    return result["summary"]
