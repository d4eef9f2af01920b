"""Rest shapes: how the garment hangs, static, from each pin vertex; and its lowering.

A garment hanging freely from a vertex has the same static shape wherever it
is, so that shape is computed once per pin vertex, in empty space, and cached
on disk (`rest_cache_path`). A trial's garment arrives in its rest shape,
turned by its yaw and hung at its pin. If it would touch nothing on its way
down (`first_contact_lift`), it arrives already static; otherwise the trial
lowers it from a whole number of frames above its first contact
(`lowering_frames`) and simulates it until static (sim/trial.py).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
import torch

from hangnet.config import Config
from hangnet.config.scene import SceneConfig
from hangnet.sim import kernels
from hangnet.sim.backend import resolve_backend, uses_kernels
from hangnet.sim.fused import Scene
from hangnet.sim.garment import Garment, build_garment
from hangnet.sim.solver import ClothState, make_solver
from hangnet.sim.world import World


@dataclass
class RestShapes:
    """Free-hanging static shape of the garment for every pin vertex, pin at the origin."""

    shapes: torch.Tensor  # [V, V, 3]
    settle_s: np.ndarray  # [V] seconds to reach the static state (inf: never)

    @property
    def settled(self) -> np.ndarray:
        return np.isfinite(self.settle_s)

    def placed(self, vertex: np.ndarray, xyz: np.ndarray, yaw_deg: np.ndarray):
        """The shapes of garments held at `vertex` [B], turned by `yaw_deg` [B] about the
        vertical through the pin and hung at `xyz` [B, 3]: (shapes [B, V, 3], pins [B, 3]).

        A turn about the vertical keeps a free-hanging garment static.
        """
        device = self.shapes.device
        pins = torch.tensor(xyz, dtype=torch.float32, device=device)
        shape = self.shapes[torch.as_tensor(vertex, device=device)]
        shape = turn_about_z(shape, torch.tensor(np.radians(yaw_deg), device=device))
        return shape + pins[:, None], pins

    @staticmethod
    def representatives(garment: Garment) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pin vertices that need simulating, and how every vertex maps onto one.

        A symmetry of the garment maps its free-hanging shapes onto each other,
        so only one vertex per symmetry orbit is simulated (66 of a 21 x 21
        square towel's 441). Returns (representatives, for each vertex the
        symmetry index g and its representative u = g(v)).
        """
        n = garment.n_vertices
        if garment.symmetries is None:
            return np.arange(n), np.zeros(n, dtype=np.int64), np.arange(n)
        perms = garment.symmetries[0].cpu().numpy()  # [G, V]
        which = perms.argmin(axis=0)  # the symmetry taking v to its smallest image
        rep_of = perms[which, np.arange(n)]
        return np.unique(rep_of), which, rep_of

    @staticmethod
    def groups(cfg: Config, garment: Garment) -> list[np.ndarray]:
        """Representative pins in fixed groups of one batch: each group is reproducible."""
        reps = RestShapes.representatives(garment)[0]
        # Small fixed groups, so that several workers share the work; the size
        # must not depend on the worker count.
        size = min(cfg.generation.batch_size, 32)
        return [reps[s : s + size] for s in range(0, len(reps), size)]

    @staticmethod
    def assemble(garment: Garment, parts) -> tuple[np.ndarray, np.ndarray]:
        """Shapes [V, V, 3] and settle times [V] for every pin vertex.

        `parts` are (rows, shapes, secs) results of `compute_group` for the
        representatives, in any order. If u = g(v), the garment pinned at v is
        the one pinned at u seen through g: S_v[k] = T_g^-1 S_u[g(k)], with
        T_g the XY isometry.
        """
        parts = list(parts)
        rows = np.concatenate([p[0] for p in parts])
        shapes = np.concatenate([p[1] for p in parts])
        secs = np.concatenate([p[2] for p in parts])
        _, which, rep_of = RestShapes.representatives(garment)
        slot = {int(u): k for k, u in enumerate(rows)}
        idx = np.array([slot[int(u)] for u in rep_of])
        if garment.symmetries is None:
            return shapes[idx], secs[idx]
        perms = garment.symmetries[0].cpu().numpy()
        isos = garment.symmetries[1].cpu().numpy()
        out = np.empty((len(rep_of), shapes.shape[1], 3), dtype=np.float32)
        for v in range(len(rep_of)):
            g = which[v]
            s = shapes[idx[v]][perms[g]]
            # Row vectors and an orthogonal T: (T^-1 x)^T = x^T T.
            out[v, :, :2] = s[:, :2] @ isos[g]
            out[v, :, 2] = s[:, 2]
        return out, secs[idx]

    @staticmethod
    def compute_group(
        cfg: Config,
        rows: np.ndarray,
        device: str = "cpu",
        compile: bool = False,
        backend: str = "auto",
    ):
        """Hang the flat garment from each vertex in `rows` in empty space until static.

        Returns (shapes [R, V, 3] as numpy, settle seconds [R], inf where the
        garment never became static within the cap).
        """
        garment = build_garment(cfg.garment, cfg.material).to(device)
        empty = World.from_config(SceneConfig(primitives=[], gravity=cfg.scene.gravity))
        solver = make_solver(cfg, garment, empty, True, compile, backend)
        p = cfg.protocol
        rows_t = torch.as_tensor(rows, device=device)
        state = ClothState.from_positions(
            garment.rest_positions[None] - garment.rest_positions[rows_t][:, None]
        )
        pin = solver.pin(rows_t, torch.zeros(len(rows), 3, device=device))
        shapes = state.positions().clone()
        secs = np.full(len(rows), math.inf)
        for frame in range(int(math.ceil(p.settle_max_s / p.frame_dt_s))):
            speed = solver.step_frame(state, pin, p.pinned_damping_per_s).cpu().numpy()
            new = (speed < p.settle_speed_m_s) & ~np.isfinite(secs)
            if new.any():
                idx = np.flatnonzero(new)
                shapes[idx] = state.positions()[idx]
                secs[idx] = (frame + 1) * p.frame_dt_s
            if np.isfinite(secs).all():
                break
        unsettled = np.flatnonzero(~np.isfinite(secs))
        shapes[unsettled] = state.positions()[unsettled]
        return shapes.cpu().numpy(), secs

    @staticmethod
    def compute(
        cfg: Config, device: str = "cpu", compile: bool = False, backend: str = "auto"
    ) -> RestShapes:
        garment = build_garment(cfg.garment, cfg.material)
        parts = (
            (rows, *RestShapes.compute_group(cfg, rows, device, compile, backend))
            for rows in RestShapes.groups(cfg, garment)
        )
        return RestShapes.from_arrays(*RestShapes.assemble(garment, parts), device)

    @staticmethod
    def from_arrays(shapes: np.ndarray, settle_s: np.ndarray, device: str = "cpu") -> RestShapes:
        return RestShapes(torch.as_tensor(shapes, device=device), np.asarray(settle_s))

    @staticmethod
    def load(path: str | Path, device: str = "cpu") -> RestShapes:
        """Rest shapes from a cache file (`save_rest`)."""
        return RestShapes.from_arrays(*load_rest(path), device)


def uses_rest_shapes(cfg: Config) -> bool:
    """Whether the config's trials start from the cached rest shapes (a lowered start)."""
    return cfg.engine.name == "hangnet" and cfg.protocol.start == "lowered"


def flat_placed(flat: torch.Tensor, vertex: np.ndarray, xyz: np.ndarray, yaw_deg: np.ndarray):
    """The flat garment `flat` [V, 3] (or each trial's own [B, V, 3]) turned by
    `yaw_deg` [B] about the vertical and moved so that vertex `vertex` [B] lies
    at `xyz` [B, 3]: (shapes [B, V, 3], pins [B, 3])."""
    device = flat.device
    pins = torch.tensor(xyz, dtype=torch.float32, device=device)
    vertex = torch.as_tensor(vertex, device=device)
    if flat.dim() == 2:
        shape = flat[None] - flat[vertex][:, None]  # pin vertex at the origin
    else:
        shape = flat - flat[torch.arange(len(flat), device=device), vertex][:, None]
    shape = turn_about_z(shape, torch.tensor(np.radians(yaw_deg), device=device))
    return shape + pins[:, None], pins


def turn_about_z(points: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate points [B, V, 3] about the z axis by angle [B] (radians)."""
    c, s = torch.cos(angle)[:, None].float(), torch.sin(angle)[:, None].float()
    x, y = points[..., 0], points[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y, points[..., 2]], -1)


def lowering_frames(lift: np.ndarray, step: float) -> np.ndarray:
    """Whole frames of lowering, `step` m each, that start garments above their first
    contact `lift` [K] (finite, m): the trial starts them that far above their pins."""
    return np.floor(lift / step).astype(np.int64) + 1


def first_contact_lift(
    shape: torch.Tensor, world: World, thickness: float, edge: float, step: float = 0.01
):
    """Highest lift (m) at which `shape` [B, V, 3], raised by it, is near any primitive.

    Samples lifts from 0 up to where the garment clears the top of every
    capsule and box, every `step` m. "Near" is conservative: within the cloth
    thickness plus an edge length plus a step, so a miss here is a sure miss
    for the cloth's edges and triangles on the whole way down. Returns inf for
    garments that touch nothing.
    """
    lowest = shape[..., 2].amin(-1)
    reach = thickness + edge + step
    max_lift = (world.top() + reach - lowest).clamp_min(0.0)
    n = int(max_lift.max().item() / step) + 2
    if uses_kernels(shape.device.type):  # the same sweep as a kernel: 4.5 ms, not 0.75 s, for 256
        best = kernels.first_contact_lifts(
            np.ascontiguousarray(shape.numpy(), dtype=np.float32),
            Scene.pack(world),
            np.float32(reach),
            np.float32(step),
            max_lift.numpy().astype(np.float32),
            n,
        )
    else:
        best = first_contact_lift_torch(shape, world, reach, step, max_lift, n)
    best = best.astype(np.float64)
    return np.where(best >= 0, best, math.inf)


def first_contact_lift_torch(shape, world, reach, step, max_lift, n):
    """first_contact_lift's sweep on any device: every lift tested, 16 at a time.

    Returns the highest near lift per trial [B] as numpy, -inf where none is.
    """
    lifts = torch.arange(n, device=shape.device, dtype=shape.dtype) * step
    best = torch.full((shape.shape[0],), -math.inf, device=shape.device)
    for chunk in torch.split(torch.arange(n, device=shape.device), 16):
        pts = (
            shape[:, None]
            + torch.stack([torch.zeros_like(lifts[chunk])] * 2 + [lifts[chunk]], -1)[None, :, None]
        )
        sd, _ = world.signed_distance(pts.permute(3, 0, 1, 2))  # [B, K, V]
        near = (sd.amin(-1) < reach) & (lifts[chunk] <= max_lift[:, None])
        best = torch.maximum(best, torch.where(near, lifts[chunk], -math.inf).amax(-1))
    return best.cpu().numpy()


# --- the cache on disk ------------------------------------------------------------

# Bump when the rest-shape computation changes, so old caches are not reused.
REST_SHAPES_VERSION = 2

# The files whose code computes a rest shape.
SOLVER_SOURCES = (
    "contact.py",
    "fused.py",
    "garment.py",
    "kernels.py",
    "mesh.py",
    "raycast.py",
    "rest.py",
    "solver.py",
    "world.py",
)


def solver_code_digest() -> str:
    """A digest of the code a rest shape comes from. A hanging towel is chaotic
    (its fold is a broken symmetry), so a change of rounding alone moves
    cached shapes by up to 12 cm; a stale cache would break determinism."""
    sim = Path(__file__).resolve().parent
    return hashlib.sha256(
        b"".join((sim / name).read_bytes() for name in SOLVER_SOURCES)
    ).hexdigest()


def rest_cache_path(cfg: Config, device: str = "cpu") -> Path:
    """Rest shapes depend on the garment, material, solver and protocol only.

    And on the code that computed them: the fused and torch solvers agree to
    rounding only, and rounding decides the last bits of a dataset.
    """
    key = cfg.to_dict()
    relevant = {k: key[k] for k in ("garment", "material", "solver", "protocol", "generation")}
    relevant["gravity"] = key["scene"]["gravity"]
    relevant["torch"] = torch.__version__
    relevant["backend"] = resolve_backend("auto", device)
    if relevant["backend"] == "fused":
        relevant["numba"] = numba.__version__
    relevant["algorithm"] = REST_SHAPES_VERSION
    relevant["code"] = solver_code_digest()
    digest = hashlib.sha256(json.dumps(relevant, sort_keys=True).encode()).hexdigest()[:16]
    root = Path(os.environ.get("HANGNET_CACHE", Path.home() / ".cache" / "hangnet"))
    return root / f"rest-{digest}.npz"


def load_rest(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(shapes [V, V, 3], settle seconds [V]) from a cache file."""
    data = np.load(path)
    return data["shapes"], data["settle_s"]


def save_rest(path: Path, shapes: np.ndarray, settle_s: np.ndarray) -> None:
    """Write a cache file atomically: a killed run never leaves half a cache."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, shapes=shapes, settle_s=settle_s)
    tmp.replace(path)
