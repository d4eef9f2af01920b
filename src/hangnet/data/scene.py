"""What a dataset's scene is, as training sees it: derived from the stored generation config.

A dataset stores its full generation config, so the camera, the world and
the garment it was simulated with can be rebuilt from it exactly. This is
the one place that does so for training: the image the camera takes with no
garment (HANGres finds the garment against it), and the mirror symmetries of
the setup (which flipped images, and which reflected pins, are trials of the
same setup: sim/symmetry.py).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hangnet.data.dataset import Dataset
from hangnet.data.preprocess import preprocess_depth
from hangnet.errors import HangnetError

if TYPE_CHECKING:
    from hangnet.sim.garment import Garment


def empty_scene(ds: Dataset) -> np.ndarray:
    """The preprocessed image [H, W] the dataset's camera takes of its scene with no garment."""
    return preprocess_depth(empty_scene_mm(ds))


def empty_scene_mm(ds: Dataset) -> np.ndarray:
    """The image [H, W] uint16 mm that the dataset's camera takes of its scene: the
    hanger and the floor, no garment, no robot, no room."""
    from hangnet.sim.camera import Camera
    from hangnet.sim.world import World

    cfg = ds.config
    camera = Camera.from_config(cfg.camera)
    return camera.to_mm(camera.scene_depth(World.from_config(cfg.scene)))


# An image farther than its background over more than this share of its pixels
# was not taken by the camera that took the background, from where it stood.
MOVED_SHARE = 0.10


def check_background(depth_mm: np.ndarray, background_mm: np.ndarray, margin_mm: float,
                     name: str = "the image") -> None:  # fmt: skip
    """A one-line error where `background_mm` [H, W] cannot be `depth_mm`'s [.., H, W]."""
    if background_mm.ndim != 2:
        shape = "x".join(map(str, background_mm.shape))
        raise HangnetError(f"the background must be one depth image [H, W], not {shape}")
    if depth_mm.shape[-2:] != background_mm.shape:
        (h, w), (bh, bw) = depth_mm.shape[-2:], background_mm.shape
        raise HangnetError(f"{name} is {w}x{h} but the background is {bw}x{bh}: capture the "
                           "background with the same camera and resolution")  # fmt: skip
    seen = np.where(depth_mm == 0, np.inf, depth_mm.astype(np.float64))
    empty = np.where(background_mm == 0, np.inf, background_mm.astype(np.float64))
    farther = (seen > empty + margin_mm).mean(axis=(-2, -1))
    if np.any(farther > MOVED_SHARE):
        worst = float(np.max(farther))
        raise HangnetError(f"{name} lies behind its background over {worst:.0%} of its pixels: "
                           "the camera moved, or the background is of another scene; capture "
                           "the background again from where the camera stands")  # fmt: skip


def swap_background(depth_mm: np.ndarray, background_mm: np.ndarray, empty_mm: np.ndarray,
                    margin_mm: float) -> np.ndarray:  # fmt: skip
    """`depth_mm` [..., H, W] where it is nearer than `background_mm` by more than
    `margin_mm` (the garment, the robot), `empty_mm` [H, W] everywhere else."""
    behind = np.where(background_mm == 0, np.inf, background_mm.astype(np.float64))
    garment = (depth_mm > 0) & (depth_mm.astype(np.float64) < behind - margin_mm)
    return np.where(garment, depth_mm, empty_mm).astype(np.uint16)


class BackgroundSwap:
    """A dataset's images with each trial's stored background (`background_mm`, a
    config with a room) swapped for the dataset's empty scene: the measured-background
    path (models/background.py) on simulated trials. `noise` (`SensorNoise`, or
    None) passes each background through the images' sensor, drawn apart from them."""

    def __init__(self, ds: Dataset, margin_mm: float, noise=None):
        self.backgrounds, self.empty = ds.group["background_mm"], empty_scene_mm(ds)
        self.margin_mm, self.noise = margin_mm, noise

    def __call__(self, depth_mm: np.ndarray, samples: np.ndarray, epoch: int = 0) -> np.ndarray:
        from hangnet.data.sensors import apply_sensor

        background = self.backgrounds.get_orthogonal_selection((samples,))
        if self.noise is not None:
            n = self.noise
            background = apply_sensor(n.model, background, samples, n.camera, n.seed + 1, epoch)
        return swap_background(depth_mm, background, self.empty, self.margin_mm)


def garment(ds: Dataset) -> Garment:
    """The garment the dataset's trials dropped, as its config builds it."""
    from hangnet.sim.garment import build_garment

    cfg = ds.config
    return build_garment(cfg.garment, cfg.material)


def image_mirror_symmetric(ds: Dataset) -> bool:
    """Whether an image flipped left to right is the image of the mirror trial."""
    from hangnet.sim.symmetry import image_mirror

    return image_mirror(ds.config, garment(ds))


def trial_mirrors(ds: Dataset, cloth: Garment) -> dict[tuple[int, int], np.ndarray]:
    """(sx, sy) -> the vertex permutation of each reflection that maps a trial of the
    dataset's setup (its scene and `cloth`, the dataset's `garment`) onto another."""
    from hangnet.sim.symmetry import trial_mirrors as mirrors

    return mirrors(ds.config, cloth)
