"""Static collision primitives: signed distances for the solver, ray casts for the camera.

Planes, capsules and boxes are enough to describe floors, bars, posts and
shelves. Their parameters are plain Python floats, so a compiled solver bakes
them into its kernels as constants.

Layout: points are component-first tensors [3, ...] (x, y and z stacked on the
first axis). The solver keeps its batch in the last axis, where it is
contiguous, and every expression here is elementwise over it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from hangnet.config.scene import Box, Capsule, Plane, SceneConfig


@dataclass(frozen=True)
class World:
    planes: tuple[Plane, ...]
    capsules: tuple[Capsule, ...]
    boxes: tuple[Box, ...]
    gravity: tuple[float, float, float]

    @property
    def empty(self) -> bool:
        return not (self.planes or self.capsules or self.boxes)

    @staticmethod
    def from_config(scene: SceneConfig) -> World:
        def unit(v):
            n = math.hypot(*v)
            return tuple(c / n for c in v)

        planes = tuple(
            p.model_copy(update={"normal": unit(p.normal)})
            for p in scene.primitives
            if isinstance(p, Plane)
        )
        boxes = tuple(p for p in scene.primitives if isinstance(p, Box))
        # Only vertices collide with boxes, so a thin box also collides as the
        # capsule inside it, whose contacts include the mesh's edges: else a
        # 2 cm bar could slip between two vertices 4 cm apart.
        guards = tuple(c for c in map(inscribed_capsule, boxes) if c is not None)
        return World(
            planes=planes,
            capsules=tuple(p for p in scene.primitives if isinstance(p, Capsule)) + guards,
            boxes=boxes,
            gravity=tuple(scene.gravity),
        )

    def bar(self) -> Capsule | None:
        """The hanger's bar: the highest horizontal capsule (None without one)."""
        bars = [c for c in self.capsules if abs(c.start[2] - c.end[2]) < 1e-9]
        return max(bars, key=lambda c: c.start[2], default=None)

    def top(self) -> float:
        """Height of the highest point of any capsule or box (-inf with none)."""
        tops = [max(c.start[2], c.end[2]) + c.radius for c in self.capsules]
        tops += [b.center[2] + math.hypot(*b.half_extents) for b in self.boxes]
        return max(tops, default=-math.inf)

    # --- signed distance ---------------------------------------------------

    def signed_distance(
        self, x: torch.Tensor, capsules: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Distance from points x [3, ...] to the nearest surface, and its normal.

        Negative inside a solid. Returns (sd [...], normal [3, ...]); with no
        primitives at all, sd is +inf. `capsules=False` leaves capsules out.
        """
        best_sd = torch.full_like(x[0], math.inf)
        best_n = torch.zeros_like(x)
        for sd, n in self.distances(x, capsules):
            closer = sd < best_sd
            best_sd = torch.where(closer, sd, best_sd)
            best_n = torch.where(closer, n, best_n)
        return best_sd, best_n

    def distances(self, x, capsules: bool = True):
        """(sd, normal) of x to each primitive in turn."""
        for p in self.planes:
            yield plane_distance(x, p)
        for c in self.capsules if capsules else ():
            yield capsule_distance(x, c.start, c.end, c.radius)
        for b in self.boxes:
            yield box_distance(x, b)

    # --- ray casting ---------------------------------------------------------

    def ray_cast(self, origin: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """Ray parameter t of the first hit for rays origin + t * dirs [N, 3]; inf on a miss."""
        t = torch.full(dirs.shape[:-1], math.inf, dtype=dirs.dtype)

        def vec(v):
            return torch.tensor(v, dtype=dirs.dtype)

        for p in self.planes:
            t = torch.minimum(t, _ray_plane(origin, dirs, vec(p.point), vec(p.normal)))
        for c in self.capsules:
            t = torch.minimum(t, _ray_capsule(origin, dirs, vec(c.start), vec(c.end), c.radius))
        for b in self.boxes:
            rot = _yaw(b.yaw_deg).to(dirs.dtype)
            t = torch.minimum(t, _ray_box(origin, dirs, vec(b.center), vec(b.half_extents), rot))
        return t


def inscribed_capsule(box: Box, min_aspect: float = 2.0) -> Capsule | None:
    """The longest capsule inside a bar-like box, along its longest side; None
    where that side is under `min_aspect` times the next one (a squat box).

    Its radius is the box's smallest half extent, and its ends stay a radius
    inside the box's ends, so it never reaches out of the box.
    """
    half = box.half_extents
    long = max(range(3), key=lambda k: half[k])
    across = [half[k] for k in range(3) if k != long]
    if half[long] < min_aspect * max(across):
        return None
    radius = min(across)
    local = [0.0, 0.0, 0.0]
    local[long] = half[long] - radius
    c, s = math.cos(math.radians(box.yaw_deg)), math.sin(math.radians(box.yaw_deg))
    axis = (c * local[0] - s * local[1], s * local[0] + c * local[1], local[2])
    start = tuple(m - a for m, a in zip(box.center, axis))
    end = tuple(m + a for m, a in zip(box.center, axis))
    return Capsule(start=start, end=end, radius=radius)


def _yaw(deg: float) -> torch.Tensor:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _dot(u, k):
    """Dot of component-first points u [3, ...] with a constant 3-vector k."""
    return u[0] * k[0] + u[1] * k[1] + u[2] * k[2]


def plane_distance(x, plane: Plane):
    p, n = plane.point, plane.normal
    sd = (x[0] - p[0]) * n[0] + (x[1] - p[1]) * n[1] + (x[2] - p[2]) * n[2]
    normal = torch.stack([torch.full_like(sd, c) for c in n])
    return sd, normal


def capsule_distance(x, start, end, radius):
    """sd and outward normal of points x [3, ...] to the capsule start-end."""
    ab = [e - s for s, e in zip(start, end)]
    ab2 = max(_dot(ab, ab), 1e-12)
    rel = torch.stack([x[k] - start[k] for k in range(3)])
    s = (_dot(rel, ab) / ab2).clamp(0.0, 1.0)
    d = torch.stack([rel[k] - s * ab[k] for k in range(3)])
    dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    return dist - radius, d / dist.clamp_min(1e-9)


def box_distance(x, box: Box):
    """sd and outward normal of points x [3, ...] to a box turned about +Z."""
    c, s = math.cos(math.radians(box.yaw_deg)), math.sin(math.radians(box.yaw_deg))
    dx, dy, dz = (x[k] - box.center[k] for k in range(3))
    local = torch.stack([c * dx + s * dy, -s * dx + c * dy, dz])
    half = torch.tensor(box.half_extents, dtype=x.dtype, device=x.device)
    q = local.abs() - half.reshape(3, *[1] * (x.dim() - 1))
    outside = q.clamp_min(0.0)
    out_dist = (outside * outside).sum(0).sqrt()
    sd = out_dist + q.max(dim=0).values.clamp_max(0.0)
    # Outside: push along the clamped offset. Inside: leave through the nearest face.
    nearest_face = torch.nn.functional.one_hot(q.argmax(dim=0), 3).movedim(-1, 0).to(x.dtype)
    n_local = torch.where(out_dist > 0, outside / out_dist.clamp_min(1e-12), nearest_face)
    n_local = n_local * torch.where(local < 0, -1.0, 1.0)
    normal = torch.stack(
        [c * n_local[0] - s * n_local[1], s * n_local[0] + c * n_local[1], n_local[2]]
    )
    return sd, normal


def _ray_plane(o, d, p, n):
    denom = d @ n
    t = ((p - o) @ n) / denom
    return torch.where((denom < 0) & (t > 0), t, math.inf)


def _ray_sphere(o, d, c, r):
    oc = o - c
    a = (d * d).sum(-1)
    b = d @ oc
    disc = b * b - a * ((oc @ oc) - r * r)
    t = (-b - disc.clamp_min(0).sqrt()) / a
    return torch.where((disc >= 0) & (t > 0), t, math.inf)


def _ray_capsule(o, d, a, b, r):
    """First hit with the finite cylinder a-b of radius r, or its end spheres."""
    axis = b - a
    length = axis.norm()
    u = axis / length
    oa = o - a
    dp = d - (d @ u)[..., None] * u  # ray direction across the axis
    op = oa - (oa @ u) * u
    qa = (dp * dp).sum(-1)
    qb = dp @ op
    disc = qb * qb - qa * ((op @ op) - r * r)
    t_cyl = (-qb - disc.clamp_min(0).sqrt()) / qa.clamp_min(1e-12)
    along = (oa @ u) + t_cyl * (d @ u)
    hit = (disc >= 0) & (t_cyl > 0) & (along >= 0) & (along <= length)
    t = torch.where(hit, t_cyl, math.inf)
    t = torch.minimum(t, _ray_sphere(o, d, a, r))
    return torch.minimum(t, _ray_sphere(o, d, b, r))


def _ray_box(o, d, c, h, rot):
    """Slab test in the box frame."""
    lo = (o - c) @ rot
    ld = d @ rot
    inv = 1.0 / torch.where(ld.abs() < 1e-12, torch.full_like(ld, 1e-12), ld)
    t1 = (-h - lo) * inv
    t2 = (h - lo) * inv
    t_near = torch.minimum(t1, t2).max(dim=-1).values
    t_far = torch.maximum(t1, t2).min(dim=-1).values
    return torch.where((t_near <= t_far) & (t_near > 0), t_near, math.inf)
