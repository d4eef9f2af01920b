"""A measured background: the empty scene a real camera captured once, put to use.

A model knows the scene it was trained in: the hanger and the floor as its
simulated camera saw them. A real camera also sees a wall, a table, a
person: anything nearer than the sensor's range. Given that camera's own
picture of the scene without garment or robot (`--background`), a pixel of
an image is the garment's (or the robot's) where it lies nearer than the
background by more than the model's garment margin; every other pixel takes
the model's own empty scene. The model then sees its training scene with the
garment in it, whatever stands behind.
"""

from __future__ import annotations

import weakref

import numpy as np

from hangnet.data.scene import check_background, swap_background
from hangnet.errors import HangnetError

# Each loaded model's empty scene, ray cast once: every image checked or swapped reads it.
_EMPTY_SCENES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def model_empty_scene(model) -> np.ndarray:
    """The model's training scene as its camera saw it with no garment: uint16 mm
    [H, W], read-only, computed once per loaded model."""
    if model not in _EMPTY_SCENES:
        import torch

        from hangnet.models.reproject import calibrated_view, training_config
        from hangnet.sim import raycast

        camera, arrays = calibrated_view(training_config(model))
        scene = camera.to_mm(torch.from_numpy(raycast.scene_depth(camera, arrays))[None])[0]
        scene = np.asarray(scene)
        scene.setflags(write=False)
        _EMPTY_SCENES[model] = scene
    return _EMPTY_SCENES[model]


def garment_margin_mm(model) -> float:
    """How much nearer than the scene a pixel must be to be the garment's: the model's own."""
    return float(getattr(model.net, "garment_mm", 3.0))


def on_model_scene(depth_mm: np.ndarray, background_mm: np.ndarray, model,
                   name: str = "the image") -> np.ndarray:  # fmt: skip
    """`depth_mm` (uint16 mm, [H, W] or [N, H, W], of the model's camera) with every pixel
    that is not nearer than `background_mm` [H, W] replaced by the model's empty scene."""
    margin = garment_margin_mm(model)
    check_background(depth_mm, background_mm, margin, name)
    empty = model_empty_scene(model)
    if empty.shape != background_mm.shape:
        (h, w), (bh, bw) = empty.shape, background_mm.shape
        raise HangnetError(f"the model's camera is {w}x{h}, the background {bw}x{bh}: give "
                           "--intrinsics to bring both to the model's camera")  # fmt: skip
    return swap_background(depth_mm, background_mm, empty, margin)
