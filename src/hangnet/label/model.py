"""The one place this package touches a trained model: P(floor) for dataset samples.

Everything else (compare, view) takes P(floor) as a plain array or a function
of sample indices, so it is tested with any probabilities and works with any
model that `hangnet.load_model` can open.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from hangnet.data.dataset import Dataset
from hangnet.errors import HangnetError

BATCH = 64
FloorProbability = Callable[[np.ndarray], np.ndarray]  # sample indices -> P(floor)


def floor_probability(ds: Dataset, model_dir: str | Path) -> FloorProbability:
    """A function from sample indices to the model's P(floor), batched over depth_mm."""
    from hangnet.models.files import load_model

    model = load_model(model_dir)
    if model.task not in ("classification", "multi"):
        raise HangnetError(
            f"{model_dir} is a {model.task} model: it gives no P(floor); use a "
            "classification or multi model"
        )
    image_hw = tuple(ds.group["depth_mm"].shape[1:])
    if tuple(model.input_hw) != image_hw:
        raise HangnetError(
            f"{model_dir} takes {model.input_hw[0]}x{model.input_hw[1]} images, "
            f"{ds.path} has {image_hw[0]}x{image_hw[1]}"
        )

    def predict(indices: np.ndarray) -> np.ndarray:
        out = np.empty(len(indices), dtype=np.float64)
        for start in range(0, len(indices), BATCH):
            batch = np.asarray(indices[start : start + BATCH])
            order = np.argsort(batch)  # zarr's orthogonal selection wants sorted indices
            depth = ds.group["depth_mm"].get_orthogonal_selection(
                (batch[order], slice(None), slice(None))
            )
            out[start + order] = np.asarray(model.predict_mm(depth)["p_floor"]).reshape(-1)
        return out

    return predict
