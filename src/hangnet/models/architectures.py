"""The architectures by name: building one for an image size, and its parameter
count beside the paper's."""

from __future__ import annotations

from torch import nn

from hangnet.models.nets import HANGnet, HANGnetClassify, HANGnetMulti
from hangnet.models.res import HANGres

# The paper's counts (section 3). The published layout reaches them exactly at
# its 180 x 240 input; the 'same' layout is compared with them at any size.
PAPER_PARAMETERS = {"HANGnet": 2_100_707, "HANGnet_classify": 2_099_705,
                    "HANGnet_published": 2_100_707,
                    "HANGnet_classify_published": 2_099_705}  # fmt: skip


def published(net: type[nn.Module]) -> type[nn.Module]:
    """`net` in the published layout (LAYOUTS), as an architecture of its own."""

    class Published(net):
        def __init__(self, input_hw: tuple[int, int], **params):
            super().__init__(input_hw, layout="published", **params)

    Published.__name__ = Published.__qualname__ = f"{net.__name__}Published"
    return Published


ARCHITECTURES: dict[str, type[nn.Module]] = {
    "HANGnet": HANGnet,
    "HANGnet_classify": HANGnetClassify,
    "HANGnet_multi": HANGnetMulti,
    "HANGres": HANGres,
    "HANGnet_published": published(HANGnet),
    "HANGnet_classify_published": published(HANGnetClassify),
}
# The task each architecture serves: its class says it.
TASK_OF_ARCHITECTURE = {name: net.task for name, net in ARCHITECTURES.items()}
ARCHITECTURE_FOR_TASK = {"regression": "HANGnet", "classification": "HANGnet_classify",
                         "multi": "HANGnet_multi"}  # fmt: skip


def build(architecture: str, input_hw: tuple[int, int], **params) -> nn.Module:
    """The named network for images of `input_hw`; `params` are its own (HANGres: width, ...)."""
    if architecture not in ARCHITECTURES:
        known = ", ".join(ARCHITECTURES)
        raise ValueError(f"unknown architecture {architecture!r}: one of {known}")
    return ARCHITECTURES[architecture](tuple(input_hw), **params)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def parameter_report(architecture: str, input_hw: tuple[int, int], **params) -> str:
    """'HANGnet at 240x240: 2,179,907 parameters (paper: 2,100,707, +79,200)'."""
    n = count_parameters(build(architecture, input_hw, **params))
    line = f"{architecture} at {input_hw[0]}x{input_hw[1]}: {n:,} parameters"
    paper = PAPER_PARAMETERS.get(architecture)
    if paper:
        line += f" (paper: {paper:,}, {n - paper:+,})"
    return line
