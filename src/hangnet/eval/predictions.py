"""The models an evaluation runs: model directories and sweep folders found and
loaded, each model named, and its outputs on every sample of a split."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hangnet.errors import HangnetError
from hangnet.models.files import META, Model, load_model
from hangnet.training.data import in_order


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


def model_name(path: Path, model: Model) -> str:
    label = model.meta["architecture"]
    if model.task == "state":
        label += " (state: pin vertex and location, no image)"
    if model.task == "regression":
        label += f" t={model.time_step}"
    return f"{label} ({path.name})"
