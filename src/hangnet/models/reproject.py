"""A real camera's depth image, remapped to the camera a model was trained with.

A sensor placed where the training camera was (the same pose: docs/sensors.md
says how to place it) still has its own resolution and intrinsics. Each of
its pixels (u, v) with depth z is a point z K_s^-1 (u + 0.5, v + 0.5, 1) in
the camera's frame; projected through the training camera's K_t it lands at
pixel floor(K_t p / z). Where several land on one pixel the nearest wins (a
z-buffer), and a training pixel that none lands on is left without a return
(0), as a sensor's hole. Depth is distance along the optical axis, so it is
unchanged by the remapping.

An intrinsics file is JSON with fx, fy, cx and cy in pixels, in OpenCV's
convention (the top-left pixel's centre at (0, 0), as ROS camera_info and
most SDKs give them), and optionally width and height to check the image
against. hangnet's cameras put pixel centres at half numbers (the top-left
one at (0.5, 0.5)), so `read_intrinsics` moves the principal point by half a
pixel.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hangnet.errors import HangnetError

INTRINSICS = ("fx", "fy", "cx", "cy")


def read_intrinsics(path: str | Path) -> dict:
    """fx, fy, cx, cy (and width, height where given) from an OpenCV-convention JSON
    file, in hangnet's convention; one-line errors."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise HangnetError(f"{path}: no such intrinsics file") from None
    except (OSError, ValueError) as exc:
        raise HangnetError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(data, dict):
        raise HangnetError(f"{path}: intrinsics must be a JSON object with fx, fy, cx, cy")
    missing = [k for k in INTRINSICS if k not in data]
    if missing:
        raise HangnetError(f"{path}: intrinsics lack {', '.join(missing)} (pixels)")
    out = {}
    for key in (*INTRINSICS, "width", "height"):
        if key in data:
            value = data[key]
            if not isinstance(value, int | float) or isinstance(value, bool) or value != value:
                raise HangnetError(f"{path}: {key} must be a number (got {value!r})")
            out[key] = float(value)
    if out["fx"] <= 0 or out["fy"] <= 0:
        raise HangnetError(f"{path}: fx and fy must be positive")
    # OpenCV's pixel centres are whole numbers, hangnet's half numbers.
    return {**out, "cx": out["cx"] + 0.5, "cy": out["cy"] + 0.5}


def reproject(depth_mm: np.ndarray, source: dict, target: dict) -> np.ndarray:
    """uint16 mm [H_s, W_s] seen with intrinsics `source` -> [H_t, W_t] with `target`.

    Both dicts hold fx, fy, cx, cy in hangnet's convention (a pixel's centre at
    (u + 0.5, v + 0.5)); `target` also holds width and height. [N, H, W]
    remaps each image.
    """
    if depth_mm.ndim == 3:
        return np.stack([reproject(image, source, target) for image in depth_mm])
    h, w = depth_mm.shape
    if "width" in source and (source["width"], source["height"]) != (w, h):
        raise HangnetError(
            f"the depth image is {w}x{h}, its intrinsics say "
            f"{source['width']:.0f}x{source['height']:.0f}"
        )
    v, u = np.nonzero(depth_mm)
    z = depth_mm[v, u].astype(np.float64)
    x = (u + 0.5 - source["cx"]) / source["fx"]  # the ray's slope, X / Z
    y = (v + 0.5 - source["cy"]) / source["fy"]
    ut = np.floor(x * target["fx"] + target["cx"]).astype(np.int64)
    vt = np.floor(y * target["fy"] + target["cy"]).astype(np.int64)
    wt, ht = int(target["width"]), int(target["height"])
    inside = (ut >= 0) & (ut < wt) & (vt >= 0) & (vt < ht)
    out = np.full(ht * wt, np.inf)
    np.minimum.at(out, vt[inside] * wt + ut[inside], z[inside])  # the nearest wins
    return np.where(np.isfinite(out), out, 0).reshape(ht, wt).astype(np.uint16)


def model_intrinsics(model) -> dict:
    """The intrinsics of the camera a model's training images came from."""
    from hangnet.config import Config
    from hangnet.sim.camera import Camera

    config = model.meta.get("dataset", {}).get("config")
    if config is None:
        raise HangnetError(f"{model.directory}: model.json names no training camera")
    cam = Camera.from_config(Config.model_validate(config).camera)
    return {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "width": cam.width, "height": cam.height}  # fmt: skip
