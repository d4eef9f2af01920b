"""The paper's losses (sections 3.1, 3.2 and 4), and the targets a task's loss compares
the network's outputs with.

Regression, eq. 1: w_x (X - X^)^2 + w_y (Y - Y^)^2 + w_z (Z - Z^)^2, averaged
over the batch, with w = (0.033, 0.033, 0.33) so that Z, the coordinate that
decides hanged or floor, counts ten times more.

Classification: binary cross-entropy weighted for the class imbalance. Each
sample's BCE is multiplied by its class's weight N / (2 N_c) (the 'balanced'
weights: both classes then carry equal total weight), then averaged over the
batch, which is what Keras' `class_weight` does.

L2 of strength 0.001 (the paper's published training code; its text, 4.2.1,
says 0.01, which stops learning) in Keras is `kernel_regularizer=l2(0.001)`:
0.001 * sum(w^2) over every conv and dense kernel (not the biases), added to
the loss. We add exactly that term. Through Adam this equals
`torch.optim.Adam(weight_decay=0.002)` on the kernels only (Adam's weight_decay
adds wd * w to the gradient, the gradient of wd/2 * w^2); AdamW's decoupled
decay would be a different regulariser.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hangnet.training.data import Split
from hangnet.training.recipes import TrainConfig

MIRROR_Y = torch.tensor([1.0, -1.0, 1.0])  # a trial reflected in the plane y = 0


def weighted_squared_error(
    pred: torch.Tensor, target: torch.Tensor, weights: tuple[float, float, float]
) -> torch.Tensor:
    """Eq. 1, averaged over every leading axis (samples, and frames for a trajectory)."""
    w = torch.as_tensor(weights, dtype=pred.dtype, device=pred.device)
    return ((pred - target) ** 2 * w).sum(-1).mean()


def balanced_class_weights(floor: np.ndarray) -> tuple[float, float]:
    """(weight of hanged, weight of floor) = N / (2 N_c); a class that is absent gets 0.

    An absent class has no samples to weigh, so its weight never enters the
    loss; 0 keeps the number finite and the record honest.
    """
    counts = np.bincount(np.asarray(floor, dtype=np.int64), minlength=2)[:2]
    present = int((counts > 0).sum())
    if present == 0:
        return (0.0, 0.0)
    return tuple(float(len(floor) / (present * c)) if c else 0.0 for c in counts)


def weighted_bce(
    logit: torch.Tensor, floor: torch.Tensor, class_weights: tuple[float, float]
) -> torch.Tensor:
    """Mean over the batch of class_weight[label] * BCE(sigmoid(logit), label)."""
    target = floor.to(logit.dtype)
    per_sample = F.binary_cross_entropy_with_logits(logit, target, reduction="none")
    w = torch.as_tensor(class_weights, dtype=logit.dtype, device=logit.device)[floor.long()]
    return (w * per_sample).mean()


def kernels(net: nn.Module) -> list[torch.Tensor]:
    """The weights L2 applies to: conv and dense kernels, not biases."""
    return [m.weight for m in net.modules() if isinstance(m, nn.Conv2d | nn.Linear)]


def l2_penalty(net: nn.Module, strength: float) -> torch.Tensor:
    """strength * sum of squared kernel weights (Keras' l2 regulariser)."""
    return strength * sum((w**2).sum() for w in kernels(net))


def targets(split: Split, cfg: TrainConfig, idx, mirrored=None) -> dict[str, torch.Tensor]:
    """The tensors a task's loss compares the outputs with.

    `mirrored` [len(idx)] marks samples whose image was flipped: their CoM is
    the mirror trial's, with Y negated; the outcome is the same.
    """
    com = torch.from_numpy(split.com[idx])
    if mirrored is not None and mirrored.any():
        com = torch.where(torch.from_numpy(mirrored)[:, None, None], com * MIRROR_Y, com)
    if cfg.task == "regression":
        return {"com": com[:, cfg.time_step]}
    floor = {"floor": torch.from_numpy(split.floor[idx].astype(np.int64))}
    if cfg.soft_labels:
        floor["p_floor"] = torch.from_numpy(split.p_floor_sim[idx].astype(np.float32))
    if cfg.task == "classification":
        return floor
    return floor | {"trajectory": com}


def data_loss(out: dict, tgt: dict, cfg: TrainConfig, class_weights) -> torch.Tensor:
    """The task's loss without the L2 term (what validation compares)."""
    if cfg.task == "regression":
        return weighted_squared_error(out["com"].float(), tgt["com"], cfg.loss_weights)
    logit = out["floor_logit"].float()
    if cfg.soft_labels:  # the outcome's own probability as the target
        bce = F.binary_cross_entropy_with_logits(logit, tgt["p_floor"])
    else:
        bce = weighted_bce(logit, tgt["floor"], class_weights)
    if cfg.task == "classification":
        return bce
    trajectory = out["trajectory"].float()
    traj = weighted_squared_error(trajectory, tgt["trajectory"], cfg.loss_weights)
    if cfg.release_weight:
        release = weighted_squared_error(
            trajectory[:, 0], tgt["trajectory"][:, 0], cfg.loss_weights
        )
        traj = traj + cfg.release_weight * release
    return cfg.trajectory_weight * traj + cfg.floor_loss_weight * bce
