"""The static scene's depth as a Numba kernel: `World.ray_cast` for one camera pose per trial.

The nominal camera casts its rays once per dataset, with torch (`World.ray_cast`).
A dataset with camera pose randomisation needs the scene's depth from every
trial's own pose, and torch's version spends most of its 0.2 s per image in
temporaries. This kernel runs the same tests (planes, capsules as a cylinder
and two spheres, boxes as slabs) in float64, and skips a primitive for every
ray that misses its bounding sphere. It has a file, and a Numba cache entry,
of its own, as sim/raster.py does.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from hangnet.sim.world import World, _yaw


def scene_arrays(world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The world's primitives as float64 rows: planes [P, 6] (point, unit normal),
    capsules [C, 7] (start, end, radius) and boxes [B, 16] (centre, half extents,
    the box-to-world rotation row by row, bounding radius). The one packing of a
    world: the fused solver's `Scene` (sim/fused.py) is these rows in float32."""
    planes = np.array([(*p.point, *p.normal) for p in world.planes], np.float64).reshape(-1, 6)
    capsules = np.array([(*c.start, *c.end, c.radius) for c in world.capsules], np.float64).reshape(
        -1, 7
    )
    boxes = np.array(
        [
            (*b.center, *b.half_extents, *_yaw(b.yaw_deg).numpy().ravel(),
             math.hypot(*b.half_extents))
            for b in world.boxes
        ],
        np.float64,
    ).reshape(-1, 16)  # fmt: skip
    return planes, capsules, boxes


@numba.njit(cache=True, nogil=True)
def _sphere_t(ox, oy, oz, dx, dy, dz, cx, cy, cz, r):
    """The first positive hit of the ray with a sphere, inf if none."""
    px, py, pz = ox - cx, oy - cy, oz - cz
    a = dx * dx + dy * dy + dz * dz
    b = dx * px + dy * py + dz * pz
    disc = b * b - a * (px * px + py * py + pz * pz - r * r)
    if disc < 0:
        return np.inf
    t = (-b - math.sqrt(disc)) / a
    return t if t > 0 else np.inf


@numba.njit(cache=True, nogil=True)
def _misses_sphere(ox, oy, oz, dx, dy, dz, cx, cy, cz, r):
    """Whether the ray's line stays farther than r from the point: a cheap cull."""
    px, py, pz = cx - ox, cy - oy, cz - oz
    a = dx * dx + dy * dy + dz * dz
    s = (px * dx + py * dy + pz * dz) / a
    qx, qy, qz = px - s * dx, py - s * dy, pz - s * dz
    return qx * qx + qy * qy + qz * qz > r * r * 1.0001 + 1e-12


@numba.njit(cache=True, nogil=True)
def _capsule_t(ox, oy, oz, dx, dy, dz, cap):
    ax, ay, az, bx, by, bz, r = cap[0], cap[1], cap[2], cap[3], cap[4], cap[5], cap[6]
    ux, uy, uz = bx - ax, by - ay, bz - az
    length = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / length, uy / length, uz / length
    if _misses_sphere(ox, oy, oz, dx, dy, dz, (ax + bx) / 2, (ay + by) / 2, (az + bz) / 2,
                      length / 2 + r):  # fmt: skip
        return np.inf
    pax, pay, paz = ox - ax, oy - ay, oz - az
    d_u = dx * ux + dy * uy + dz * uz
    o_u = pax * ux + pay * uy + paz * uz
    qx, qy, qz = dx - d_u * ux, dy - d_u * uy, dz - d_u * uz  # across the axis
    wx, wy, wz = pax - o_u * ux, pay - o_u * uy, paz - o_u * uz
    qa = qx * qx + qy * qy + qz * qz
    qb = qx * wx + qy * wy + qz * wz
    disc = qb * qb - qa * (wx * wx + wy * wy + wz * wz - r * r)
    t = np.inf
    if disc >= 0:
        t_cyl = (-qb - math.sqrt(disc)) / max(qa, 1e-12)
        along = o_u + t_cyl * d_u
        if t_cyl > 0 and 0 <= along <= length:
            t = t_cyl
    t = min(t, _sphere_t(ox, oy, oz, dx, dy, dz, ax, ay, az, r))
    return min(t, _sphere_t(ox, oy, oz, dx, dy, dz, bx, by, bz, r))


@numba.njit(cache=True, nogil=True)
def _box_t(ox, oy, oz, dx, dy, dz, box):
    if _misses_sphere(ox, oy, oz, dx, dy, dz, box[0], box[1], box[2], box[15]):
        return np.inf
    rel = (ox - box[0], oy - box[1], oz - box[2])
    t_near, t_far = -np.inf, np.inf
    for k in range(3):  # the ray in the box's frame: (world vector) @ rotation
        lo = rel[0] * box[6 + k] + rel[1] * box[9 + k] + rel[2] * box[12 + k]
        ld = dx * box[6 + k] + dy * box[9 + k] + dz * box[12 + k]
        inv = 1.0 / (ld if abs(ld) >= 1e-12 else 1e-12)
        t1, t2 = (-box[3 + k] - lo) * inv, (box[3 + k] - lo) * inv
        t_near, t_far = max(t_near, min(t1, t2)), min(t_far, max(t1, t2))
    return t_near if t_near <= t_far and t_near > 0 else np.inf


def corner_rects(camera, corners: np.ndarray) -> np.ndarray:
    """Pixel rectangles [K, 4] (first row, last row, first column, last column) that
    hold every pixel whose ray can meet a convex solid inside the corners [K, 8, 3]
    (a pixel wide on each side); the whole image where a corner is not in front.

    A pinhole keeps straight lines straight in front of it, so the solid's image
    lies within its corners' images.
    """
    pose = camera.world_from_camera
    local = (corners - pose[:3, 3]) @ pose[:3, :3]  # [K, 8, 3], camera axes
    rects = np.tile(np.array([0, camera.height - 1, 0, camera.width - 1]), (len(corners), 1))
    for k, points in enumerate(local):
        if points[:, 2].min() <= 1e-3:
            continue
        u = camera.fx * points[:, 0] / points[:, 2] + camera.cx
        v = camera.fy * points[:, 1] / points[:, 2] + camera.cy
        rects[k] = (math.floor(v.min()) - 1, math.ceil(v.max()) + 1,
                    math.floor(u.min()) - 1, math.ceil(u.max()) + 1)  # fmt: skip
    return np.clip(rects, 0, [camera.height - 1] * 2 + [camera.width - 1] * 2).astype(np.int64)


def _cube(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 8 corners [8, 3] of the axis-aligned box lo-hi."""
    return np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                     for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # fmt: skip


def scene_depth(camera, arrays) -> np.ndarray:
    """The depth [H, W] float64 of the static scene, from `scene_arrays`'s primitives."""
    planes, capsules, boxes = arrays
    pose = camera.world_from_camera
    capsule_corners = np.array([
        _cube(np.minimum(c[0:3], c[3:6]) - c[6], np.maximum(c[0:3], c[3:6]) + c[6])
        for c in capsules]).reshape(-1, 8, 3)  # fmt: skip
    box_corners = np.array([
        b[0:3] + (_cube(-b[3:6], b[3:6]) @ b[6:15].reshape(3, 3).T) for b in boxes
    ]).reshape(-1, 8, 3)  # fmt: skip
    intrinsics = np.array([camera.fx, camera.fy, camera.cx, camera.cy])
    return cast(pose[:3, 3].copy(), pose[:3, :3].copy(), intrinsics, camera.height, camera.width,
                planes, capsules, boxes, corner_rects(camera, capsule_corners),
                corner_rects(camera, box_corners))  # fmt: skip


@numba.njit(cache=True, nogil=True)
def cast(origin, rotation, intrinsics, height, width, planes, capsules, boxes, capsule_rects,
         box_rects):  # fmt: skip
    """Ray parameter t [H, W] of the first hit of each pixel centre's ray, origin + t *
    rotation @ ((u - cx) / fx, (v - cy) / fy, 1): its depth; inf on a miss. Each
    capsule and box is tested within its rectangle only."""
    ox, oy, oz = origin[0], origin[1], origin[2]
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    rays = np.empty((height, width, 3))
    for i in range(height):
        for j in range(width):
            a, b = (j + 0.5 - cx) / fx, (i + 0.5 - cy) / fy
            for k in range(3):
                rays[i, j, k] = a * rotation[k, 0] + b * rotation[k, 1] + rotation[k, 2]
    out = np.full((height, width), np.inf)
    for p in range(planes.shape[0]):
        nx, ny, nz = planes[p, 3], planes[p, 4], planes[p, 5]
        gap = (planes[p, 0] - ox) * nx + (planes[p, 1] - oy) * ny + (planes[p, 2] - oz) * nz
        for i in range(height):
            for j in range(width):
                denom = rays[i, j, 0] * nx + rays[i, j, 1] * ny + rays[i, j, 2] * nz
                if denom < 0 and gap / denom > 0:
                    out[i, j] = min(out[i, j], gap / denom)
    for c in range(capsules.shape[0]):
        for i in range(capsule_rects[c, 0], capsule_rects[c, 1] + 1):
            for j in range(capsule_rects[c, 2], capsule_rects[c, 3] + 1):
                t = _capsule_t(ox, oy, oz, rays[i, j, 0], rays[i, j, 1], rays[i, j, 2], capsules[c])
                out[i, j] = min(out[i, j], t)
    for b in range(boxes.shape[0]):
        for i in range(box_rects[b, 0], box_rects[b, 1] + 1):
            for j in range(box_rects[b, 2], box_rects[b, 3] + 1):
                t = _box_t(ox, oy, oz, rays[i, j, 0], rays[i, j, 1], rays[i, j, 2], boxes[b])
                out[i, j] = min(out[i, j], t)
    return out
