"""`hangnet robustness`: how far each model's P(floor) carries beyond its training images.

A test condition is a dataset's test split seen through a depth sensor model:
the same garments through `kinect-v1` or `tof` (data/sensors.py), a camera off
its pose (a dataset generated with `randomise`), another garment (a dataset of
T-shirts). Every classifier is scored on every condition, into one table:
rows are models, columns conditions, cells ROC-AUC and hanged F1.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hangnet.data.dataset import Dataset, split_indices
from hangnet.data.sensors import sensor as sensor_model
from hangnet.errors import HangnetError
from hangnet.eval.metrics import classification_metrics
from hangnet.eval.predictions import model_name, predict_split, resolve_models
from hangnet.training.data import load_splits, require_nonempty


def robustness(
    model_dirs: list[Path],
    datasets: list[Path],
    sensors: list[str],
    out: str | Path,
    progress: bool = True,
    align_camera: bool = False,
    background: bool = False,
) -> Path:
    """Score every classifier on every (dataset, sensor) test condition; writes
    out/robustness.md and out/robustness.json, returns the markdown's path.
    `progress` shows a bar over the (condition, model) pairs; `align_camera`
    aligns each image from its camera's pose to the calibrated one first
    (`models.reproject.align_view`); `background` first swaps what stands behind
    each garment and robot, as each trial's stored background shows it, for the
    empty scene (`data.scene.BackgroundSwap`), as `predict --background` does."""
    for name in sensors:
        sensor_model(name)  # an unknown name fails before any work
    models = [
        (p, m)
        for p, m in resolve_models(model_dirs)
        if m.task in ("classification", "multi", "state")
    ]
    if not models:
        raise HangnetError("none of these models predicts P(floor): give classifiers")
    for dataset in datasets:  # a missing or split-less dataset fails before any work
        split_indices(Dataset(dataset), "test")
    pairs = [(Path(dataset), name) for dataset in datasets for name in sensors]
    bar = tqdm(total=len(pairs) * len(models), desc="robustness", unit="model",
               disable=not progress)  # fmt: skip
    conditions = [score_condition(dataset, name, models, bar, align_camera, background)
                  for dataset, name in pairs]  # fmt: skip
    bar.close()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"models": [model_name(p, m) for p, m in models], "conditions": conditions}
    (out / "robustness.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "robustness.md").write_text(markdown(summary))
    return out / "robustness.md"


def score_condition(dataset: Path, sensor: str, models, bar, align_camera: bool = False,
                    background: bool = False) -> dict:  # fmt: skip
    """One column: the test split's size and hang rate, and each model's cell (None
    where the model cannot read these samples: another image size or garment)."""
    data = load_splits(dataset, ("test",), sensor, align_camera=align_camera,
                       background=background)  # fmt: skip
    test = require_nonempty(data, "test")
    ds = Dataset(dataset)
    cells = {}
    bar.set_postfix_str(f"{dataset.name} through {sensor}")
    for path, model in models:
        cell = None
        if readable(model, data.input_hw, ds):
            m = classification_metrics(test.floor, predict_split(model, test)["p_floor"])
            cell = {"roc_auc": m["roc_auc"], "hanged_f1": m["per_class"]["hanged"]["f1"]}
        cells[model_name(path, model)] = cell
        bar.update()
    return {
        "dataset": str(dataset),
        "label": condition_label(ds, sensor)
        + (", aligned" if align_camera else "")
        + (", background" if background and "background_mm" in ds.group else ""),
        "sensor": sensor,
        "aligned": align_camera,
        "background": background,
        "n": int(len(test.floor)),
        "hang_rate": float(1.0 - np.mean(test.floor)),
        "cells": cells,
    }


def readable(model, input_hw, ds: Dataset) -> bool:
    """Whether the model reads this dataset's samples: its image size, or (a state
    model) its garment's vertex count."""
    if model.task == "state":
        return model.n_vertices == ds.group["verts_release"].shape[1]  # the shape, not the data
    return tuple(model.input_hw) == tuple(input_hw)


def condition_label(ds: Dataset, sensor: str) -> str:
    """A column's name: the dataset, its garment, whether its camera moves and its
    material varies, the sensor."""
    cfg = ds.config
    r = cfg.randomise
    parts = [f"{ds.path.name.removesuffix('.zarr')}: {cfg.garment.kind}"]
    if r.moves_camera:
        shift, turn = r.camera_shift_m, r.camera_turn_deg
        parts.append(f"camera ±{max(map(abs, shift)) * 100:g} cm ±{max(map(abs, turn)):g}°")
    compliance = (r.stretch_compliance_scale, r.bend_compliance_scale)
    if compliance != ((1.0, 1.0),) * 2:
        low, high = min(c[0] for c in compliance), max(c[1] for c in compliance)
        parts.append(f"compliance x{low:.3g}-{high:.3g}")
    for name in ("friction", "thickness", "garment_size", "garment_aspect"):
        low, high = getattr(r, f"{name}_scale")
        if (low, high) != (1.0, 1.0):
            parts.append(f"{name.removeprefix('garment_')} x{low:.3g}-{high:.3g}")
    parts += picture_parts(cfg)
    parts.append(sensor)
    return ", ".join(parts)


def picture_parts(cfg) -> list[str]:
    """A column's words for the robot and the room in its pictures."""
    parts = []
    if cfg.robot is not None:
        ranges = cfg.randomise.robot
        approaches = (ranges.approaches if ranges else ()) or (cfg.robot.approach,)
        parts.append("robot from " + "/".join(approaches))
    room = cfg.room
    if room is not None:
        shown = [f"wall {room.wall_probability:.0%}" if room.wall_probability else "",
                 f"table {room.table_probability:.0%}" if room.table_probability else "",
                 f"{room.boxes[0]}-{room.boxes[1]} boxes" if room.boxes[1] else ""]  # fmt: skip
        parts.append("room: " + (" ".join(p for p in shown if p) or "fixed"))
    return parts


def markdown(summary: dict) -> str:
    conditions = summary["conditions"]
    header = "| model | " + " | ".join(c["label"] for c in conditions) + " |"
    lines = [
        "# Robustness: ROC-AUC / hanged F1 per test condition",
        "",
        "Each column is a dataset's test split through a depth sensor model; "
        "n/a: the model cannot read those samples.",
        "",
        header,
        "|" + " --- |" * (len(conditions) + 1),
        "| test samples (hang rate) | "
        + " | ".join(f"{c['n']:,} ({c['hang_rate']:.1%})" for c in conditions)
        + " |",
    ]
    for name in summary["models"]:
        cells = [c["cells"][name] for c in conditions]
        lines.append(f"| {name} | " + " | ".join(cell_text(cell) for cell in cells) + " |")
    lines += ["", "Datasets:", ""]
    for path in dict.fromkeys(c["dataset"] for c in conditions):
        lines.append(f"- `{path}`")
    return "\n".join(lines) + "\n"


def cell_text(cell: dict | None) -> str:
    if cell is None:
        return "n/a"
    auc = "-" if cell["roc_auc"] is None else f"{cell['roc_auc']:.3f}"
    return f"{auc} / {cell['hanged_f1']:.2f}"
