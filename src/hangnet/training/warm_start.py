"""Where a network's weights start before its first epoch, beyond their random draw:
another model's weights (`--init`), or a trajectory head set from the training data."""

from __future__ import annotations

import numpy as np
import torch

from hangnet.errors import HangnetError
from hangnet.training.data import Split
from hangnet.training.runner import CPU_PIECE


@torch.no_grad()
def start_at_mean_trajectory(net: torch.nn.Module, split: Split) -> None:
    """The multi-head's linear trajectory head starts at the mean training trajectory
    (with an anchor: at its mean offset from the visible centroid).

    From a zero bias it would spend its first epochs learning that the
    garment starts 1.3 m up; from the mean it learns the deviations at once.
    """
    mean = split.com.mean(0)
    if getattr(net, "anchor", False):
        mean = mean - mean_visible_centroid(net, split)
    net.trajectory_head.bias.copy_(torch.from_numpy(mean.reshape(-1)))


def mean_visible_centroid(net: torch.nn.Module, split: Split, n: int = 1024) -> np.ndarray:
    """HANGres's visible centroid [3], averaged over the split's first n images."""
    images = torch.from_numpy(split.images.read(np.arange(min(n, len(split)))))[:, None]
    centroids = [net.visible_centroid(net.point_map(images[k : k + CPU_PIECE]))
                 for k in range(0, len(images), CPU_PIECE)]  # fmt: skip
    return torch.cat(centroids).mean(0).numpy()


@torch.no_grad()
def start_from(net: torch.nn.Module, directory: str, split: Split) -> None:
    """Load `directory`'s weights into `net` (`--init`): same architecture and shapes.

    Where the trajectory's base changes (a model without an anchor into one
    with it), the old trajectory head means something else: it restarts at
    its least-squares fit on the source's features (`refit_trajectory_head`),
    so fine-tuning starts from a sound trajectory rather than jolting the
    features that the classifier shares.
    """
    from hangnet.models.files import load_model

    source = load_model(directory)
    name = type(net).__name__
    if source.meta["architecture"] != name:
        raise HangnetError(
            f"--init {directory}: a {source.meta['architecture']} model cannot start a {name}"
        )
    ours = net.state_dict()
    theirs = source.net.state_dict()
    for key, value in theirs.items():
        if key not in ours or ours[key].shape != value.shape:
            raise HangnetError(
                f"--init {directory}: its {key} does not fit this network's (another "
                "--width, --crop or --downsample?)"
            )
    scene = net.scene.clone() if hasattr(net, "scene") else None
    net.load_state_dict(theirs)
    if scene is not None:  # this dataset's empty scene, not the source's
        net.scene.copy_(scene)
    if getattr(source.net, "anchor", False) != getattr(net, "anchor", False):
        refit_trajectory_head(net, split)


@torch.no_grad()
def refit_trajectory_head(net: torch.nn.Module, split: Split, n: int = 4096) -> None:
    """HANGres's linear trajectory head set to the ridge fit, over the split's first
    n samples, of their trajectories (less the base) on the network's features."""
    was_training = net.training
    net.eval()
    images = torch.from_numpy(split.images.read(np.arange(min(n, len(split)))))[:, None]
    parts = [net.features(images[k : k + 64]) for k in range(0, len(images), 64)]
    net.train(was_training)
    z = torch.cat([p[0] for p in parts]).double()
    base = torch.cat([p[1] for p in parts]).double()
    x = torch.cat([z, torch.ones(len(z), 1, dtype=z.dtype)], 1)
    y = (torch.from_numpy(split.com[: len(x)]).double() - base[:, None]).flatten(1)
    gram = x.T @ x
    ridge = 1e-3 * gram.diagonal().mean() * torch.eye(len(gram), dtype=gram.dtype)
    w = torch.linalg.solve(gram + ridge, x.T @ y)  # [features + 1, 51 x 3]
    net.trajectory_head.weight.copy_(w[:-1].T.float())
    net.trajectory_head.bias.copy_(w[-1].float())
