"""Model directories (docs/model-format.md) and the prediction API.

A model directory holds `model.safetensors` (the weights) and `model.json`
(architecture, input size, task, time step, preprocessing, training config,
dataset path and content hash, metrics, and the weights' SHA-256 so that a
mismatched pair of files is caught). Loading needs no training code:

    model = hangnet.load_model("models/classify")
    model.predict(depth_m)     # float metres, [H, W] or [N, H, W]
    model.predict_mm(depth_mm) # uint16 millimetres
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from hangnet.data.preprocess import MAX_RANGE_M, InputTransform, preprocess_depth
from hangnet.errors import HangnetError
from hangnet.models.architectures import ARCHITECTURES, PAPER_PARAMETERS, build, count_parameters
from hangnet.models.depth_input import as_batch, check_mm, metres_to_mm
from hangnet.models.nets import probabilities

if TYPE_CHECKING:  # the state model is imported where one is loaded
    from hangnet.models.state import StateModel

MODEL_FORMAT = 1
WEIGHTS, META = "model.safetensors", "model.json"
PREPROCESSING = {
    "function": "hangnet.data.preprocess.preprocess_depth",
    "input": "uint16 depth in mm; 0 = no return",
    "max_range_m": MAX_RANGE_M,
    "output": "float32 [1, H, W] = min(depth_m, 2 m) / 2 m, missing -> 1",
    "metres_to_mm": "round to the nearest mm; NaN, inf and <= 0 -> 0",
    # Then the model's input transform (data/preprocess.py, InputTransform):
    # resize to resize_hw with anti-aliasing, map [0, 1] linearly onto output_range.
    "resize_hw": None,  # None: input_hw, no resize
    "output_range": [0.0, 1.0],
}
# 4 x 16 x 240 x 240 float32 is 15 MB a full-resolution layer, which stays in the
# CPU's cache: 1.5x faster per image than 64 at once (docs/models.md). HANGres
# works on downsampled images, where larger batches pay.
PREDICT_BATCH = {"HANGres": 64}
PREDICT_BATCH_PAPER = 4


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_model(
    directory: str | Path, net: torch.nn.Module, meta: dict, transform: InputTransform | None = None
) -> Path:
    """Write weights and metadata; `meta` needs architecture, input_hw, task (time_step).
    `transform` is what the network sees of the preprocessed image (None: it as it is)."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    save_file(state, str(directory / WEIGHTS), metadata={"architecture": meta["architecture"]})
    readable_by_all(directory / WEIGHTS)
    full = {
        "hangnet_model": MODEL_FORMAT,
        **meta,
        "input_hw": list(meta["input_hw"]),
        "parameters": count_parameters(net),
        "paper_parameters": PAPER_PARAMETERS.get(meta["architecture"]),
        "preprocessing": PREPROCESSING | ({} if transform is None else transform.meta()),
        "weights_sha256": file_sha256(directory / WEIGHTS),
    }
    (directory / META).write_text(json.dumps(full, indent=2) + "\n")
    return directory


def readable_by_all(path: Path) -> None:
    """The mode the umask gives a new file: safetensors writes 0600, so that a model
    copied to a shared folder or a container could not be read by others."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def update_metrics(directory: str | Path, section: str, metrics: dict) -> None:
    """Add or replace one section of model.json's `metrics` (e.g. 'test')."""
    path = Path(directory) / META
    meta = json.loads(path.read_text())
    meta.setdefault("metrics", {})[section] = metrics
    path.write_text(json.dumps(meta, indent=2) + "\n")


class Model:
    """A trained model, ready to predict on depth images."""

    def __init__(self, net: torch.nn.Module, meta: dict, directory: Path):
        # Channels-last: same numbers, about 1.5x faster at batch 1 on the CPU.
        self.net = net.eval().to(memory_format=torch.channels_last)
        self.meta = meta
        self.directory = directory
        self.task: str = meta["task"]
        self.input_hw: tuple[int, int] = tuple(meta["input_hw"])
        self.transform = model_transform(meta)
        self.time_step: int | None = meta.get("time_step")
        self.batch = PREDICT_BATCH.get(meta["architecture"], PREDICT_BATCH_PAPER)

    def __repr__(self) -> str:
        return f"Model({self.directory}, {self.meta['architecture']}, {self.task})"

    def predict(self, depth_m: np.ndarray) -> dict[str, np.ndarray]:
        """Float metres, [H, W] or [N, H, W] -> a dict of numpy arrays with leading N.

        classification: p_floor [N]; regression: com [N, 3] (metres) and t [N];
        multi: p_floor [N] and trajectory [N, 51, 3].
        """
        depth_mm = metres_to_mm(as_batch(np.asarray(depth_m), self.input_hw))
        return self.predict_preprocessed(preprocess_depth(depth_mm))

    def predict_mm(self, depth_mm: np.ndarray) -> dict[str, np.ndarray]:
        """uint16 millimetres (0 = no return), [H, W] or [N, H, W]."""
        depth_mm = check_mm(as_batch(np.asarray(depth_mm), self.input_hw))
        return self.predict_preprocessed(preprocess_depth(depth_mm))

    @torch.inference_mode()
    def predict_preprocessed(self, images: np.ndarray) -> dict[str, np.ndarray]:
        """Already preprocessed float32 [N, H, W] in [0, 1] (`preprocess_depth`), at
        `input_hw`; the model's input transform is applied here."""
        images = self.transform(as_batch(images, self.input_hw, "preprocessed images"))
        parts: dict[str, list[np.ndarray]] = {}
        for start in range(0, len(images), self.batch):
            x = torch.from_numpy(np.ascontiguousarray(images[start : start + self.batch]))
            x = x[:, None].contiguous(memory_format=torch.channels_last)
            shown = probabilities(self.net(x))
            for key, value in shown.items():
                parts.setdefault(key, []).append(value.float().numpy())
        out = {key: np.concatenate(values) for key, values in parts.items()}
        if self.task == "regression":
            out["t"] = np.full(len(images), self.time_step, dtype=np.int64)
        return out


def read_meta(directory: Path) -> dict:
    meta_path = directory / META
    if not meta_path.is_file():
        raise HangnetError(f"{directory}: no {META}; not a hangnet model directory")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise HangnetError(f"{meta_path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or "hangnet_model" not in meta:
        raise HangnetError(f"{meta_path}: not a hangnet model file (no hangnet_model key)")
    if meta["hangnet_model"] != MODEL_FORMAT:
        raise HangnetError(
            f"{meta_path}: hangnet model format {meta['hangnet_model']!r}; this version reads "
            f"format {MODEL_FORMAT}: train it again with this version"
        )
    for key in ("architecture", "input_hw", "task", "weights_sha256"):
        if key not in meta:
            raise HangnetError(f"{meta_path}: missing key {key!r}")
    if meta["architecture"] not in ARCHITECTURES and meta["architecture"] != "HANGstate":
        raise HangnetError(f"{meta_path}: unknown architecture {meta['architecture']!r}")
    return meta


def load_model(directory: str | Path) -> Model | StateModel:
    """A model directory written by `hangnet train`, its weights checked against its
    model.json: an image model (`Model`: `predict(depth_m)`, `predict_mm(depth_mm)`)
    or, for the state task, a state model (`models.state.StateModel`:
    `predict(vertex, xyz)`, no image). Both have `task`, `meta` and `directory`,
    and `predict` returns a dict of arrays with one row per input.

    >>> import hangnet
    >>> model = hangnet.load_model("pretrained/paper-classify")
    >>> model.task, sorted(model.predict_mm(np.zeros((240, 320), np.uint16)))
    ('multi', ['p_floor', 'trajectory'])
    >>> state = hangnet.load_model("pretrained/paper-state")
    >>> state.predict([65], [[0.0, 0.0, 1.4]])["p_floor"].shape
    (1,)
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    directory = Path(directory)
    if not directory.is_dir():
        raise HangnetError(f"{directory}: no such model directory")
    meta = read_meta(directory)
    weights = directory / WEIGHTS
    if not weights.is_file():
        raise HangnetError(f"{directory}: no {WEIGHTS}")
    try:  # read first: a torn file is named as such, not as another training's
        state = load_file(str(weights))
    except (SafetensorError, OSError) as exc:
        raise HangnetError(f"{weights}: unreadable, truncated or not safetensors ({exc})") from None
    if file_sha256(weights) != meta["weights_sha256"]:
        raise HangnetError(
            f"{directory}: {WEIGHTS} does not match {META} (SHA-256 differs): "
            "the two files come from different trainings"
        )
    try:
        return _built(meta, state, directory)
    except (TypeError, ValueError, KeyError, RuntimeError) as exc:  # an edited model.json
        raise HangnetError(
            f"{directory}: {META}'s architecture fields do not fit {WEIGHTS} ({exc}): "
            "restore the model.json that was written with it"
        ) from None


def _built(meta: dict, state: dict, directory: Path) -> Model | StateModel:
    """The network that model.json describes, with the weights loaded."""
    params = meta.get("architecture_params", {})
    if meta["architecture"] == "HANGstate":
        from hangnet.models.state import HANGstate, StateModel

        net = HANGstate(**params)
        _check_state(net, state, directory)
        net.load_state_dict(state)
        return StateModel(net, meta, directory)
    net = build(meta["architecture"], model_transform(meta).input_hw, **params)
    _check_state(net, state, directory)
    net.load_state_dict(state)
    return Model(net, meta, directory)


def model_transform(meta: dict) -> InputTransform:
    """The input transform a model.json names (older files: none, plain)."""
    return InputTransform.from_meta(meta.get("preprocessing", {}), meta["input_hw"])


def _check_state(net: torch.nn.Module, state: dict, directory: Path) -> None:
    expected = net.state_dict()
    for key in sorted(set(expected) | set(state)):
        if key not in state:
            raise HangnetError(f"{directory}: {WEIGHTS} lacks tensor {key!r}")
        if key not in expected:
            raise HangnetError(f"{directory}: {WEIGHTS} has unexpected tensor {key!r}")
        if tuple(state[key].shape) != tuple(expected[key].shape):
            raise HangnetError(
                f"{directory}: tensor {key!r} is {tuple(state[key].shape)} in {WEIGHTS}, "
                f"{tuple(expected[key].shape)} for the {META} architecture"
            )
