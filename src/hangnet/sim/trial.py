"""The paper's trial (section 2), batched: hang, settle, photograph, release, track.

A trial holds the garment by one vertex at a sampled point near the hanger.
The held garment arrives from above: it hangs freely from the pin and is
lowered vertically into place at `lower_speed_m_s`, as a robot gripper would
bring it, then held until it is static. A depth image is taken, the pin is
released, and the centre of mass is recorded for `n_frames` frames.

A garment hanging freely from a vertex has the same static shape wherever it
is, so that shape is computed once per pin vertex (`RestShapes`). When the
lowered garment would touch nothing on its way down, it arrives already static
and needs no simulation before release; only trials that meet the hanger while
being lowered are simulated from the height of first contact.
"""

from __future__ import annotations

import itertools
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from hangnet.config import Config, SceneConfig
from hangnet.data.records import STATUS_FAILED, STATUS_OK, TrialBatch, label_floor
from hangnet.errors import HangnetError
from hangnet.sim import kernels
from hangnet.sim.camera import Camera
from hangnet.sim.garment import Garment, build_garment
from hangnet.sim.solver import ClothState, Solver
from hangnet.sim.world import World


def sample_seeds(seed: int, indices: np.ndarray) -> np.ndarray:
    """Per-sample seeds: sample i's randomness depends only on (seed, i)."""
    return np.array(
        [
            np.random.SeedSequence(seed, spawn_key=(int(i),)).generate_state(1, np.uint64)[0]
            for i in indices
        ],
        dtype=np.uint64,
    )


def sample_pins(cfg: Config, seeds: np.ndarray, n_vertices: int):
    """Pin vertex, pin location and garment yaw (degrees) for each per-sample seed.

    Each sample draws from its own generator, in this order: the vertex, the
    location (again while its way down from above passes within
    `pin_clearance_m` of a primitive), the yaw. So a redrawn location changes
    that sample only.
    """
    allowed = (
        np.arange(n_vertices)
        if cfg.sampling.pin_vertices == "all"
        else np.array(cfg.sampling.pin_vertices)
    )
    if allowed.max() >= n_vertices:
        raise HangnetError(
            f"sampling.pin_vertices names vertex {allowed.max()}, but the garment has {n_vertices}"
        )
    rngs = [np.random.default_rng(int(s)) for s in seeds]
    vertex = np.array([allowed[rng.integers(len(allowed))] for rng in rngs], dtype=np.int64)
    xyz = pin_locations(cfg, rngs)
    half = cfg.sampling.yaw_range_deg / 2
    yaw = np.array([rng.uniform(-half, half) for rng in rngs], dtype=np.float64)
    return vertex, xyz, yaw


MAX_PIN_DRAWS = 100
PATH_STEP_M = 0.005  # spacing of the points tested along a gripper's way down


def pin_locations(cfg: Config, rngs: list[np.random.Generator]) -> np.ndarray:
    """One location per generator from N(pin_mean, pin_std), reachable from above.

    The garment is brought down vertically in a pinch grip (see the module
    doc), so the grip's whole way down, not just its end, must keep
    `pin_clearance_m` from every primitive: a pin just under the bar would
    drag the held vertex through it. A location that fails is drawn again.
    """
    s = cfg.sampling
    xyz = np.array([rng.normal(s.pin_mean, s.pin_std) for rng in rngs], dtype=np.float64)
    if s.pin_clearance_m == 0 or not len(rngs):
        return xyz
    world = World.from_config(cfg.scene)
    for _ in range(MAX_PIN_DRAWS):
        close = np.flatnonzero(path_clearance(world, xyz) < s.pin_clearance_m)
        if not len(close):
            return xyz
        for k in close:
            xyz[k] = rngs[k].normal(s.pin_mean, s.pin_std)
    raise HangnetError(
        f"{len(close)} pin locations stayed within sampling.pin_clearance_m = "
        f"{s.pin_clearance_m} m of the scene after {MAX_PIN_DRAWS} draws: move "
        "sampling.pin_mean away from the hanger, or lower pin_clearance_m"
    )


def path_clearance(world: World, xyz: np.ndarray) -> np.ndarray:
    """Distance [K] from the scene of the vertical path from above down to each pin [K, 3].

    Sampled every PATH_STEP_M from the pin up to the top of the scene, so it
    is exact to within half a step. Above the top the distance only grows.
    """
    rise = max(world.top() - xyz[:, 2].min(), 0.0)
    heights = np.arange(0.0, rise + 2 * PATH_STEP_M, PATH_STEP_M)
    points = xyz[:, None, :] + heights[None, :, None] * np.array([0.0, 0.0, 1.0])  # [K, H, 3]
    sd, _ = world.signed_distance(torch.as_tensor(points.transpose(2, 0, 1)))
    return sd.numpy().min(1)


class Simulator:
    """The solver, camera and cached rest shapes for one config."""

    def __init__(
        self,
        cfg: Config,
        device: str = "cpu",
        compile: bool = False,
        rest_shapes=None,
        backend: str = "auto",
    ):
        self.cfg = cfg
        self.device = torch.device(device)
        self.garment: Garment = build_garment(cfg.garment, cfg.material).to(self.device)
        self.world = World.from_config(cfg.scene)
        self.solver = make_solver(cfg, self.garment, self.world, False, compile, backend)
        self.held_solver = make_solver(cfg, self.garment, self.world, True, compile, backend)
        self.camera = Camera.from_config(cfg.camera)
        self.scene_depth = self.camera.scene_depth(self.world).to(self.device)
        self.rest = (
            rest_shapes
            if rest_shapes is not None
            else RestShapes.compute(cfg, device, compile, backend)
        )

    @property
    def trials_are_independent(self) -> bool:
        """Whether a trial's arrays are its own, bit for bit, whatever its batch.

        True for the fused CPU kernels (tests check it). Torch's reductions may
        round differently with a batch's width, so there a batch is simulated
        as a whole, on its own.
        """
        return self.solver.backend == "fused"

    # --- the trial -------------------------------------------------------------

    def run(self, seeds: np.ndarray, record_frames: bool = False, timings=None) -> TrialBatch:
        """Run one trial per seed.

        With `record_frames`, also keeps every frame's vertices (`batch.frames`).
        A `timings` dict accumulates seconds per phase: settle, depth, drop.
        """
        ((_, batch),) = self.run_batches([(None, seeds)], record_frames, timings)
        return batch

    def run_batches(
        self, batches, record_frames=False, timings=None, refill_below=4 * kernels.LANES
    ):
        """Run batches of trials; yields (key, TrialBatch) as each one is done.

        `batches` is an iterable of (key, seeds), taken lazily; see
        `settle_batches` for how they share the solver's blocks. Each batch's
        TrialBatch also carries `released`, its garments' float32 positions
        at release [B, V, 3] (the stored `verts_release` is float16), so that
        they can be dropped again (`sim.replicas`).
        """
        clock = _PhaseClock(timings)
        for pending in self.settle_batches(batches, clock, refill_below):
            yield pending.key, self._finish(pending, record_frames, clock)

    def settle_batches(self, batches, clock=None, refill_below=4 * kernels.LANES):
        """Lower and settle batches of trials; yields each batch's `_Pending` once static.

        Garments still settling from one batch share their blocks with the
        next batch's, so lanes do not idle while a batch's last few slow
        garments settle (one batch at a time, a third of the settle's lanes
        did). The next batch is taken in once fewer than `refill_below`
        garments are settling, so batches may finish out of order. Where
        trials are not independent, each batch settles alone.
        """
        clock = clock or _PhaseClock(None)
        settling = _Settling(self)
        if not self.trials_are_independent:
            refill_below = 1  # take the next batch only once the pool is empty
        waiting: dict[int, _Pending] = {}
        source, exhausted, ids = iter(batches), False, itertools.count()
        while True:
            while not exhausted and settling.size < refill_below:
                item = next(source, None)
                if item is None:
                    exhausted = True
                else:
                    key, seeds = item
                    with clock("settle"):
                        pending = self._start(key, seeds, settling, next(ids))
                    waiting[pending.id] = pending
            for done in [p for p in waiting.values() if p.unsettled == 0]:
                del waiting[done.id]
                yield done
            if settling.size == 0:  # so every batch taken in is done
                if exhausted:
                    return
                continue
            with clock("settle"):
                for batch_id, row, positions, secs in settling.step():
                    waiting[batch_id].arrive(row, positions, secs)

    def _start(self, key, seeds, settling: _Settling, batch_id: int, drawn=None) -> _Pending:
        """Draw a batch's pins; garments that meet the hanger on their way down join `settling`.

        A garment that touches nothing while lowered arrives already static,
        in its cached rest shape turned by its yaw (a turn keeps a
        free-hanging garment static). `drawn` = (vertex, xyz, yaw) replaces
        the seeds' draw.
        """
        p = self.cfg.protocol
        vertex, xyz, yaw = drawn or sample_pins(self.cfg, seeds, self.garment.n_vertices)
        pins = torch.tensor(xyz, dtype=torch.float32, device=self.device)
        shape = self.rest.shapes[torch.as_tensor(vertex, device=self.device)]
        shape = _turn_about_z(shape, torch.tensor(np.radians(yaw), device=self.device))
        shape = shape + pins[:, None]
        pending = _Pending(
            batch_id, key, seeds, vertex, xyz, yaw, shape,
            self.rest.settle_s[vertex].astype(np.float64), self.rest.settled[vertex].copy(),
        )  # fmt: skip
        lift = first_contact_lift(
            shape, self.world, self.cfg.material.thickness_m, self.garment.max_edge_length
        )
        touching = np.flatnonzero(np.isfinite(lift))
        if len(touching):
            step = p.lower_speed_m_s * p.frame_dt_s
            # Start above first contact, a whole number of frames of lowering away.
            n_lower = np.floor(lift[touching] / step).astype(np.int64) + 1
            settling.add(batch_id, touching, shape[touching], vertex[touching], pins[touching],
                         n_lower)  # fmt: skip
            pending.unsettled = len(touching)
        return pending

    def _finish(self, pending: _Pending, record_frames: bool, clock) -> TrialBatch:
        """Photograph the settled garments, release them, label."""
        status = np.full(len(pending.seeds), STATUS_OK, dtype=np.uint8)
        status[~pending.settled] = STATUS_FAILED
        released = pending.shape
        with clock("depth"):
            depth = self.camera.depth_mm(released, self.garment.triangles, self.scene_depth)
        with clock("drop"):
            com, final, exploded, frames = self.drop(released, record_frames)
        status[exploded] = STATUS_FAILED
        floor = label_floor(com, status, self.cfg.protocol.floor_threshold_m)
        batch = TrialBatch(
            depth_mm=depth,
            com=com.astype(np.float32),
            floor=floor,
            pin_vertex=pending.vertex.astype(np.int32),
            pin_xyz=pending.xyz.astype(np.float32),
            pin_yaw_deg=pending.yaw.astype(np.float32),
            seed=pending.seeds.astype(np.uint64),
            status=status,
            settle_s=pending.settle_s.astype(np.float32),
            verts_release=_half(released),
            verts_final=_half(final),
        )
        batch.released = released  # float32 [B, V, 3], not stored: for re-drops
        if record_frames:
            batch.frames = frames  # [T, B, V, 3] float32, for tests and debugging
        return batch

    def settle(self, vertex: np.ndarray, xyz: np.ndarray, yaw_deg=None):
        """Release positions [B, V, 3] of garments lowered onto their pins and held still.

        Each free-hanging shape is turned by `yaw_deg` about the vertical
        through its pin. Returns (positions, seconds simulated until static,
        settled mask).
        """
        seeds = np.zeros(len(vertex), np.uint64)
        yaw = np.zeros(len(vertex)) if yaw_deg is None else np.asarray(yaw_deg, np.float64)
        drawn = (np.asarray(vertex), np.asarray(xyz, np.float64), yaw)
        settling = _Settling(self)
        pending = self._start(None, seeds, settling, 0, drawn=drawn)
        while settling.size:
            for _, row, positions, secs in settling.step():
                pending.arrive(row, positions, secs)
        return pending.shape, pending.settle_s, pending.settled

    def drop(self, released: torch.Tensor, record_frames: bool = False):
        """Release and track the centre of mass; frame 0 is the release instant."""
        p = self.cfg.protocol
        state = ClothState.from_positions(released)
        com = [state.com()]
        frames = [state.positions().clone()] if record_frames else None
        exploded = torch.zeros(state.batch, dtype=torch.bool, device=self.device)
        for _ in range(p.n_frames - 1):
            speed = self.solver.step_frame(state)
            exploded |= ~torch.isfinite(speed) | (speed > self.cfg.solver.max_speed_m_s)
            com.append(state.com())
            if record_frames:
                frames.append(state.positions().clone())
        com = torch.stack(com, 1).cpu().numpy()
        final = state.positions()
        frames = torch.stack(frames).cpu().numpy() if record_frames else None
        return com, final, exploded.cpu().numpy(), frames


@dataclass
class _Pending:
    """A batch from its pins' draw to its drop: garments arrive as they get static."""

    id: int
    key: object
    seeds: np.ndarray
    vertex: np.ndarray
    xyz: np.ndarray
    yaw: np.ndarray
    shape: torch.Tensor  # [B, V, 3] release positions, filled in as garments settle
    settle_s: np.ndarray  # [B] seconds until static (inf: never)
    settled: np.ndarray  # [B] bool
    unsettled: int = 0  # garments still in the pool

    def arrive(self, row: int, positions: torch.Tensor, secs: float) -> None:
        self.shape[row] = positions
        self.settle_s[row] = secs
        self.settled[row] = math.isfinite(secs)
        self.unsettled -= 1


class _Settling:
    """Garments being lowered onto their pins and held until static, from any batches.

    Each garment keeps its own clock (frames since it joined), so when it
    joined and who shares its block change nothing.
    """

    def __init__(self, sim: Simulator):
        self.sim = sim
        p = sim.cfg.protocol
        self.down = torch.tensor([0.0, 0.0, -p.lower_speed_m_s], device=sim.device)
        self.max_frames = int(math.ceil(p.settle_max_s / p.frame_dt_s))
        self.state: ClothState | None = None
        self.pin = None
        self.targets = torch.zeros(0, 3, device=sim.device)  # [K, 3] where each pin ends
        self.lowering = torch.zeros(0, dtype=torch.long, device=sim.device)  # frames of lowering
        self.age = np.zeros(0, np.int64)  # frames simulated
        self.owner = np.zeros((0, 2), np.int64)  # (batch id, row) of each garment

    @property
    def size(self) -> int:
        return len(self.age)

    def add(self, batch_id, rows, rest_at_pin, vertex, targets, n_lower) -> None:
        """Garments [K] start `n_lower` frames of lowering above their pins `targets` [K, 3]."""
        p, dev = self.sim.cfg.protocol, self.sim.device
        offset = torch.zeros_like(targets)
        offset[:, 2] = torch.tensor(n_lower * p.lower_speed_m_s * p.frame_dt_s, device=dev)
        down = self.down.expand_as(rest_at_pin)
        state = ClothState.from_positions(rest_at_pin + offset[:, None], down)
        vertex = torch.as_tensor(vertex, device=dev)
        pin = self.sim.held_solver.pin(vertex, targets + offset, self.down.expand_as(targets))
        if self.state is None:
            self.state, self.pin = state, pin
        else:
            self.state, self.pin = self.state.concat(state), self.pin.concat(pin)
        self.targets = torch.cat([self.targets, targets])
        self.lowering = torch.cat([self.lowering, torch.as_tensor(n_lower, device=dev)])
        self.age = np.concatenate([self.age, np.zeros(len(rows), np.int64)])
        self.owner = np.concatenate([self.owner, np.stack([np.full(len(rows), batch_id), rows], 1)])

    def step(self) -> list[tuple[int, int, torch.Tensor, float]]:
        """One frame; returns (batch id, row, positions, settle seconds) of garments that leave.

        A garment leaves when static, settled; or unsettled (inf seconds, failed)
        when it diverges, which would only get worse, or reaches the cap.
        """
        p, dev = self.sim.cfg.protocol, self.sim.device
        age = torch.as_tensor(self.age, device=dev)
        arrived = self.lowering <= age
        self.pin.velocity = torch.where(arrived[None], 0.0, self.pin.velocity)
        self.pin.target = torch.where(arrived[None], self.targets.T, self.pin.target)
        solver = self.sim.held_solver
        speed = solver.step_frame(self.state, self.pin, p.pinned_damping_per_s).cpu().numpy()
        self.age += 1
        lowered = (self.lowering <= age + 1).cpu().numpy()
        static = (speed < p.settle_speed_m_s) & lowered
        diverged = ~np.isfinite(speed) | (speed > self.sim.cfg.solver.max_speed_m_s)
        leaving = static | diverged | (self.age >= self.max_frames)
        if not leaving.any():
            return []
        positions = self.state.positions()
        secs = np.where(static, self.age * p.frame_dt_s, math.inf)
        out = [(*self.owner[k], positions[k].clone(), secs[k]) for k in np.flatnonzero(leaving)]
        self._keep(np.flatnonzero(~leaving))
        return out

    def _keep(self, rows: np.ndarray) -> None:
        index = torch.as_tensor(rows, device=self.sim.device)
        self.state, self.pin = self.state.select(index), self.pin.select(index)
        self.targets, self.lowering = self.targets[index], self.lowering[index]
        self.age, self.owner = self.age[rows], self.owner[rows]


def _turn_about_z(points: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate points [B, V, 3] about the z axis by angle [B] (radians)."""
    c, s = torch.cos(angle)[:, None].float(), torch.sin(angle)[:, None].float()
    x, y = points[..., 0], points[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y, points[..., 2]], -1)


class _PhaseClock:
    """`with clock("name"):` adds the block's wall time to timings["name"]."""

    def __init__(self, timings):
        self.timings = timings

    @contextmanager
    def __call__(self, name):
        t = time.perf_counter()
        yield
        if self.timings is not None:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t


def make_solver(
    cfg: Config, garment: Garment, world: World, held: bool, compile: bool, backend: str = "auto"
) -> Solver:
    """The solver for the free drop, or the one for a held garment."""
    substeps = cfg.solver.held_substeps_per_frame if held else cfg.solver.substeps_per_frame
    frame_dt = cfg.protocol.frame_dt_s
    return Solver(garment, world, cfg.material, frame_dt, substeps, compile, backend=backend)


def _half(x: torch.Tensor) -> np.ndarray:
    return torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0).cpu().numpy().astype(np.float16)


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
    if shape.device.type == "cpu":  # the same sweep as a kernel: 4.5 ms, not 0.75 s, for 256
        best = kernels.first_contact_lifts(
            np.ascontiguousarray(shape.numpy(), dtype=np.float32),
            kernels.Scene.pack(world, thickness, 0.0),
            np.float32(reach),
            np.float32(step),
            max_lift.numpy().astype(np.float32),
            n,
        )
    else:
        best = _first_contact_lift_torch(shape, world, reach, step, max_lift, n)
    best = best.astype(np.float64)
    return np.where(best >= 0, best, math.inf)


def _first_contact_lift_torch(shape, world, reach, step, max_lift, n):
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


@dataclass
class RestShapes:
    """Free-hanging static shape of the garment for every pin vertex, pin at the origin."""

    shapes: torch.Tensor  # [V, V, 3]
    settle_s: np.ndarray  # [V] seconds to reach the static state (inf: never)

    @property
    def settled(self) -> np.ndarray:
        return np.isfinite(self.settle_s)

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
