"""The one depth preprocessing of docs/dataset.md (section 2), shared by every reader,
and a model's input transform on top of it.

`preprocess_depth` crops at 2 m and scales to [0, 1]: every image a reader
sees. A model may then resize that image and map it to another range before
its network (`InputTransform`): the paper's published code resizes its
320 x 240 images to 240 x 180 with anti-aliasing and scales to [-1, 1]. The
transform is written in `model.json` (`preprocessing`), so prediction,
evaluation and ONNX export apply the same one.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from hangnet.errors import HangnetError

MAX_RANGE_M = 2.0
TRANSFORMS = ("plain", "published")  # the names `hangnet train --input-transform` takes
PUBLISHED_SOURCE_HW = (240, 320)  # the published camera's images
PUBLISHED_INPUT_HW = (180, 240)  # what its networks see (generators.py)


def preprocess_depth(depth_mm: np.ndarray, max_range_m: float = MAX_RANGE_M) -> np.ndarray:
    """uint16 mm [..., H, W] -> float32 in [0, 1]: metres, missing or far -> 2 m, / 2.

    (Paper, 4.1.1: cropped at 2 m and normalised over 0-2 m.)
    """
    depth = depth_mm.astype(np.float32) / 1000.0
    depth = np.where((depth_mm == 0) | (depth > max_range_m), max_range_m, depth)
    return (depth / max_range_m).astype(np.float32)


@dataclass(frozen=True)
class InputTransform:
    """From a preprocessed image [..., H, W] in [0, 1] (`source_hw`) to a network's input
    (`input_hw`, values in `output_range`): an anti-aliased resize, then a linear map.

    The resize is separable: each output row and column is a triangle-filtered
    average of the source's, the filter widened by the downscale factor, as
    torch's bilinear interpolation with `antialias=True` (and PIL's) computes
    it. So it is two matrix products, `rows @ image @ cols.T`, which ONNX runs too.
    """

    source_hw: tuple[int, int]
    input_hw: tuple[int, int]
    output_range: tuple[float, float] = (0.0, 1.0)

    @staticmethod
    def plain(hw: tuple[int, int]) -> InputTransform:
        """Today's transform: the preprocessed image as it is."""
        return InputTransform(tuple(hw), tuple(hw))

    @staticmethod
    def named(name: str, source_hw: tuple[int, int]) -> InputTransform:
        """ "plain", or "published": 240 x 320 -> 180 x 240 with anti-aliasing, in [-1, 1]."""
        if name == "plain":
            return InputTransform.plain(source_hw)
        if name == "published":
            if tuple(source_hw) != PUBLISHED_SOURCE_HW:
                raise HangnetError(
                    f"--input-transform published resizes 240x320 images, and these are "
                    f"{source_hw[0]}x{source_hw[1]}: use --input-transform plain"
                )
            return InputTransform(PUBLISHED_SOURCE_HW, PUBLISHED_INPUT_HW, (-1.0, 1.0))
        raise HangnetError(f"unknown input transform {name!r}: use {' or '.join(TRANSFORMS)}")

    @property
    def is_identity(self) -> bool:
        return self.source_hw == self.input_hw and tuple(self.output_range) == (0.0, 1.0)

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows [h, H], cols [w, W]): the resize as `rows @ image @ cols.T`."""
        return resize_weights(self.source_hw[0], self.input_hw[0]), resize_weights(
            self.source_hw[1], self.input_hw[1]
        )

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """Preprocessed images [..., H, W] -> network inputs [..., h, w], float32."""
        if self.is_identity:
            return images
        rows, cols = self.matrices()
        out = rows @ images.astype(np.float32) @ cols.T
        low, high = self.output_range
        return (low + (high - low) * out).astype(np.float32)

    def meta(self) -> dict:
        """Its part of model.json's `preprocessing` (resize_hw None: no resize)."""
        resize = None if self.input_hw == self.source_hw else list(self.input_hw)
        return {"resize_hw": resize, "output_range": list(self.output_range)}

    @staticmethod
    def from_meta(preprocessing: dict, input_hw) -> InputTransform:
        """The transform a model.json names; files without one (older) are plain."""
        resize = preprocessing.get("resize_hw") or input_hw
        low, high = preprocessing.get("output_range") or (0.0, 1.0)
        return InputTransform(tuple(input_hw), tuple(resize), (float(low), float(high)))


@lru_cache(maxsize=16)  # each training batch asks again; read-only once made
def resize_weights(n_in: int, n_out: int) -> np.ndarray:
    """[n_out, n_in] weights of an anti-aliased linear resize along one axis.

    Output sample j sits at source coordinate c = (j + 0.5) * s - 0.5 with
    s = n_in / n_out. Source pixel i gets the triangle weight 1 - |i - c| / r
    with r = max(s, 1) (widened when downscaling, which is the anti-aliasing),
    and each row is normalised to sum to 1, so the edges reuse the nearest
    pixels' weights rather than reading outside the image.
    """
    scale = n_in / n_out
    support = max(scale, 1.0)
    centre = (np.arange(n_out) + 0.5) * scale
    i = np.arange(n_in) + 0.5  # source pixel centres
    weights = np.clip(1.0 - np.abs(i[None, :] - centre[:, None]) / support, 0.0, None)
    weights = (weights / weights.sum(1, keepdims=True)).astype(np.float32)
    weights.flags.writeable = False
    return weights
