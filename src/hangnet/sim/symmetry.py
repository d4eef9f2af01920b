"""Mirror symmetries of a setup: which reflected trials are trials of the same setup.

Reflecting the world in the plane x = 0 (sx = -1) or y = 0 (sy = -1) maps a
trial onto another trial with the same outcome when the reflection maps the
scene onto itself and the garment onto itself, as a permutation of its
vertices: the physics has no handedness. The paper's hanger is symmetric
under both reflections and the towel under both, so a towel held by vertex
v at (x, y, z) behaves as the one held by its mirror vertex at (-x, y, z).

Two uses:
- the state model reads a trial in a canonical form (`canonical`), so that
  the four mirror images of a trial are one input;
- an image model may train on mirrored images where the reflection also maps
  the camera onto itself with its image flipped left to right
  (`image_mirror`): the paper-text camera, in the plane y = 0, sees a trial
  reflected in y = 0 as its image flipped.
"""

from __future__ import annotations

import numpy as np

from hangnet.config import Config
from hangnet.config.scene import Box, Capsule, Plane, SceneConfig

MIRRORS = ((1, 1), (-1, 1), (1, -1), (-1, -1))  # (sx, sy); identity first
TOLERANCE = 1e-9


def _reflect(p, sx: int, sy: int) -> tuple:
    return (sx * p[0], sy * p[1], p[2])


def _close(a, b) -> bool:
    return bool(np.allclose(np.asarray(a, float), np.asarray(b, float), atol=TOLERANCE))


def _same_primitive(a, b) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, Capsule):
        ends = _close(a.start, b.start) and _close(a.end, b.end)
        swapped = _close(a.start, b.end) and _close(a.end, b.start)
        return (ends or swapped) and _close(a.radius, b.radius)
    if isinstance(a, Box):
        return (_close(a.center, b.center) and _close(a.half_extents, b.half_extents)
                and _close(np.cos(np.radians(2 * (a.yaw_deg - b.yaw_deg))), 1.0))  # fmt: skip
    n_a, n_b = np.asarray(a.normal, float), np.asarray(b.normal, float)
    n_a, n_b = n_a / np.linalg.norm(n_a), n_b / np.linalg.norm(n_b)
    offset = np.asarray(b.point, float) - np.asarray(a.point, float)
    return _close(n_a, n_b) and abs(float(offset @ n_a)) < TOLERANCE


def _mirrored(p, sx: int, sy: int):
    if isinstance(p, Capsule):
        return p.model_copy(update={"start": _reflect(p.start, sx, sy),
                                    "end": _reflect(p.end, sx, sy)})  # fmt: skip
    if isinstance(p, Box):
        # One reflection turns a box's yaw a into -a (a box is the same turned
        # by 180 degrees); the half turn keeps it.
        yaw = p.yaw_deg if sx * sy > 0 else -p.yaw_deg
        return p.model_copy(update={"center": _reflect(p.center, sx, sy), "yaw_deg": yaw})
    assert isinstance(p, Plane)
    return p.model_copy(update={"point": _reflect(p.point, sx, sy),
                                "normal": _reflect(p.normal, sx, sy)})  # fmt: skip


def scene_mirrors(scene: SceneConfig) -> list[tuple[int, int]]:
    """The reflections (sx, sy) that map every primitive and gravity onto the scene's."""
    found = []
    for sx, sy in MIRRORS:
        if not _close(_reflect(scene.gravity, sx, sy), scene.gravity):
            continue
        images = [_mirrored(p, sx, sy) for p in scene.primitives]
        if all(any(_same_primitive(m, q) for q in scene.primitives) for m in images):
            found.append((sx, sy))
    return found


def garment_mirrors(garment) -> dict[tuple[int, int], np.ndarray]:
    """(sx, sy) -> the vertex permutation of each reflection that keeps the garment."""
    if garment.symmetries is None:
        return {(1, 1): np.arange(garment.n_vertices)}
    perms, isos = (t.cpu().numpy() for t in garment.symmetries)
    found = {}
    for perm, iso in zip(perms, isos):
        for sx, sy in MIRRORS:
            if np.allclose(iso, np.diag([sx, sy]), atol=1e-5):
                found.setdefault((sx, sy), perm.astype(np.int64))
    return found


def trial_mirrors(cfg: Config, garment) -> dict[tuple[int, int], np.ndarray]:
    """The reflections that map trials of this setup onto trials of it, with their
    vertex permutations. Always holds the identity."""
    kept = garment_mirrors(garment)
    return {m: kept[m] for m in scene_mirrors(cfg.scene) if m in kept}


def canonical(vertex: np.ndarray, xyz: np.ndarray, mirrors: dict) -> tuple[np.ndarray, np.ndarray]:
    """Each trial (pin vertex [N], pin location [N, 3]) as its canonical mirror image.

    Of a trial's images, the canonical one has the smallest vertex index, and
    among those (a vertex on a mirror line) non-negative coordinates.
    """
    vertex, xyz = np.asarray(vertex, np.int64), np.asarray(xyz, np.float64)
    best_v, best_xyz = vertex.copy(), xyz.copy()
    for (sx, sy), perm in mirrors.items():
        v, p = perm[vertex], xyz * np.array([sx, sy, 1.0])
        better = (v < best_v) | ((v == best_v) & (_sign_rank(p) < _sign_rank(best_xyz)))
        best_v, best_xyz = np.where(better, v, best_v), np.where(better[:, None], p, best_xyz)
    return best_v, best_xyz


def _sign_rank(xyz: np.ndarray) -> np.ndarray:
    return 2 * (xyz[:, 0] < 0) + (xyz[:, 1] < 0)


def image_mirror(cfg: Config, garment) -> bool:
    """Whether a trial's image flipped left to right is the image of its mirror trial.

    True where the reflection y -> -y of the setup (`trial_mirrors`) maps the
    camera onto itself with its image's x axis reversed: the camera sits on
    the plane y = 0, looks along it, and its principal point is the image
    centre. Only that reflection counts, because the mirror trial's
    trajectory is read back with Y negated (training targets, HANGres's
    averaging); a camera on the plane x = 0 would need X negated instead.
    """
    from hangnet.sim.camera import Camera

    camera = Camera.from_config(cfg.camera)
    if not np.isclose(camera.cx, camera.width / 2):
        return False
    pose = camera.world_from_camera
    right, down, forward, eye = pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3]
    if (1, -1) not in trial_mirrors(cfg, garment):
        return False
    flip = np.array([1.0, -1.0, 1.0])
    kept = all(np.allclose(a * flip, a) for a in (eye, forward, down))
    return bool(kept and np.allclose(right * flip, -right))
