"""ONNX export of a model directory, checked against PyTorch with onnxruntime.

The exported graph takes the *preprocessed* image, float32 [N, 1, H, W] in
[0, 1] (hangnet.data.preprocess.preprocess_depth) at the model's `input_hw`,
with a dynamic batch axis, and returns what `Model.predict` returns: p_floor
(a probability, not a logit), com or trajectory. A model's input transform
(a resize and a rescale, in model.json) is part of the graph, as two matrix
products and an affine map.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from hangnet.data.preprocess import InputTransform
from hangnet.errors import HangnetError
from hangnet.models.files import load_model
from hangnet.models.nets import probabilities
from hangnet.outputs import claim_file

TOLERANCE = 1e-4  # float32 kernels differ between runtimes in the last bits


OUTPUT_NAMES = {"classification": ("p_floor",), "regression": ("com",),
                "multi": ("p_floor", "trajectory")}  # fmt: skip


class Deployed(torch.nn.Module):
    """The input transform, then the net with the sigmoid applied, its outputs as a
    tuple in `names` order."""

    def __init__(self, net: torch.nn.Module, names: tuple[str, ...], transform: InputTransform):
        super().__init__()
        self.net = net
        self.names = names
        rows, cols = transform.matrices()
        self.register_buffer("rows", torch.from_numpy(rows.copy()))
        self.register_buffer("cols_t", torch.from_numpy(np.ascontiguousarray(cols.T)))
        self.low, self.high = transform.output_range
        self.identity = transform.is_identity

    def forward(self, x: torch.Tensor):
        if not self.identity:
            x = self.low + (self.high - self.low) * (self.rows @ x @ self.cols_t)
        shown = probabilities(self.net(x))
        return tuple(shown[k] for k in self.names)


def export_onnx(model_dir: str | Path, out: str | Path, check: bool = True,
                force: bool = False) -> dict[str, float]:  # fmt: skip
    """Write `out` (`hangnet export`) and, with `check`, return the largest absolute
    difference of onnxruntime's outputs from PyTorch's, per output. An existing
    `out` is refused, unless `force` replaces it.

    >>> diffs = export_onnx("pretrained/paper-classify", "paper-classify.onnx")
    >>> sorted(diffs), max(diffs.values()) < TOLERANCE
    (['p_floor', 'trajectory'], True)
    """
    model = load_model(model_dir)
    if model.task not in OUTPUT_NAMES:
        raise HangnetError(
            f"{model_dir} is a {model.task} model, which takes no image: export an image model"
        )
    if Path(out).suffix != ".onnx":
        raise HangnetError(f"--onnx {out}: give a file name ending in .onnx")
    claim_file(out, force)
    names = OUTPUT_NAMES[model.task]
    wrapper = Deployed(model.net, names, model.transform).eval()
    h, w = model.input_hw
    example = torch.rand(2, 1, h, w, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        reference = wrapper(example)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # The torch.export-based exporter (onnxscript); the TorchScript one is deprecated.
    torch.onnx.export(
        wrapper,
        (example,),
        str(out),
        input_names=["depth"],
        output_names=names,
        dynamic_shapes=({0: torch.export.Dim("n")},),
        dynamo=True,
        verbose=False,
    )
    if not check:
        return {}
    return compare_with_torch(out, example.numpy(), dict(zip(names, reference)))


def compare_with_torch(onnx_path: Path, x: np.ndarray, reference: dict) -> dict:
    import onnxruntime as ort

    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    got = dict(zip([o.name for o in session.get_outputs()], session.run(None, {"depth": x})))
    diffs = {k: float(np.abs(got[k] - v.numpy()).max()) for k, v in reference.items()}
    worst = max(diffs.values())
    if worst > TOLERANCE:
        raise HangnetError(f"{onnx_path}: ONNX outputs differ from PyTorch by {worst:.2e}")
    return diffs
