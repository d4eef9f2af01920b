"""PNG images for the pages: depth through gist_stern (paper, 4.2.2) and its colour bar.

The pixels come straight from the colormap's lookup table rather than from a
matplotlib figure: a depth image is ready in milliseconds, so the page never
waits on a plot.
"""

from __future__ import annotations

import io

import matplotlib
import matplotlib.image
import numpy as np

from hangnet.data.preprocess import MAX_RANGE_M, preprocess_depth

COLORMAP = "gist_stern"


def depth_rgb(depth_mm: np.ndarray) -> np.ndarray:
    """uint16 mm [H, W] -> uint8 RGB [H, W, 3]: the shared preprocessing, then gist_stern."""
    lut = matplotlib.colormaps[COLORMAP].resampled(256)(np.arange(256))[:, :3]
    levels = np.clip(np.rint(preprocess_depth(depth_mm) * 255), 0, 255).astype(np.intp)
    return (lut[levels] * 255).round().astype(np.uint8)


def png_bytes(rgb: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    matplotlib.image.imsave(buffer, rgb, format="png")
    return buffer.getvalue()


def depth_png(depth_mm: np.ndarray) -> bytes:
    return png_bytes(depth_rgb(depth_mm))


def colorbar_png(width: int = 256, height: int = 12) -> bytes:
    """A horizontal strip, 0 m on the left to MAX_RANGE_M on the right."""
    ramp = np.linspace(1, MAX_RANGE_M * 1000, width)  # 0 would mean 'no return'
    ramp = ramp.astype(np.uint16)
    return png_bytes(np.repeat(depth_rgb(ramp[None, :]), height, axis=0))
