"""The one depth preprocessing of docs/dataset.md (section 2), shared by every reader."""

from __future__ import annotations

import numpy as np

MAX_RANGE_M = 2.0


def preprocess_depth(depth_mm: np.ndarray, max_range_m: float = MAX_RANGE_M) -> np.ndarray:
    """uint16 mm [..., H, W] -> float32 in [0, 1]: metres, missing or far -> 2 m, / 2.

    (Paper, 4.1.1: cropped at 2 m and normalised over 0-2 m.)
    """
    depth = depth_mm.astype(np.float32) / 1000.0
    depth = np.where((depth_mm == 0) | (depth > max_range_m), max_range_m, depth)
    return (depth / max_range_m).astype(np.float32)
