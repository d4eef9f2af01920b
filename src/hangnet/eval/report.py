"""`hangnet evaluate`: a report folder a researcher can paste from.

Every model is evaluated on the dataset's test split. Classifiers (HANGnet_classify
and the multi-head net's P(floor)) give Table 1, Fig. 6, ROC/PR curves and a
reliability diagram, beside two baselines fitted on the train split: the
majority class, and logistic regression on the pin location. Regression models
(one directory, or a sweep folder of t00, t10, ...) and the multi-head net's
trajectory give Figs. 4 and 5. All numbers also go to `metrics.json`, and each
model's test metrics into its own `model.json`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hangnet.data.dataset import Dataset
from hangnet.data.split import split_indices
from hangnet.errors import HangnetError
from hangnet.eval import plots
from hangnet.eval.metrics import (
    CLASS_NAMES,
    brier,
    classification_metrics,
    logistic_baseline,
    majority_baseline,
    physics_ceiling,
    regression_errors,
)
from hangnet.models.files import META, Model, load_model, update_metrics
from hangnet.training.data import in_order, load_splits, require_nonempty

PAPER_TABLE_1 = {  # paper, Table 1: 3000 test items
    "hanged": {"precision": 0.51, "recall": 0.32, "f1": 0.39, "support": 819},
    "floor": {"precision": 0.78, "recall": 0.88, "f1": 0.83, "support": 2181},
}


def resolve_models(paths: list[Path]) -> list[tuple[Path, Model]]:
    """Model directories, with sweep folders (t00/, t10/, ...) expanded in time order."""
    found = []
    for path in paths:
        path = Path(path)
        if (path / META).is_file():
            found.append((path, load_model(path)))
            continue
        subdirs = sorted(p for p in path.glob("t*") if (p / META).is_file())
        if not subdirs:
            raise HangnetError(f"{path}: neither a model directory nor a folder of t*/ models")
        found += [(p, load_model(p)) for p in subdirs]
    if not found:
        raise HangnetError("give at least one model directory to evaluate")
    return found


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
        trained_on = model.meta.get("dataset", {}).get("content_hash")
        if trained_on != data.content_hash:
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
        own_test = trained_on == data.content_hash and sensor == "ideal" and not align_camera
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
    (out / "report.md").write_text(markdown(summary, notes))
    return out


def predict_split(model: Model, split) -> dict[str, np.ndarray]:
    """A model's outputs for every sample of a split, reading the images block by block
    (a state model reads the pins instead)."""
    if model.task == "state":
        return model.predict(split.pin_vertex, split.pin_xyz)
    parts: dict[str, list] = {}
    for _, images in in_order(split):
        for key, value in model.predict_preprocessed(images).items():
            parts.setdefault(key, []).append(value)
    return {key: np.concatenate(values) for key, values in parts.items()}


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
    wrong = ((p_floor > 0.5) != (floor == 1)) & has
    mixed = has & (p_sim > 0) & (p_sim < 1)
    return {
        "test": int(has.sum()),
        "mistakes": int(wrong.sum()),
        "mixed": int(mixed.sum()),
        "mistakes_on_mixed": int((wrong & mixed).sum()),
        "mistakes_on_decided": int((wrong & ~mixed).sum()),
        # Where the label itself is the re-drops' minority: no predictor gets these.
        "labels_against_majority": int((has & ((p_sim > 0.5) != (floor == 1))).sum()),
    }


def mistakes_figure(ds: Dataset, test, p_floor, p_sim, out: Path, n: int = 16) -> Path:
    """The model's most confident mistakes, each with its re-drops' P(floor)."""
    wrong = np.flatnonzero(((p_floor > 0.5) != (test.floor == 1)) & np.isfinite(p_sim))
    worst = wrong[np.argsort(-np.abs(p_floor[wrong] - 0.5))][:n]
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


def model_name(path: Path, model: Model) -> str:
    label = model.meta["architecture"]
    if model.task == "state":
        label += " (state: pin vertex and location, no image)"
    if model.task == "regression":
        label += f" t={model.time_step}"
    return f"{label} ({path.name})"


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


CEILING = "physics ceiling"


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


def _f(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def table_1(m: dict, with_paper: bool) -> list[str]:
    head = "| class | precision | recall | F1 | support |"
    rule = "|---|---|---|---|---|"
    if with_paper:
        head += " paper precision | paper recall | paper F1 | paper support |"
        rule += "---|---|---|---|"
    lines = [head, rule]
    for name in CLASS_NAMES:
        c = m["per_class"][name]
        row = (
            f"| {name} | {c['precision']:.2f} | {c['recall']:.2f} | {c['f1']:.2f} "
            f"| {c['support']} |"
        )
        if with_paper:
            p = PAPER_TABLE_1[name]
            row += f" {p['precision']:.2f} | {p['recall']:.2f} | {p['f1']:.2f} | {p['support']} |"
        lines.append(row)
    return lines


def markdown(s: dict, notes: list[str]) -> str:
    d = s["dataset"]
    n_test = d["sizes"]["test"]
    lines = [
        "# hangnet evaluation report",
        "",
        f"Dataset `{d['path']}` (content hash `{d['content_hash'][:16]}`), split seed "
        f"{d['split_seed']}; test split: {n_test} samples, "
        f"floor rate {_f(d['floor_rate']['test'])}.",
        "",
        *(
            [f"Test images through the `{s['sensor']}` depth sensor model (docs/sensors.md).", ""]
            if s.get("sensor", "ideal") != "ideal"
            else []
        ),
        *(
            [
                "Each test image aligned from its camera's pose to the calibrated camera "
                "(docs/real-camera.md).",
                "",
            ]
            if s.get("aligned_camera")
            else []
        ),
        *[f"- Note: {n}" for n in notes],
        "",
        "| model | parameters | epochs | kept epoch | lr | L2 | val loss |",
        "|---|---|---|---|---|---|---|",
        *[
            f"| {name} | {m['parameters']:,} | {m['epochs']} | {m['selected_epoch']} | {m['lr']} "
            f"| {m['l2']} | {_f(m['val_loss'], 4)} |"
            for name, m in s["models"].items()
        ],
        "",
    ]
    lines += classification_section(s)
    lines += regression_section(s)
    return "\n".join(lines) + "\n"


def classification_section(s: dict) -> list[str]:
    if not s["classifiers"]:
        return []
    lines = ["## Classification (paper, Table 1 and Fig. 6)", ""]
    for name, m in s["classifiers"].items():
        lines += [f"### {name}", "", *table_1(m, with_paper=True), ""]
    lines += ["## Baselines (fitted on the train split)", ""]
    for name, m in s["baselines"].items():
        lines += [f"### {name}", "", *table_1(m, with_paper=False), ""]
    lines += ceiling_section(s["physics_ceiling"])
    lines += mistakes_section(s.get("mistakes"))
    lines += [
        "## Beyond the paper: ranking and calibration",
        "",
        "P(floor) > 0.5 means floor. PR-AUC is the average precision; 'hanged' takes the "
        "minority class as positive. ECE: 10 equal-width bins of P(floor). Brier: the mean "
        "squared difference of P(floor) from the label, and (where the dataset has re-drops) "
        "from p_floor_sim, the outcome's own probability: the honest calibration measure "
        "when outcomes are random.",
        "",
        "| model | accuracy | balanced acc. | ROC-AUC | PR-AUC floor | PR-AUC hanged | ECE "
        "| Brier | Brier vs p_floor_sim |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    rows = s["classifiers"] | {f"baseline: {k}": v for k, v in s["baselines"].items()}
    if s["physics_ceiling"] is not None:
        rows[CEILING] = s["physics_ceiling"]
    for name, m in rows.items():
        lines.append(
            f"| {name} | {_f(m['accuracy'])} | {_f(m['balanced_accuracy'])} | {_f(m['roc_auc'])} "
            f"| {_f(m['pr_auc_floor'])} | {_f(m['pr_auc_hanged'])} | {_f(m['ece'])} "
            f"| {_f(m['brier'])} | {_f(m.get('brier_sim'))} |"
        )
    lines += [
        "",
        "![Fig. 6: confusion matrices](fig6_confusion.png)",
        "",
        "![ROC and precision-recall curves](roc_pr.png)",
        "",
        "![Reliability diagram](reliability.png)",
        "",
    ]
    return lines


def mistakes_section(m: dict | None) -> list[str]:
    if not m:
        return []
    share = m["mistakes_on_mixed"] / m["mistakes"] if m["mistakes"] else 0.0
    return [
        f"## Where {m['model']} is wrong",
        "",
        f"Of {m['test']} test drops, {m['mixed']} ({m['mixed'] / m['test']:.1%}) have re-drops "
        f"that ended both ways: coin flips. The model is wrong on {m['mistakes']}: "
        f"{m['mistakes_on_mixed']} of them coin flips ({share:.0%}), {m['mistakes_on_decided']} "
        f"drops whose re-drops all agree. On {m['labels_against_majority']} drops the label "
        "itself is the re-drops' minority, which no predictor gets right.",
        "",
        "![The most confident mistakes](mistakes.png)",
        "",
    ]


def trajectory_rms_section(s: dict) -> list[str]:
    """Per-axis RMS error in cm of each trajectory head at t = 0, 5, ..., 50."""
    lines = []
    spread = s.get("ceiling_com_spread_m")
    view = s["in_view"]
    for name, rows in s["multi_trajectory"].items():
        head = "| t | RMS X | Y | Z | in view: X | Y | Z |"
        rule = "|---|---|---|---|---|---|---|"
        if spread is not None:
            head += " copies' spread: X | Y | Z |"
            rule += "---|---|---|"
        text = (f"All {view['of']} test samples, and the {view['count']} whose released "
                "garment is wholly in the image.")  # fmt: skip
        if spread is not None:
            text += (
                " Beside them, the RMS spread of the perturbed re-drops' CoM about their "
                "mean (`hangnet resim --trajectories`): the error no predictor can go below."
            )
        lines += [f"### {name}: trajectory RMS error, cm", "", text, "", head, rule]
        for t in range(0, len(rows), 5):
            r = rows[t]
            cells = [f"{100 * v:.2f}" for v in r["test"]["rmse_xyz"]]
            in_view_rms = r["in_view"]["rmse_xyz"] if "in_view" in r else None
            cells += [f"{100 * v:.2f}" for v in in_view_rms] if in_view_rms else ["-"] * 3
            if spread is not None:
                cells += [f"{100 * v:.2f}" for v in spread[t]]
            lines.append(f"| {t} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def ceiling_section(ceiling: dict | None) -> list[str]:
    if ceiling is None:
        return []
    r = ceiling["resim"]
    left = (f" {ceiling['left_out']} test samples without a re-drop (not re-dropped yet, "
            "or all copies failed) are left out." if ceiling["left_out"] else "")  # fmt: skip
    return [
        "## Physics ceiling",
        "",
        f"Each test garment was dropped again {r['k']} times with {r['sigma_mm']} mm of Gaussian "
        "noise on every vertex (`hangnet resim`); the predictor is the majority of those "
        "re-drops (p_floor_sim > 0.5 is floor). No model that knows the released garment only "
        f"to within that noise can do better on average.{left}",
        "",
        *table_1(ceiling, with_paper=False),
        "",
    ]


def regression_section(s: dict) -> list[str]:
    if not (s["time_sweep"] or s["multi_trajectory"]):
        return []
    lines = [
        "## Regression: the time sweep (paper, Figs. 4 and 5)",
        "",
        "MSE is the mean over samples and the three axes of the squared error, in m². Train "
        "and val MSE are from training, at the selected epoch (train: the mean over that "
        "epoch's batches); test MSE is measured here.",
        "",
    ]
    if s["time_sweep"]:
        lines += ["| t | train MSE | val MSE | test MSE | test MSE X | test MSE Y | test MSE Z |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for r in s["time_sweep"]:
            x, y, z = r["test"]["mse_xyz"]
            lines.append(f"| {r['t']} | {r['train_mse']:.5f} | {r['val_mse']:.5f} | "
                         f"{r['test']['mse']:.5f} | {x:.5f} | {y:.5f} | {z:.5f} |")  # fmt: skip
        lines.append("")
    lines += trajectory_rms_section(s)
    for name, rows in s["multi_trajectory"].items():
        steps = sorted({r["t"] for r in s["time_sweep"]}) or list(range(0, len(rows), 10))
        lines += [f"### {name}: trajectory head", "", "| t | test MSE | X | Y | Z |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for t in steps:
            m = rows[t]["test"]
            x, y, z = m["mse_xyz"]
            lines.append(f"| {t} | {m['mse']:.5f} | {x:.5f} | {y:.5f} | {z:.5f} |")
        lines.append("")
    lines += ["![Fig. 4: MSE against t](fig4_mse_vs_t.png)", "",
              "![Fig. 5: per-axis MSE against t](fig5_axis_mse_vs_t.png)", ""]  # fmt: skip
    return lines
