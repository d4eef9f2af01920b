"""Depth input for prediction: files and arrays in, millimetres out.

The model only ever sees `preprocess_depth(depth_mm)`, the dataset's one
preprocessing. Metres are mapped onto millimetre semantics first, the way a
sensor would have written them: round to the nearest mm, and NaN, inf or
non-positive values (no return) become 0. The 2 m crop then happens in
`preprocess_depth`, exactly as for the training data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hangnet.data.preprocess import MAX_RANGE_M
from hangnet.errors import HangnetError

# Depth above this many "metres" is almost surely millimetres stored as float.
IMPLAUSIBLE_METRES = 100.0
# A model's image has a garment in view: at least this share of its pixels lie
# nearer than its empty scene (about 5 % in the paper's setup; 0.2 % is 150
# pixels of 320 x 240).
MIN_GARMENT_SHARE = 0.002
# Readings whose median lies under this many "mm" are metres (or cm) stored as integers.
MIN_PLAUSIBLE_MM = 100


def metres_to_mm(depth_m: np.ndarray, source: str = "depth") -> np.ndarray:
    """float metres -> uint16 millimetres (0 = no return)."""
    depth_m = np.asarray(depth_m)
    if not np.issubdtype(depth_m.dtype, np.floating):
        raise HangnetError(
            f"{source}: expected float metres, got {depth_m.dtype}; "
            "pass integer millimetres to predict_mm instead"
        )
    finite = np.isfinite(depth_m)
    if not finite.any():
        raise HangnetError(f"{source}: every depth value is NaN or infinite")
    deepest = float(depth_m[finite].max())
    if deepest > IMPLAUSIBLE_METRES:
        raise HangnetError(
            f"{source}: depth up to {deepest:.0f} m; this looks like millimetres stored as "
            "float: divide by 1000 or save as uint16"
        )
    valid = finite & (depth_m > 0)
    mm = np.where(valid, np.rint(np.where(valid, depth_m, 0) * 1000.0), 0)
    return np.clip(mm, 0, np.iinfo(np.uint16).max).astype(np.uint16)


def check_mm(depth_mm: np.ndarray, source: str = "depth") -> np.ndarray:
    """Integer millimetres, as uint16; floats are refused rather than guessed at."""
    depth_mm = np.asarray(depth_mm)
    if not np.issubdtype(depth_mm.dtype, np.integer):
        raise HangnetError(
            f"{source}: expected integer millimetres (uint16), got {depth_mm.dtype}; "
            "pass float metres to predict instead"
        )
    if depth_mm.size and (depth_mm.min() < 0 or depth_mm.max() > np.iinfo(np.uint16).max):
        raise HangnetError(f"{source}: millimetre values outside 0..65535")
    return depth_mm.astype(np.uint16)


def check_plausible(depth_mm: np.ndarray, scene_mm: np.ndarray, source: str = "depth") -> None:
    """Refuse images (uint16 [N, H, W], of the model's camera) that cannot be millimetres
    of a garment before the model's scene `scene_mm` [H, W]: no readings, another unit,
    or no garment in view. Each is named with what was found."""
    range_mm = MAX_RANGE_M * 1000
    for i, image in enumerate(depth_mm):
        name = source if len(depth_mm) == 1 else f"{source}[{i}]"
        readings = image[image > 0]
        if readings.size < MIN_GARMENT_SHARE * image.size:
            raise HangnetError(f"{name}: no depth readings ({readings.size} of {image.size} "
                               "pixels non-zero): is it a depth image?")  # fmt: skip
        median = float(np.median(readings))
        if median < MIN_PLAUSIBLE_MM:
            raise HangnetError(f"{name}: depth readings of {median:g} at the median: metres "
                               "stored as integers? give millimetres (metres x 1000)")  # fmt: skip
        if readings.min() > range_mm:
            raise HangnetError(
                f"{name}: no reading within the model's {MAX_RANGE_M:g} m range (nearest "
                f"{readings.min()}): not millimetres? (tenths of a mm: divide by 10)"
            )
        nearer = (image > 0) & (image <= range_mm) & ((scene_mm == 0) | (image < scene_mm - 20))
        if nearer.mean() < MIN_GARMENT_SHARE:
            raise HangnetError(f"{name}: no garment in view ({int(nearer.sum())} pixels nearer "
                               "than the model's empty scene)")  # fmt: skip


def as_batch(depth: np.ndarray, input_hw: tuple[int, int], source: str = "depth") -> np.ndarray:
    """[H, W] or [N, H, W] (or [N, 1, H, W]) -> [N, H, W], checked against the model's size."""
    if depth.ndim == 4 and depth.shape[1] == 1:
        depth = depth[:, 0]
    if depth.ndim == 2:
        depth = depth[None]
    if depth.ndim != 3:
        raise HangnetError(f"{source}: expected [H, W] or [N, H, W] depth, got shape {depth.shape}")
    if tuple(depth.shape[1:]) != tuple(input_hw):
        h, w = input_hw
        raise HangnetError(
            f"{source}: depth image is {depth.shape[1]}x{depth.shape[2]} (HxW), the model "
            f"expects {h}x{w}: from another camera? give its --intrinsics (docs/real-camera.md)"
        )
    return depth


def read_depth_file(path: str | Path) -> np.ndarray:
    """A depth file as uint16 millimetres [H, W] (or [N, H, W] for .npy).

    16-bit PNG: millimetres. .npy: float = metres, uint16 = millimetres.
    """
    path = Path(path)
    if not path.is_file():
        raise HangnetError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".png":
        return _read_png_mm(path)
    if suffix == ".npy":
        return _read_npy_mm(path)
    raise HangnetError(f"{path}: unsupported file type {suffix or '(none)'}; use .png or .npy")


def _read_png_mm(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            mode = img.mode
            array = np.asarray(img)
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise HangnetError(f"{path}: not a readable PNG ({exc})") from None
    if mode not in ("I;16", "I;16B", "I;16L", "I") or array.ndim != 2:
        raise HangnetError(
            f"{path}: a {mode} PNG; depth must be a single-channel 16-bit PNG in millimetres"
        )
    return check_mm(array.astype(np.int64), str(path))


def _read_npy_mm(path: Path) -> np.ndarray:
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        why = "it holds Python objects, not an array" if "pickle" in str(exc) else exc
        raise HangnetError(f"{path}: not a readable .npy file ({why})") from None
    if np.issubdtype(array.dtype, np.floating):
        return metres_to_mm(array, str(path))
    if array.dtype == np.uint16:
        return array
    raise HangnetError(f"{path}: dtype {array.dtype}; use float metres or uint16 millimetres")


def write_png_mm(path: str | Path, depth_mm: np.ndarray) -> Path:
    """Write uint16 millimetres as a 16-bit greyscale PNG (the format predict reads)."""
    from PIL import Image

    Image.fromarray(check_mm(depth_mm, str(path))).save(path)
    return Path(path)
