"""The networks of the paper's section 3, and the two-headed net of its future work.

All three share one trunk (Figs. 2 and 3):

    set 1: conv 3x3x16, ELU, conv 3x3x16, ELU, max-pool 2x2 stride 2
    set 2: conv 3x3x32, ELU,                   max-pool 2x2 stride 2
    set 3: conv 3x3x16, ELU, conv 3x3x16, ELU, max-pool 2x2 stride 2
    set 4: conv 3x3x32, ELU,                   max-pool 2x2 stride 2
    dense 300, ELU (500 in the published layout)

and differ only in the head on top of the dense units:

    HANGnet           3 units, ELU: (X, Y, Z) of the centre of mass at one time step
    HANGnet_classify  1 unit, sigmoid: P(floor); "floor" when above 0.5
    HANGnet_multi     51 x 3 units, linear (the whole trajectory) and 1 unit, sigmoid (P(floor))

The paper's text gives no input size or padding. By default the convolutions
use 'same' padding, so an H x W input reaches the dense layer as
32 x floor(H/16) x floor(W/16) features; the `*_published` networks follow
the paper's published code instead (LAYOUTS) and have its exact parameter
counts at 180 x 240 (docs/models.md). The classifier's forward returns the
*logit*; `probabilities` applies the sigmoid. Training uses the logit because
BCE-with-logits is numerically stable; everything a user sees is a probability.
HANGres, beyond the paper, is in models/res.py; the architectures by name, and
their parameter counts, in models/architectures.py.
"""

from __future__ import annotations

import itertools

import torch
from torch import nn

N_FRAMES = 51


def conv_set(c_in: int, widths: tuple[int, ...], padding: int = 1) -> list[nn.Module]:
    """3x3 convolutions with ELU ('same' with padding 1, 'valid' with 0), then
    2x2 max-pooling with stride 2.

    The set's last ELU runs after the pooling, not before: ELU is increasing,
    so max(ELU(a), ELU(b)) = ELU(max(a, b)) and the network computes the same
    function, with the same gradients, while that ELU touches a quarter of the
    pixels (the element-wise layers, not the convolutions, dominate a CPU
    training step: docs/performance.md). Only parameter-free layers move, so the
    parameter names are those of the paper's order.
    """
    layers: list[nn.Module] = []
    for c_out in widths:
        layers += [nn.Conv2d(c_in, c_out, kernel_size=3, padding=padding), nn.ELU()]
        c_in = c_out
    return layers[:-1] + [nn.MaxPool2d(kernel_size=2, stride=2), nn.ELU()]


# How the trunk pads. "same": every convolution keeps the size (this
# package's choice where the paper gives none). "published": the paper's
# published Keras code (roboticslab-uc3m/textiles-hanging, models.py): the
# input padded by 1, sets 1 and 3 padded ("same"), sets 2 and 4 unpadded
# ("valid"), and 500 dense units. At its 180 x 240 input that gives 4,160
# features and exactly the paper's parameter counts.
LAYOUTS = {"same": (1, 1, 300, 0), "published": (1, 0, 500, 1)}


def trunk_features(h: int, w: int, layout: str) -> int:
    """The flattened size after the four sets, for an h x w input."""
    padded, valid, _, input_pad = LAYOUTS[layout]
    if min(h, w) < 16:
        raise ValueError(f"input {h}x{w} is too small: four 2x2 poolings need at least 16x16")
    dims = []
    for size in (h, w):
        size += 2 * input_pad
        for pad in (padded, valid, padded, valid):
            size = (size + 2 * pad - 2) // 2  # the set's last 3x3 conv, then the pooling
        dims.append(size)
    if min(dims) < 1:
        raise ValueError(f"input {h}x{w} is too small for the {layout} layout")
    return 32 * dims[0] * dims[1]


class Trunk(nn.Module):
    """Four convolutional sets and the dense layer (300 units, 500 published)."""

    def __init__(self, input_hw: tuple[int, int], layout: str = "same"):
        super().__init__()
        padded, valid, self.hidden, input_pad = LAYOUTS[layout]
        n_features = trunk_features(*input_hw, layout)
        self.features = nn.Sequential(
            *([nn.ZeroPad2d(input_pad)] if input_pad else []),
            *conv_set(1, (16, 16), padded),
            *conv_set(16, (32,), valid),
            *conv_set(32, (16, 16), padded),
            *conv_set(16, (32,), valid),
            nn.Flatten(),
        )
        self.dense = nn.Sequential(nn.Linear(n_features, self.hidden), nn.ELU())
        # The layers up to the first convolution run in float32 even under bf16
        # autocast: bfloat16 would round a depth of 1-2 m to 7.8 mm steps (see HANGres).
        self.n_float32 = (1 if input_pad else 0) + 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        layers = iter(self.features)
        with torch.autocast(x.device.type, enabled=False):
            x = x.float()
            for layer in itertools.islice(layers, self.n_float32):
                x = layer(x)
        for layer in layers:  # the rest
            x = layer(x)
        return self.dense(x)


class HANGnet(nn.Module):
    """Regression: the centre of mass (X, Y, Z) in metres at one time step."""

    task = "regression"

    def __init__(self, input_hw: tuple[int, int], layout: str = "same"):
        super().__init__()
        self.trunk = Trunk(input_hw, layout)
        self.head = nn.Sequential(nn.Linear(self.trunk.hidden, 3), nn.ELU())  # the paper's ELU

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"com": self.head(self.trunk(x))}


class HANGnetClassify(nn.Module):
    """Classification: the logit of P(floor)."""

    task = "classification"

    def __init__(self, input_hw: tuple[int, int], layout: str = "same"):
        super().__init__()
        self.trunk = Trunk(input_hw, layout)
        self.head = nn.Linear(self.trunk.hidden, 1)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"floor_logit": self.head(self.trunk(x)).squeeze(1)}


class HANGnetMulti(nn.Module):
    """One trunk, two heads: the 51 x 3 trajectory (linear) and the logit of P(floor).

    The trajectory head is linear rather than ELU: an ELU output cannot go below
    -1 m, a bound with no physical meaning for Y.
    """

    task = "multi"

    def __init__(self, input_hw: tuple[int, int]):
        super().__init__()
        self.trunk = Trunk(input_hw)
        self.trajectory_head = nn.Linear(300, N_FRAMES * 3)
        self.floor_head = nn.Linear(300, 1)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        z = self.trunk(x)
        return {
            "trajectory": self.trajectory_head(z).view(-1, N_FRAMES, 3),
            "floor_logit": self.floor_head(z).squeeze(1),
        }


def probabilities(outputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Raw outputs -> what users see: the floor logit becomes p_floor."""
    shown = {k: v for k, v in outputs.items() if k != "floor_logit"}
    if "floor_logit" in outputs:
        shown["p_floor"] = torch.sigmoid(outputs["floor_logit"])
    return shown
