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

import hashlib
import json
from pathlib import Path

import numpy as np

from hangnet.errors import HangnetError

INTRINSICS = ("fx", "fy", "cx", "cy")


def read_intrinsics(path: str | Path) -> dict:
    """fx, fy, cx, cy (and width, height where given) from an OpenCV-convention JSON
    file, in hangnet's convention; one-line errors."""
    path = Path(path)
    data = _read_json(path, "intrinsics")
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


def _read_json(path: Path, what: str):
    """A JSON file's content; a missing or unreadable one is a one-line error."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise HangnetError(f"{path}: no such {what} file") from None
    except (OSError, ValueError) as exc:
        raise HangnetError(f"{path}: not a readable JSON file ({exc})") from None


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
    from hangnet.sim.camera import Camera

    cam = Camera.from_config(training_config(model).camera)
    return {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "width": cam.width, "height": cam.height}  # fmt: skip


# --- a camera off its pose ------------------------------------------------------

# Neighbouring pixels whose depths differ by more than this are taken to lie on
# two surfaces (a fold's edge against the floor behind), not one, and are not
# joined: at 1.5 m one pixel of the paper camera spans 4 mm.
SURFACE_JUMP_M = 0.02


def align_view(depth_mm: np.ndarray, source, target, source_scene: np.ndarray,
               target_scene: np.ndarray, margin_m: float = 0.003) -> np.ndarray:  # fmt: skip
    """The garment in a depth image from camera `source`, as camera `target` sees it
    in front of the static scene: uint16 mm [H_t, W_t].

    `source` and `target` are `sim.camera.Camera`s (intrinsics and pose in the
    hanger's frame); `source_scene` and `target_scene` [H, W] are the static
    scene's depth from each, metres (inf where there is none). A pixel is the
    garment's where it is nearer than the source's scene by more than
    `margin_m`. Each 2 x 2 block of garment pixels is two triangles through the
    pixels' 3D points, unless they span a depth jump (`SURFACE_JUMP_M`), and the
    target camera rasterises them over its own scene: a surface, so turning the
    view leaves no cracks between pixels. What the source could not see
    (behind the bar from where it stood) is the scene's in the result.
    """
    import torch

    z = depth_mm.astype(np.float64) / 1000.0
    garment = (depth_mm > 0) & (z < np.asarray(source_scene, np.float64) - margin_m)
    points = torch.from_numpy(_world_points(z, source)[garment.ravel()][None].astype(np.float32))
    triangles = torch.from_numpy(_pixel_triangles(z, garment))
    depth = target.garment_depth(points, triangles)[0].numpy().astype(np.float64)
    _splat(depth, points[0], target)
    _fill_cracks(depth)
    return target.to_mm(torch.from_numpy(np.minimum(depth, np.asarray(target_scene))))


# The widest gap between two parts of the garment, in pixels, taken for cloth
# that the source camera could not see rather than for a real gap.
CRACK_PX = 3


def _fill_cracks(depth: np.ndarray) -> None:
    """Runs of at most CRACK_PX empty pixels between garment pixels, along a row or
    a column, take the farther side's depth. They are cloth that the source saw
    edge-on or not at all (behind a fold's edge): what is uncovered there is the
    layer behind, as in depth-image rendering's hole filling."""
    empty = ~np.isfinite(depth)
    fill = np.full(depth.shape, np.inf)
    for axis in (0, 1):
        before, gap_before = _nearest_within(depth, axis, +1)
        after, gap_after = _nearest_within(depth, axis, -1)
        crack = empty & (gap_before + gap_after - 1 <= CRACK_PX)
        fill[crack] = np.minimum(fill[crack], np.maximum(before, after)[crack])
    depth[np.isfinite(fill)] = fill[np.isfinite(fill)]


def _nearest_within(depth: np.ndarray, axis: int, step: int):
    """Each pixel's nearest finite depth within CRACK_PX pixels on one side along
    `axis` (+1: from lower indices) and its distance in pixels; (inf, a distance
    beyond CRACK_PX) where there is none."""
    value = np.full(depth.shape, np.inf)
    distance = np.full(depth.shape, 2 * CRACK_PX + 1)
    for shift in range(CRACK_PX, 0, -1):  # the nearest pixel last, so it wins
        moved = np.roll(depth, step * shift, axis)
        edge = [slice(None)] * 2
        edge[axis] = slice(0, shift) if step > 0 else slice(-shift, None)
        moved[tuple(edge)] = np.inf  # nothing wraps around the image's border
        found = np.isfinite(moved)
        value, distance = np.where(found, moved, value), np.where(found, shift, distance)
    return value, distance


def _splat(depth: np.ndarray, points, camera) -> None:
    """Each point into the pixel it falls in, the nearest where several do, in the
    pixels the surface left empty: the half pixel along the garment's outline
    that triangles between pixel centres do not reach. (Not elsewhere: a point
    off its pixel's centre would bring a sloped surface nearer by its slope.)"""
    if len(points) == 0:
        return
    u, v, z = (t[0].double().numpy() for t in camera.project(points[None]))
    col, row = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    h, w = depth.shape
    inside = (z > 1e-3) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    pixel, z = row[inside] * w + col[inside], z[inside]
    flat = depth.reshape(-1)
    empty = ~np.isfinite(flat[pixel])
    nearest = np.full(h * w, np.inf)
    np.minimum.at(nearest, pixel[empty], z[empty])
    filled = np.isfinite(nearest)
    flat[filled] = nearest[filled]


def _world_points(z: np.ndarray, camera) -> np.ndarray:
    """Each pixel centre's point at depth z [H, W] (along the optical axis), world
    frame: [H * W, 3] float64."""
    h, w = z.shape
    v, u = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    local = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], -1)
    pose = camera.world_from_camera
    return local.reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3]


def _pixel_triangles(z: np.ndarray, garment: np.ndarray) -> np.ndarray:
    """Triangles [F, 3] over 2 x 2 blocks of garment pixels, two per block split
    along one diagonal, as indices into the garment pixels in row order; a
    triangle whose corners span more than SURFACE_JUMP_M of depth is left out."""
    h, w = z.shape
    flat_z, flat_g = z.ravel(), garment.ravel()
    number = np.cumsum(flat_g) - 1  # each garment pixel's place among them
    pixel = np.arange(h * w).reshape(h, w)
    a, b, c, d = pixel[:-1, :-1], pixel[:-1, 1:], pixel[1:, :-1], pixel[1:, 1:]  # TL TR BL BR
    out = []
    for tri in ((a, b, c), (b, d, c)):
        corners = np.stack([t.ravel() for t in tri], 1)
        depths = flat_z[corners]
        keep = flat_g[corners].all(1) & (depths.max(1) - depths.min(1) <= SURFACE_JUMP_M)
        out.append(number[corners[keep]])
    return np.concatenate(out).astype(np.int64)


class ViewAligner:
    """Images from a dataset's moved cameras, each aligned to its calibrated camera
    (`align_view`) with the pose it was taken from.

    `config` is the dataset's config (its scene and calibrated camera); `poses`
    [N, 4, 4] each sample's camera pose (`Dataset.camera_poses`); `margin_m`
    how far in front of the scene a garment pixel must be (the sensor's noise).
    Aligned images are kept, up to `keep_bytes`, by sample and by the image's
    content: models scored one after another on the same split (`hangnet
    robustness`, `evaluate`) align each image once, and a new noise draw is a
    new image. Once full it keeps what it has: each model reads the split in
    the same order, so forgetting the oldest would forget the next one wanted.
    """

    def __init__(self, config: dict, poses: np.ndarray, margin_m: float = 0.003,
                 keep_bytes: int = 1 << 30):  # fmt: skip
        from hangnet.config import config_from_dict

        self.camera, self.scene_arrays = calibrated_view(config_from_dict(config))
        self.scene = self.camera.scene_depth_kernel(self.scene_arrays).numpy()
        self.poses, self.margin_m = np.asarray(poses, np.float64), margin_m
        self.keep_bytes = keep_bytes
        self._kept: dict[tuple[int, bytes], np.ndarray] = {}
        self._kept_bytes = 0

    def __call__(self, depth_mm: np.ndarray, samples: np.ndarray) -> np.ndarray:
        """uint16 mm [n, H, W] of dataset samples `samples` [n] -> aligned [n, H, W]."""
        out = np.empty_like(depth_mm)
        for k, (image, sample) in enumerate(zip(depth_mm, samples)):
            pose = self.poses[sample]
            if np.allclose(pose, self.camera.world_from_camera, rtol=0, atol=1e-6):
                out[k] = image  # taken from the calibrated pose (float32 in the dataset)
                continue
            key = (int(sample), hashlib.blake2b(image.tobytes(), digest_size=16).digest())
            if key in self._kept:
                out[k] = self._kept[key]
                continue
            out[k] = self._align(image, pose)
            if self._kept_bytes + out[k].nbytes <= self.keep_bytes:
                self._kept[key] = out[k].copy()
                self._kept_bytes += out[k].nbytes
        return out

    def _align(self, image: np.ndarray, pose: np.ndarray) -> np.ndarray:
        from dataclasses import replace

        source = replace(self.camera, world_from_camera=pose)
        scene = source.scene_depth_kernel(self.scene_arrays).numpy()
        return align_view(image, source, self.camera, scene, self.scene, self.margin_m)


def read_camera_pose(path: str | Path) -> np.ndarray:
    """A camera's pose in the hanger's frame [4, 4] (world from camera; camera axes
    x right, y down, z forward, as a dataset's `camera_pose`) from a JSON file
    {"world_from_camera": [[...], [...], [...], [0, 0, 0, 1]]}, in metres; one-line errors."""
    path = Path(path)
    data = _read_json(path, "camera pose")
    rows = data.get("world_from_camera") if isinstance(data, dict) else None
    try:
        pose = np.array(rows, dtype=np.float64)
    except (TypeError, ValueError):
        pose = np.zeros(0)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise HangnetError(f"{path}: world_from_camera must be a 4 x 4 matrix of numbers")
    rotation = pose[:3, :3]
    if (
        not np.allclose(pose[3], [0, 0, 0, 1])
        or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-3)
        or np.linalg.det(rotation) < 0
    ):
        raise HangnetError(
            f"{path}: world_from_camera must be a rigid motion (a rotation and a "
            "translation, last row 0 0 0 1)"
        )
    return pose


def align_to_model(depth_mm: np.ndarray, model, pose: np.ndarray, intrinsics=None,
                   background_mm: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """A depth image (uint16 mm, [H, W] or [N, H, W]) from a camera at `pose` [4, 4] in the hanger's
    frame, with `intrinsics` (fx, fy, cx, cy; default the model's camera's), as
    the camera that the model's training images came from would have taken it.

    The static scene is the model's training scene; the garment is what lies
    nearer than it by the model's own garment margin (3 mm for exact renders),
    or nearer than `background_mm` [H, W], that camera's own picture of the
    scene without the garment (models/background.py), where it is given.
    """
    from dataclasses import replace

    from hangnet.sim import raycast

    images = depth_mm if depth_mm.ndim == 3 else depth_mm[None]
    target, arrays = calibrated_view(training_config(model))
    target_scene = raycast.scene_depth(target, arrays)
    h, w = images.shape[1:]
    k = intrinsics or {"fx": target.fx, "fy": target.fy, "cx": target.cx, "cy": target.cy}
    if "width" in k and (k["width"], k["height"]) != (w, h):
        raise HangnetError(f"the depth image is {w}x{h}, its intrinsics say "
                           f"{k['width']:.0f}x{k['height']:.0f}")  # fmt: skip
    source = replace(target, width=w, height=h, fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"],
                     world_from_camera=np.asarray(pose, np.float64))  # fmt: skip
    source_scene = raycast.scene_depth(source, arrays)  # one pose for every image
    margin_m = float(getattr(model.net, "garment_mm", 3.0)) / 1000
    if background_mm is not None:
        from hangnet.data.scene import check_background

        check_background(images, background_mm, 1000 * margin_m)
        source_scene = np.where(background_mm == 0, np.inf, background_mm / 1000.0)
    aligned = np.stack([align_view(image, source, target, source_scene, target_scene, margin_m)
                        for image in images])  # fmt: skip
    return aligned if depth_mm.ndim == 3 else aligned[0]


def training_config(model):
    """The config of the dataset a model was trained on (its camera and scene)."""
    from hangnet.config import Config

    config = model.meta.get("dataset", {}).get("config")
    if config is None:
        raise HangnetError(f"{model.directory}: model.json names no training camera")
    return Config.model_validate(config)


def calibrated_view(cfg):
    """A config's camera (`sim.camera.Camera`) and its scene's primitives for the
    ray caster (`raycast.scene_arrays`)."""
    from hangnet.sim import raycast
    from hangnet.sim.camera import Camera
    from hangnet.sim.world import World

    return Camera.from_config(cfg.camera), raycast.scene_arrays(World.from_config(cfg.scene))
