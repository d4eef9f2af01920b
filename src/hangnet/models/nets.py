"""The networks of the paper's section 3, and the two-headed net of its future work.

All three share one trunk (Figs. 2 and 3):

    set 1: conv 3x3x16, ELU, conv 3x3x16, ELU, max-pool 2x2 stride 2
    set 2: conv 3x3x32, ELU,                   max-pool 2x2 stride 2
    set 3: conv 3x3x16, ELU, conv 3x3x16, ELU, max-pool 2x2 stride 2
    set 4: conv 3x3x32, ELU,                   max-pool 2x2 stride 2
    dense 300, ELU

and differ only in the head on top of the 300 units:

    HANGnet           3 units, ELU: (X, Y, Z) of the centre of mass at one time step
    HANGnet_classify  1 unit, sigmoid: P(floor); "floor" when above 0.5
    HANGnet_multi     51 x 3 units, linear (the whole trajectory) and 1 unit, sigmoid (P(floor))

The paper gives no input size or padding; we use 'same' padding, so an H x W
input reaches the dense layer as 32 x floor(H/16) x floor(W/16) features
(docs/models.md explains the choice). The classifier's forward returns the
*logit*; `probabilities` applies the sigmoid. Training uses the logit because
BCE-with-logits is numerically stable; everything a user sees is a probability.
"""

from __future__ import annotations

import torch
from torch import nn

PAPER_PARAMETERS = {"HANGnet": 2_100_707, "HANGnet_classify": 2_099_705}
N_FRAMES = 51


def conv_set(c_in: int, widths: tuple[int, ...]) -> list[nn.Module]:
    """3x3 'same' convolutions with ELU, then 2x2 max-pooling with stride 2.

    The set's last ELU runs after the pooling, not before: ELU is increasing,
    so max(ELU(a), ELU(b)) = ELU(max(a, b)) and the network computes the same
    function, with the same gradients, while that ELU touches a quarter of the
    pixels (the element-wise layers, not the convolutions, dominate a CPU
    training step: docs/models.md). Only parameter-free layers move, so the
    parameter names are those of the paper's order.
    """
    layers: list[nn.Module] = []
    for c_out in widths:
        layers += [nn.Conv2d(c_in, c_out, kernel_size=3, padding=1), nn.ELU()]
        c_in = c_out
    return layers[:-1] + [nn.MaxPool2d(kernel_size=2, stride=2), nn.ELU()]


class Trunk(nn.Module):
    """Four convolutional sets and the 300-unit dense layer."""

    def __init__(self, input_hw: tuple[int, int], hidden: int = 300):
        super().__init__()
        h, w = input_hw
        if h < 16 or w < 16:
            raise ValueError(f"input {h}x{w} is too small: four 2x2 poolings need at least 16x16")
        self.features = nn.Sequential(
            *conv_set(1, (16, 16)),
            *conv_set(16, (32,)),
            *conv_set(32, (16, 16)),
            *conv_set(16, (32,)),
            nn.Flatten(),
        )
        self.dense = nn.Sequential(nn.Linear(32 * (h // 16) * (w // 16), hidden), nn.ELU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dense(self.features(x))


class HANGnet(nn.Module):
    """Regression: the centre of mass (X, Y, Z) in metres at one time step."""

    task = "regression"

    def __init__(self, input_hw: tuple[int, int]):
        super().__init__()
        self.trunk = Trunk(input_hw)
        self.head = nn.Sequential(nn.Linear(300, 3), nn.ELU())  # the paper's ELU output

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"com": self.head(self.trunk(x))}


class HANGnetClassify(nn.Module):
    """Classification: the logit of P(floor)."""

    task = "classification"

    def __init__(self, input_hw: tuple[int, int]):
        super().__init__()
        self.trunk = Trunk(input_hw)
        self.head = nn.Linear(300, 1)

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


ARCHITECTURES: dict[str, type[nn.Module]] = {
    "HANGnet": HANGnet,
    "HANGnet_classify": HANGnetClassify,
    "HANGnet_multi": HANGnetMulti,
}
ARCHITECTURE_FOR_TASK = {"regression": "HANGnet", "classification": "HANGnet_classify",
                         "multi": "HANGnet_multi"}  # fmt: skip


def build(architecture: str, input_hw: tuple[int, int]) -> nn.Module:
    if architecture not in ARCHITECTURES:
        known = ", ".join(ARCHITECTURES)
        raise ValueError(f"unknown architecture {architecture!r}: one of {known}")
    return ARCHITECTURES[architecture](tuple(input_hw))


def probabilities(outputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Raw outputs -> what users see: the floor logit becomes p_floor."""
    shown = {k: v for k, v in outputs.items() if k != "floor_logit"}
    if "floor_logit" in outputs:
        shown["p_floor"] = torch.sigmoid(outputs["floor_logit"])
    return shown


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def parameter_report(architecture: str, input_hw: tuple[int, int]) -> str:
    """'HANGnet at 240x240: 2,179,907 parameters (paper: 2,100,707, +79,200)'."""
    n = count_parameters(build(architecture, input_hw))
    line = f"{architecture} at {input_hw[0]}x{input_hw[1]}: {n:,} parameters"
    paper = PAPER_PARAMETERS.get(architecture)
    if paper:
        line += f" (paper: {paper:,}, {n - paper:+,})"
    return line
