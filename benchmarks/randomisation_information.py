"""What randomisation hides: how well a trial's state predicts its outcome, told more or less of it.

    .venv/bin/python benchmarks/randomisation_information.py RANDOM.zarr \
        --fixed PAPER.zarr [--fixed-train PAPER_TRAIN.zarr] \
        [--sizes 3000 12000 48000] [--seed 0]

RANDOM.zarr is a split dataset whose trials draw their material and towel
size (`--preset paper-random`); PAPER.zarr is a split dataset of one fixed
condition (`--preset paper`). A gradient-boosted tree is fitted on RANDOM's
train and val splits, once for each set of inputs:

- `pin`: the pin vertex's place on the towel and the pin location: all
  that a state model reads (models/state.py);
- `+ size`: and the towel's width and height;
- `+ friction`: and its friction against the scene;
- `+ all material`: and its compliances and contact thickness, every
  quantity the generator drew but the camera pose, which the state does
  not depend on.

Each is scored (ROC-AUC) on RANDOM's test split and on PAPER's test split,
where the drawn quantities take the fixed condition's values. With
`--fixed-train`, the same learner fitted on that fixed-condition dataset's
train and val splits is the single-condition reference. No image is
read, so the rows estimate what the state allows a model trained on
RANDOM: the gap between the first and last rows is what the hidden
quantities cost, and the gap left to the reference, told everything, is
what the wider distribution costs (docs/robustness.md, "What
randomisation costs").
"""

from __future__ import annotations

import argparse

import numpy as np
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.metrics import roc_auc_score

from hangnet.data.dataset import Dataset, split_indices
from hangnet.models.state import canonical_inputs
from hangnet.training.state import state_net

INPUT_SETS = {
    "pin": ("pin",),
    "+ size": ("pin", "size"),
    "+ friction": ("pin", "size", "friction"),
    "+ all material": ("pin", "size", "friction", "compliance", "thickness"),
}


def columns(ds: Dataset, idx: np.ndarray) -> dict[str, np.ndarray]:
    """Each input group's columns [len(idx), k] for the samples `idx`, canonical pins."""
    net = state_net(ds)
    vertex, xyz = canonical_inputs(net, ds["pin_vertex"][idx], ds["pin_xyz"][idx])
    return {
        "pin": np.hstack([net.rest_xy[vertex].numpy(), xyz.numpy()]),
        "size": ds.garment_sizes()[idx],
        "friction": ds.frictions()[idx, None],
        "compliance": ds.compliance_scales()[idx],
        "thickness": ds.thicknesses()[idx, None],
    }


def split(ds: Dataset, names: tuple[str, ...]) -> tuple[dict, np.ndarray]:
    """(input columns, floor labels) of the ok samples in the named splits."""
    idx = np.sort(np.concatenate([split_indices(ds, name) for name in names]))
    return columns(ds, idx), ds["floor"][idx].astype(int)


def features(cols: dict, groups: tuple[str, ...]) -> np.ndarray:
    return np.hstack([cols[g] for g in groups])


def fit(x: np.ndarray, y: np.ndarray, seed: int) -> HistGradientBoostingClassifier:
    """A gradient-boosted tree, its rounds chosen on a held-out tenth."""
    model = HistGradientBoostingClassifier(
        max_iter=1000, learning_rate=0.05, early_stopping=True, validation_fraction=0.1,
        n_iter_no_change=30, random_state=seed,
    )  # fmt: skip
    return model.fit(x, y)


def auc(model, x: np.ndarray, y: np.ndarray) -> float:
    return float(roc_auc_score(y, model.predict_proba(x)[:, 1]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("random", help="a split dataset that draws material and size")
    parser.add_argument("--fixed", required=True, help="a split dataset of one fixed condition")
    parser.add_argument("--fixed-train", help="a fixed-condition dataset to fit the reference on")
    parser.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=[0],
        help="training-set sizes: the first N trials of train and val (0: all)",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    random_ds, fixed_ds = Dataset(args.random), Dataset(args.fixed)
    train, y_train = split(random_ds, ("train", "val"))
    test, y_test = split(random_ds, ("test",))
    fixed, y_fixed = split(fixed_ds, ("test",))
    print(f"fitted on up to {len(y_train)} trials of {args.random}; tested on {len(y_test)} of "
          f"it and on {len(y_fixed)} of {args.fixed}")  # fmt: skip
    print(f"{'inputs':<16} {'trials':>7} {'AUC, random test':>17} {'AUC, fixed test':>16}")
    for n in args.sizes:
        n = n or len(y_train)
        for name, groups in INPUT_SETS.items():
            model = fit(features(train, groups)[:n], y_train[:n], args.seed)
            a_random = auc(model, features(test, groups), y_test)
            a_fixed = auc(model, features(fixed, groups), y_fixed)
            print(f"{name:<16} {n:>7} {a_random:>17.3f} {a_fixed:>16.3f}", flush=True)
    if args.fixed_train:
        own, y_own = split(Dataset(args.fixed_train), ("train", "val"))
        for n in sorted({min(n or len(y_own), len(y_own)) for n in args.sizes}):
            model = fit(own["pin"][:n], y_own[:n], args.seed)
            score = auc(model, fixed["pin"], y_fixed)
            print(f"{'pin, fixed-fit':<16} {n:>7} {'-':>17} {score:>16.3f}", flush=True)


if __name__ == "__main__":
    main()
