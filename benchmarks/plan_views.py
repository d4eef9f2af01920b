"""What the image planner's views tell: how to choose `hangnet plan --stop-at`.

    .venv/bin/python benchmarks/plan_views.py [MODEL_DIR...] [--trials 200] [--seed 11]
        [--m 16] [--noise-mm 5]

A state model and one or more image models, by default the shipped
`pretrained/paper-state`, `pretrained/paper-classify` and
`pretrained/paper-views-classify`; the image models are scored on the same views.
For release-only trials drawn as `hangnet plan --grasp given` draws them, the
image planner's M visits (the state model's top M candidates, each with its
own placement noise) are settled, photographed and rated by the image model,
and every one of them is let go, so that the outcome of releasing any view
on sight is known. Each trial's best view is also revisited as the closed
loop revisits it (the aim plus the trial's placement noise).

It prints:
- how often any view hangs (the ceiling of letting go on sight among M
  views), the state model's first candidate, and the mean view;
- the image model's calibration over the views, and how well it ranks the
  views of one trial (ROC-AUC within trials), beside the state model's;
- the success rate of `--stop-at` P for several P: let go at the first view
  rated P or more, else go back to the best view. `off` goes back always.
  These are the rates `hangnet plan --planners image` gives on these trials.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

STOPS = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95)
CALIBRATION_BINS = (0.0, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 1.0001)


def measure(state, images: list, trials: int, seed: int, m: int, noise_mm: float,
            sim=None) -> list[dict]:  # fmt: skip
    """For each image model, on the same views: per trial and view, P(hang) from it and
    from the state model, and whether the view, let go, hung; per trial, whether its
    best view, revisited, hung."""
    from tqdm import tqdm

    from hangnet.plan import model_config
    from hangnet.plan.closed_loop import trial_grasps
    from hangnet.plan.execute import (
        drop_and_label,
        hanged,
        photograph,
        placement_noise,
        settle_at,
        simulate_releases,
    )
    from hangnet.plan.image_planner import ImagePlanner
    from hangnet.sim.sampling import sample_seeds
    from hangnet.sim.trial import Simulator

    sim = sim or Simulator(model_config(state), compile=True)
    planner = ImagePlanner(sim.cfg, sim, images[0], state, m, stop_at=None,
                           noise_m=noise_mm / 1000)  # fmt: skip
    seeds = sample_seeds(seed, np.arange(trials))
    grasps = trial_grasps(sim, seeds, "given")
    p_state, view_hung = np.zeros((trials, m)), np.zeros((trials, m), bool)
    p_image = np.zeros((len(images), trials, m))
    best = np.zeros((len(images), trials, 3))
    for i in tqdm(range(trials), desc="views", unit="trial", disable=trials < 10):
        g, aims = planner.shortlist(int(grasps[i]))
        visits = aims + planner.visit_noise(int(seeds[i]), m)
        settled = settle_at(sim, np.full(m, g), visits)
        depth = photograph(sim, settled.positions)
        noise = placement_noise(seed, i, noise_mm / 1000)[0]  # the closed loop's return
        for k, image in enumerate(images):
            p = 1 - image.predict_mm(depth)["p_floor"]
            # -1 as the planner rejects a restless view
            p_image[k, i] = np.where(settled.settled, p, -1.0)
            best[k, i] = aims[np.argmax(p_image[k, i])] + noise
        p_state[i] = 1 - state.predict(np.full(m, g), aims)["p_floor"]
        floor, status = drop_and_label(sim, settled)
        view_hung[i] = hanged(floor, status)
    out = []
    for k in range(len(images)):
        floor, status = simulate_releases(sim, grasps, best[k])
        out.append({"p_image": p_image[k], "p_state": p_state, "view_hung": view_hung,
                    "best_hung": hanged(floor, status)})  # fmt: skip
    return out


def on_sight_rate(views: dict, stop_at: float | None) -> tuple[float, float]:
    """(success rate, mean images) of letting go at the first view rated `stop_at` or
    more, else going back to the best view."""
    p, hung, back = views["p_image"], views["view_hung"], views["best_hung"]
    reached = p >= stop_at if stop_at is not None else np.zeros_like(p, bool)
    stops = reached.any(1)
    first = reached.argmax(1)
    rows = np.arange(len(p))
    success = np.where(stops, hung[rows, first], back)
    return float(success.mean()), float(np.where(stops, first + 1, p.shape[1]).mean())


def within_trial_auc(score: np.ndarray, hung: np.ndarray) -> tuple[float, int]:
    """Mean ROC-AUC over the trials whose views end both ways, and how many there are."""
    from sklearn.metrics import roc_auc_score

    both = [i for i in range(len(hung)) if 0 < hung[i].sum() < hung.shape[1]]
    if not both:
        return float("nan"), 0
    return float(np.mean([roc_auc_score(hung[i], score[i]) for i in both])), len(both)


def report(views: dict) -> None:
    hung, p = views["view_hung"], views["p_image"]
    print(f"any of the {hung.shape[1]} views hangs: {hung.any(1).mean():.1%}")
    print(f"the state model's first candidate: {hung[:, 0].mean():.1%}; the mean view: "
          f"{hung.mean():.1%}")  # fmt: skip
    auc, n = within_trial_auc(p, hung)
    auc_state, _ = within_trial_auc(views["p_state"], hung)
    print(f"ROC-AUC within trials ({n} trials with both outcomes): image {auc:.3f}, "
          f"state {auc_state:.3f}")  # fmt: skip
    print("image model's P(hang) over the views: views, hanged")
    for lo, hi in zip(CALIBRATION_BINS[:-1], CALIBRATION_BINS[1:]):
        inside = (p >= lo) & (p < hi)
        if inside.any():
            print(f"  [{lo:.2f}, {min(hi, 1):.2f}): {inside.sum():5d}  {hung[inside].mean():.1%}")
    print("--stop-at: success, images per decision")
    for stop in (*STOPS, None):
        rate, images = on_sight_rate(views, stop)
        print(f"  {'off' if stop is None else stop:>5}: {rate:.1%}  {images:.1f}")


def main() -> None:
    import hangnet

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    shipped = ["pretrained/paper-state", "pretrained/paper-classify",
               "pretrained/paper-views-classify"]  # fmt: skip
    parser.add_argument("models", nargs="*", default=shipped)
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--m", type=int, default=16)
    parser.add_argument("--noise-mm", type=float, default=5.0)
    args = parser.parse_args()
    loaded = [hangnet.load_model(d) for d in args.models]
    state = next(x for x in loaded if x.meta.get("task") == "state")
    images = [x for x in loaded if x.meta.get("task") in ("classification", "multi")]
    t0 = time.perf_counter()
    results = measure(state, images, args.trials, args.seed, args.m, args.noise_mm)
    print(f"{args.trials} trials, seed {args.seed}, M = {args.m}, placement noise "
          f"{args.noise_mm} mm; {time.perf_counter() - t0:.0f} s")  # fmt: skip
    for image, views in zip(images, results):
        print(f"\n{image.directory}")
        report(views)


if __name__ == "__main__":
    main()
