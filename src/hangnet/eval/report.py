"""`hangnet evaluate`: a report folder a researcher can paste from.

Every model is evaluated on the dataset's test split. Classifiers (HANGnet_classify
and the multi-head net's P(floor)) give Table 1, Fig. 6, ROC/PR curves and a
reliability diagram, beside two baselines fitted on the train split: the
majority class, and logistic regression on the pin location. Regression models
(one directory, or a sweep folder of t00, t10, ...) and the multi-head net's
trajectory give Figs. 4 and 5. All numbers also go to `metrics.json`, and each
model's test metrics into its own `model.json`. The models are found and run by
`eval/predictions.py`; `eval/markdown.py` writes report.md from the summary.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hangnet.data.dataset import Dataset, split_indices
from hangnet.errors import HangnetError
from hangnet.eval import plots
from hangnet.eval.markdown import CEILING, report_markdown
from hangnet.eval.metrics import (
    brier,
    classification_metrics,
    logistic_baseline,
    majority_baseline,
    physics_ceiling,
    regression_errors,
)
from hangnet.eval.predictions import model_name, predict_split, resolve_models
from hangnet.models.files import Model, update_metrics
from hangnet.outputs import say
from hangnet.sim.records import DECISION_THRESHOLD
from hangnet.training.data import load_splits, require_nonempty


def evaluate(
    dataset: str | Path,
    model_dirs: list[Path],
    out: str | Path,
    sensor: str = "ideal",
    align_camera: bool = False,
) -> Path:
    """Evaluate models on the test split and write out/report.md, figures and metrics.json.

    `sensor` passes the test images through that depth sensor model
    (data/sensors.py), seeded per sample: a test condition, not the model's own
    test result, so it is not written into the models' model.json.
    """
    out = Path(out)
    models = resolve_models(model_dirs)
    data = load_splits(dataset, ("test",), sensor, align_camera=align_camera)
    test = require_nonempty(data, "test")
    ds = Dataset(dataset)
    train_idx = split_indices(ds, "train")
    for path, model in models:
        if model.task != "state" and model.input_hw != data.input_hw:
            raise HangnetError(
                f"{path}: model input {model.input_hw[0]}x{model.input_hw[1]}, dataset images "
                f"{data.input_hw[0]}x{data.input_hw[1]}"
            )
    out.mkdir(parents=True, exist_ok=True)
    p_sim = ds["p_floor_sim"][test.index] if "p_floor_sim" in ds.group else None
    visible = in_view(ds, test.index)

    classifiers, scores, sweep, multi_rows, notes = {}, {}, [], {}, []
    image_models = set()  # names of the models that read the image (not the pins)
    for path, model in models:
        name = model_name(path, model)
        if model.task != "state":
            image_models.add(name)
        trained_on = model.meta.get("dataset", {})
        leak = split_leak(trained_on, ds, len(train_idx))
        if leak:
            say(f"WARNING: {name}: {leak}")
            notes.append(f"**`{name}`: {leak}.**")
        elif trained_on.get("content_hash") != data.content_hash:
            notes.append(f"`{name}` was trained on another dataset (content hash differs).")
        pred = predict_split(model, test)
        test_metrics = {}
        if "p_floor" in pred:
            m = classification_metrics(test.floor, pred["p_floor"])
            if p_sim is not None:
                has = np.isfinite(p_sim)
                m["brier_sim"] = brier(p_sim[has], pred["p_floor"][has])
            notes += small_support_notes(name, m)
            classifiers[name], scores[name] = m, (test.floor, pred["p_floor"])
            test_metrics["classification"] = m
        if model.task == "regression":
            errors = regression_errors(pred["com"], test.com[:, model.time_step])
            sweep.append(sweep_row(model, errors))
            test_metrics["regression"] = errors
        if model.task == "multi":
            rows = [{"t": t, "test": regression_errors(pred["trajectory"][:, t], test.com[:, t])}
                    for t in range(test.com.shape[1])]  # fmt: skip
            if visible.any():
                for row in rows:
                    t = row["t"]
                    row["in_view"] = regression_errors(pred["trajectory"][visible, t],
                                                       test.com[visible, t])  # fmt: skip
            multi_rows[name] = rows
            test_metrics["trajectory_mse_per_t"] = [r["test"]["mse"] for r in rows]
        own_test = (trained_on.get("content_hash") == data.content_hash and sensor == "ideal"
                    and not align_camera)  # fmt: skip
        if own_test:  # its own test split, as stored
            update_metrics(path, "test", test_metrics)
    sweep.sort(key=lambda r: r["t"])

    baselines = baseline_metrics(ds, train_idx, test)
    ceiling = None
    if p_sim is not None:
        ceiling = physics_ceiling(test.floor, p_sim)
        if ceiling is not None:
            ceiling["resim"] = {k: ds.attrs["resim"][k] for k in ("k", "sigma_mm")}
            scores[CEILING] = (test.floor[np.isfinite(p_sim)], p_sim[np.isfinite(p_sim)])
    figures = write_figures(out, classifiers, scores, baselines, sweep, multi_rows, ceiling)
    errors = None
    best = best_classifier(classifiers, image_models)
    if best is not None and ceiling is not None:  # some test samples have re-drops
        errors = mistakes_against_redrops(test.floor, scores[best][1], p_sim)
        errors["model"] = best
        if errors["mistakes"]:
            figures.append(mistakes_figure(ds, test, scores[best][1], p_sim, out))
    spread = copies_spread(ds, test.index) if "com_sim_std" in ds.group else None
    summary = {
        "dataset": data.describe(),
        "sensor": sensor,
        "aligned_camera": align_camera,
        "in_view": {"count": int(visible.sum()), "of": int(len(visible))},
        "ceiling_com_spread_m": spread,
        "models": {model_name(p, m): model_summary(p, m) for p, m in models},
        "classifiers": classifiers,
        "baselines": {k: v["metrics"] for k, v in baselines.items()},
        "physics_ceiling": ceiling,
        "mistakes": errors,
        "time_sweep": sweep,
        "multi_trajectory": multi_rows,
        "figures": [f.name for f in figures],
    }
    (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "report.md").write_text(report_markdown(summary, notes))
    return out


def best_classifier(classifiers: dict, names: set[str]) -> str | None:
    """The classifier among `names` with the highest ROC-AUC."""
    ranked = [(m["roc_auc"], name) for name, m in classifiers.items()
              if m["roc_auc"] is not None and name in names]  # fmt: skip
    return max(ranked)[1] if ranked else None


def mistakes_against_redrops(floor, p_floor, p_sim) -> dict:
    """How the model's mistakes split between coin flips and drops the physics decides.

    A test drop is 'decided' when all its re-drops ended alike (p_floor_sim 0
    or 1) and 'mixed' otherwise; a mistake on a decided drop that the re-drops
    agree with the label is the model's own.
    """
    has = np.isfinite(p_sim)
    wrong = ((p_floor > DECISION_THRESHOLD) != (floor == 1)) & has
    mixed = has & (p_sim > 0) & (p_sim < 1)
    return {
        "test": int(has.sum()),
        "mistakes": int(wrong.sum()),
        "mixed": int(mixed.sum()),
        "mistakes_on_mixed": int((wrong & mixed).sum()),
        "mistakes_on_decided": int((wrong & ~mixed).sum()),
        # Where the label itself is the re-drops' minority: no predictor gets these.
        "labels_against_majority": int(
            (has & ((p_sim > DECISION_THRESHOLD) != (floor == 1))).sum()
        ),
    }


def mistakes_figure(ds: Dataset, test, p_floor, p_sim, out: Path, n: int = 16) -> Path:
    """The model's most confident mistakes, each with its re-drops' P(floor)."""
    wrong = np.flatnonzero(
        ((p_floor > DECISION_THRESHOLD) != (test.floor == 1)) & np.isfinite(p_sim)
    )
    worst = wrong[np.argsort(-np.abs(p_floor[wrong] - DECISION_THRESHOLD))][:n]
    depth = ds.group["depth_mm"].get_orthogonal_selection((test.index[worst], slice(None)))
    captions = [f"#{test.index[i]}: {'floor' if test.floor[i] else 'hanged'}, "
                f"P(floor) {p_floor[i]:.2f}, re-drops {p_sim[i]:.2f}" for i in worst]  # fmt: skip
    return plots.mistakes(depth, captions, out / "mistakes.png")


def copies_spread(ds: Dataset, index: np.ndarray) -> list | None:
    """[T][3] RMS spread (m) of the re-drops' CoM about their mean, over samples.

    `com_sim_std` is each sample's population std over its ok copies; the
    sample variance (ddof 1) is the unbiased one, and a sample with fewer
    than two ok copies says nothing about the spread, so it is left out.
    """
    ok = ds["resim_ok"][index].astype(np.float64)
    keep = ok >= 2
    if not keep.any():
        return None
    std = ds.group["com_sim_std"].get_orthogonal_selection((index[keep], slice(None)))
    var = std.astype(np.float64) ** 2 * (ok[keep] / (ok[keep] - 1))[:, None, None]
    return np.sqrt(np.nanmean(var, axis=0)).tolist()


def in_view(ds: Dataset, index: np.ndarray) -> np.ndarray:
    """[len(index)] bool: samples whose released garment lies wholly inside the image.

    A garment partly out of the picture cannot have its CoM read off the
    image; the trajectory's errors are reported on these samples too.
    """
    cam = ds.attrs["camera"]
    pose = np.asarray(cam["world_from_camera"], np.float64)
    inside = np.zeros(len(index), bool)
    for start in range(0, len(index), 2048):
        rows = index[start : start + 2048]
        verts = ds.group["verts_release"].get_orthogonal_selection((rows, slice(None), slice(None)))
        local = (verts.astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]  # camera axes
        depth = np.maximum(local[..., 2], 1e-9)
        u = cam["fx"] * local[..., 0] / depth + cam["cx"]
        v = cam["fy"] * local[..., 1] / depth + cam["cy"]
        ok = (local[..., 2] > 0) & (u >= 0) & (u < cam["width"]) & (v >= 0) & (v < cam["height"])
        inside[start : start + len(rows)] = ok.all(1)
    return inside


def split_leak(trained_on: dict, ds: Dataset, n_train: int) -> str | None:
    """Why a model trained on this very dataset (`trained_on`: its model.json's
    `dataset`) may have seen its test samples: the dataset was split again since,
    with another seed or other sizes."""
    if "path" not in trained_on or Path(trained_on["path"]).resolve() != ds.path.resolve():
        return None
    seed, sizes = trained_on.get("split_seed"), trained_on.get("sizes", {})
    split_seed = ds.attrs.get("split_seed")
    if seed != split_seed or sizes.get("train", n_train) != n_train:
        return (f"trained on another split of this dataset (seed {seed}, {sizes.get('train')} "
                f"train samples; now seed {split_seed}, {n_train}): its test figures may "
                "include samples it trained on")  # fmt: skip
    return None


def small_support_notes(name: str, m: dict, minimum: int = 30) -> list[str]:
    """Say so when a class is too rare in the test split for its row to mean much."""
    return [
        f"`{name}`: only {c['support']} {label} sample(s) in the test split; its precision, "
        "recall and F1 are noise at this size."
        for label, c in m["per_class"].items()
        if c["support"] < minimum
    ]


def model_summary(path: Path, model: Model) -> dict:
    meta, training = model.meta, model.meta.get("training", {})
    return {
        "path": str(path),
        "parameters": meta.get("parameters"),
        "epochs": training.get("epochs"),
        "selected_epoch": meta.get("selected_epoch"),
        "lr": training.get("lr"),
        "l2": training.get("l2"),
        "bf16": training.get("bf16_used", training.get("bf16")),
        "val_loss": meta.get("metrics", {}).get("val", {}).get("val_loss"),
    }


def sweep_row(model: Model, errors: dict) -> dict:
    """One time step: train and val MSE from training, at the selected epoch; test MSE here."""
    chosen = model.meta["history"][model.meta["selected_epoch"] - 1]
    return {"t": model.time_step, "train_mse": chosen["train_mse"], "val_mse": chosen["val_mse"],
            "test": errors}  # fmt: skip


def baseline_metrics(ds: Dataset, train_idx: np.ndarray, test) -> dict:
    floor, pin = ds["floor"], ds["pin_xyz"]
    out = {"majority class": majority_baseline(floor[train_idx], len(test))}
    logistic = logistic_baseline(pin[train_idx], floor[train_idx], test.pin_xyz)
    if logistic is not None:
        out["logistic regression on pin_xyz"] = logistic
    return {name: {"p_floor": p, "metrics": classification_metrics(test.floor, p)}
            for name, p in out.items()}  # fmt: skip


def write_figures(out, classifiers, scores, baselines, sweep, multi_rows, ceiling) -> list[Path]:
    figures = []
    with_baselines = classifiers | {f"baseline: {k}": v["metrics"] for k, v in baselines.items()}
    if ceiling is not None:
        with_baselines[CEILING] = ceiling
    if classifiers:
        figures.append(plots.confusion_matrices(with_baselines, out / "fig6_confusion.png"))
        floor = next(s for name, s in scores.items() if name != CEILING)[0]
        curves = scores | {f"baseline: {k}": (floor, v["p_floor"])
                           for k, v in baselines.items() if k != "majority class"}  # fmt: skip
        figures.append(plots.roc_pr_curves(curves, out / "roc_pr.png"))
        figures.append(plots.reliability(classifiers, out / "reliability.png"))
    if sweep or multi_rows:
        figures.append(plots.time_sweep_mse(sweep, multi_rows, out / "fig4_mse_vs_t.png"))
        figures.append(plots.time_sweep_axes(sweep, multi_rows, out / "fig5_axis_mse_vs_t.png"))
    return figures
