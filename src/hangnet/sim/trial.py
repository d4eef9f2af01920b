"""The paper's trial (section 2), batched: hang, settle, photograph, release, track.

A trial holds the garment by one vertex at a sampled point near the hanger.
By default (`protocol.start: lowered`) the held garment arrives from above:
it hangs freely from the pin and is lowered vertically into place at
`lower_speed_m_s`, as a robot gripper would bring it, then held until it is
static. With `start: flat` it is laid out flat and horizontal with the pin
vertex at the pin, and swings down from frame 0 (the paper's published
script). It is released once static, or after `hold_s` (`release: timed`).
A depth image is taken at the release, and the centre of mass is recorded
for `n_frames` frames from there.

A garment hanging freely from a vertex has the same static shape wherever it
is, so that shape is computed once per pin vertex (`RestShapes`, sim/rest.py).
When the lowered garment would touch nothing on its way down, it arrives
already static and needs no simulation before release; only trials that meet
the hanger while being lowered are simulated from the height of first
contact. A flat start has no such shortcut: every garment is simulated from
flat to the release. The pins come from sim/sampling.py.
"""

from __future__ import annotations

import itertools
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from hangnet.config import MATERIAL_SCALES, Config
from hangnet.data.records import STATUS_FAILED, STATUS_OK, TrialBatch, label_floor
from hangnet.errors import HangnetError
from hangnet.sim import kernels, raycast
from hangnet.sim.camera import Camera
from hangnet.sim.engine import resolve_backend
from hangnet.sim.garment import (
    Garment,
    SizedGarments,
    build_garment,
    check_self_contact_sizes,
    garment_compliances,
    garment_sizes,
    sized_garments,
)
from hangnet.sim.rest import (
    RestShapes,
    first_contact_lift,
    flat_placed,
    lowering_frames,
    uses_rest_shapes,
)
from hangnet.sim.sampling import (
    sample_camera_offsets,
    sample_garment_scales,
    sample_material_scales,
    sample_pins,
)
from hangnet.sim.solver import ClothState, TrialPhysics, make_solver
from hangnet.sim.world import World


class Simulator:
    """The solver, camera and cached rest shapes for one config: hangnet's `Engine`.

    `run(seeds)` runs the paper's protocol once per seed (hold by one vertex,
    settle, photograph, release, 51 frames) and returns a `TrialBatch`.

    >>> import numpy as np, hangnet
    >>> from hangnet.sim.sampling import sample_seeds
    >>> batch = Simulator(hangnet.preset("tiny")).run(sample_seeds(0, np.arange(4)))
    >>> batch.com.shape, batch.depth_mm.shape
    ((4, 51, 3), (4, 240, 240))
    >>> bool(np.array_equal(batch.floor, batch.com[:, -1, 2] < 0.81))
    True
    """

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
        self.backend = resolve_backend(backend, self.device.type)
        if cfg.randomise.varies_physics and self.backend != "fused":
            raise HangnetError(
                "randomise's garment and material scales run in the fused CPU solver "
                "only: use --device cpu, or set them to [1, 1]"
            )
        self.garment: Garment = build_garment(cfg.garment, cfg.material).to(self.device)
        check_self_contact_sizes(self.garment, cfg.material, cfg.randomise)
        self.world = World.from_config(cfg.scene)
        self.solver = make_solver(cfg, self.garment, self.world, False, compile, self.backend)
        self.held_solver = make_solver(cfg, self.garment, self.world, True, compile, self.backend)
        self.camera = Camera.from_config(cfg.camera)
        self.scene_depth = self.camera.scene_depth(self.world).to(self.device)
        self._scene_arrays = None  # the scene for `raycast`, made when the camera moves
        self.rest = rest_shapes
        if self.rest is None and uses_rest_shapes(cfg):
            self.rest = RestShapes.compute(cfg, device, compile, self.backend)

    @property
    def trials_are_independent(self) -> bool:
        """Whether a trial's arrays are its own, bit for bit, whatever its batch.

        True for the fused CPU kernels (tests check it). Torch's reductions may
        round differently with a batch's width, so there a batch is simulated
        as a whole, on its own.
        """
        return self.backend == "fused"

    # --- the trial -------------------------------------------------------------

    def run(
        self, seeds: np.ndarray, record_frames: bool = False, timings=None, on_done=None
    ) -> TrialBatch:
        """Run one trial per seed, as one batch.

        With `record_frames`, also keeps every frame's vertices (`batch.frames`).
        A `timings` dict accumulates seconds per phase: settle, depth, drop.
        `on_done(len(seeds))` is called once the batch is done.
        """
        ((_, batch),) = self.run_batches([(None, seeds)], record_frames, timings)
        if on_done is not None:
            on_done(len(seeds))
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
        garments settle (settled one batch at a time, a third of the settle's
        lanes would). The next batch is taken in once fewer than `refill_below`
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
        if p.start == "flat":
            # The planner's garments (`drawn`) are of the config's own size and material.
            scales, sizes = self.draw_physics(seeds if drawn is None else None, len(seeds))
            return self._start_flat(batch_id, key, seeds, vertex, xyz, yaw, scales, sizes,
                                    settling)  # fmt: skip
        shape, pins = self.rest.placed(vertex, xyz, yaw)
        pending = _Pending(
            batch_id, key, seeds, vertex, xyz, yaw, shape,
            self.rest.settle_s[vertex].astype(np.float64), self.rest.settled[vertex].copy(),
        )  # fmt: skip
        lift = first_contact_lift(
            shape, self.world, self.cfg.material.thickness_m, self.garment.max_edge_length
        )
        touching = np.flatnonzero(np.isfinite(lift))
        if len(touching):
            n_lower = lowering_frames(lift[touching], p.lower_speed_m_s * p.frame_dt_s)
            settling.add(batch_id, touching, shape[touching], vertex[touching], pins[touching],
                         n_lower)  # fmt: skip
            pending.unsettled = len(touching)
        return pending

    def _start_flat(self, batch_id, key, seeds, vertex, xyz, yaw, scales, sizes, settling):
        """Every garment of the batch joins `settling` flat, at rest, held at its pin.
        `scales` [B, 4] and `sizes` [B, 2] are the trials' factors on their
        material and their garments' sides (`draw_physics`)."""
        garments, flat, tethers = None, self.garment.rest_positions, None
        if self.cfg.randomise.varies_garment:
            garments = self.sized(sizes)
            flat, tethers = garments.flat, garments.tethers(vertex)
        shape, pins = flat_placed(flat, vertex, xyz, yaw)
        n = len(seeds)
        pending = _Pending(batch_id, key, seeds, vertex, xyz, yaw, shape,
                           np.full(n, math.inf), np.zeros(n, bool), unsettled=n,
                           material_scale=scales, garment_size=sizes,
                           physics=self.physics(scales, sizes, garments))  # fmt: skip
        settling.add(batch_id, np.arange(n), shape, vertex, pins, np.zeros(n, np.int64),
                     moving=False, physics=pending.physics, tethers=tethers)  # fmt: skip
        return pending

    def draw_physics(self, seeds: np.ndarray | None, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Trials' factors [n, 4] on their material (`sample_material_scales`) and their
        garments' width and height [n, 2], m, as drawn from their `seeds`; None
        gives the config's material and size."""
        sizes = np.tile([self.cfg.garment.width_m, self.cfg.garment.height_m], (n, 1))
        if seeds is None:
            return np.ones((n, len(MATERIAL_SCALES))), sizes
        scales = sample_material_scales(self.cfg, seeds)
        if self.cfg.randomise.varies_garment:
            sizes = garment_sizes(self.cfg.garment, sample_garment_scales(self.cfg, seeds))
        return scales, sizes

    def physics(self, scales: np.ndarray, sizes: np.ndarray, garments=None) -> TrialPhysics | None:
        """Each trial's own physics for its material factors `scales` [B, 4] and its
        garment's sides `sizes` [B, 2] (`draw_physics`); `garments` are those garments
        (`sized`) if already made. None when every trial's is the config's."""
        r = self.cfg.randomise
        if not r.varies_physics:
            return None
        n = len(scales)
        compliance = garment_compliances(self.garment, self.cfg.material, scales)
        friction, thickness = self.contact_params(scales)
        if r.varies_garment:
            garments = garments or self.sized(sizes)
            rest, mass = garments.rest, garments.mass
            edge = garments.longest_edges(self.garment.edges)
        else:
            rest = torch.cat([c.rest for c in self.garment.colors])[:, None].repeat(1, n)
            mass = self.garment.mass[:, None].repeat(1, n)
            edge = torch.full((n,), self.garment.max_edge_length)
        dev = self.device
        return TrialPhysics(rest.to(dev), compliance.to(dev), mass.to(dev), friction, thickness,
                            edge)  # fmt: skip

    def sized(self, sizes: np.ndarray) -> SizedGarments:
        """The config's garment at each trial's width and height `sizes` [B, 2]."""
        return sized_garments(self.garment, self.cfg.garment, self.cfg.material, sizes)

    def contact_params(self, scales: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Each trial's friction coefficient and contact thickness (m) [B], float32, for
        its factors [B, 4]: the float32 values a config with them would give the kernels."""
        m, scales = self.cfg.material, np.asarray(scales, np.float64)
        friction = torch.tensor(m.friction * scales[:, 2], dtype=torch.float32)
        return friction, torch.tensor(m.thickness_m * scales[:, 3], dtype=torch.float32)

    def _finish(self, pending: _Pending, record_frames: bool, clock) -> TrialBatch:
        """Photograph the settled garments, release them, label."""
        status = np.full(len(pending.seeds), STATUS_OK, dtype=np.uint8)
        status[~pending.settled] = STATUS_FAILED
        released = pending.shape
        with clock("depth"):
            depth, poses = self.photograph(released, pending.seeds)
        with clock("drop"):
            com, final, exploded, frames = self.drop(released, record_frames, pending.physics)
        status[exploded] = STATUS_FAILED
        floor = label_floor(com, status, self.cfg.protocol.floor_threshold_m)
        friction, thickness = self.contact_params(pending.material_scale)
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
            camera_pose=poses,
            compliance_scale=pending.material_scale[:, :2].astype(np.float32),
            friction=friction.numpy(),
            thickness_m=thickness.numpy(),
            garment_size_m=self._sizes(pending).astype(np.float32),
        )
        batch.released = released  # float32 [B, V, 3], not stored: for re-drops
        if record_frames:
            batch.frames = frames  # [T, B, V, 3] float32, for tests and debugging
        return batch

    def _sizes(self, pending: _Pending) -> np.ndarray:
        """The batch's garment width and height [B, 2]: its own, or the config's."""
        if pending.garment_size is not None:
            return pending.garment_size
        return self.draw_physics(None, len(pending.seeds))[1]

    def photograph(self, released: torch.Tensor, seeds: np.ndarray):
        """Depth images [B, H, W] uint16 mm of the released garments, and the pose
        [B, 4, 4] float32 of the camera that took each: the config's camera, or,
        under `randomise`, that camera moved by each trial's own draw, the scene
        ray cast again from there."""
        triangles = self.garment.triangles
        if not self.cfg.randomise.moves_camera:
            depth = self.camera.depth_mm(released, triangles, self.scene_depth)
            pose = self.camera.world_from_camera.astype(np.float32)
            return depth, np.broadcast_to(pose, (len(seeds), 4, 4)).copy()
        if self._scene_arrays is None:
            self._scene_arrays = raycast.scene_arrays(self.world)
        depth, poses = [], []
        for k, (shift, turn) in enumerate(zip(*sample_camera_offsets(self.cfg, seeds))):
            camera = self.camera.moved(shift, turn)
            scene = camera.scene_depth_kernel(self._scene_arrays)
            depth.append(camera.depth_mm(released[k : k + 1], triangles, scene))
            poses.append(camera.world_from_camera.astype(np.float32))
        return np.concatenate(depth), np.stack(poses)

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

    def drop(self, released: torch.Tensor, record_frames: bool = False, physics=None):
        """Release and track the centre of mass; frame 0 is the release instant.
        `physics`: each garment's own (`physics`), or None."""
        p = self.cfg.protocol
        state = ClothState.from_positions(released)
        state.physics = physics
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
    material_scale: np.ndarray | None = None  # [B, 4] factors (`Simulator.draw_physics`)
    garment_size: np.ndarray | None = None  # [B, 2] garment width and height, m
    physics: TrialPhysics | None = None  # the trials' own, from those

    def __post_init__(self):
        if self.material_scale is None:
            self.material_scale = np.ones((len(self.seeds), len(MATERIAL_SCALES)))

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
        self.timed = p.release == "timed"
        self.max_frames = (
            p.hold_frames() if self.timed else int(math.ceil(p.settle_max_s / p.frame_dt_s))
        )
        self.state: ClothState | None = None
        self.pin = None
        self.targets = torch.zeros(0, 3, device=sim.device)  # [K, 3] where each pin ends
        self.lowering = torch.zeros(0, dtype=torch.long, device=sim.device)  # frames of lowering
        self.age = np.zeros(0, np.int64)  # frames simulated
        self.owner = np.zeros((0, 2), np.int64)  # (batch id, row) of each garment

    @property
    def size(self) -> int:
        return len(self.age)

    def add(self, batch_id, rows, rest_at_pin, vertex, targets, n_lower, moving=True,
            physics=None, tethers=None) -> None:  # fmt: skip
        """Garments [K] start `n_lower` frames of lowering above their pins `targets` [K, 3],
        moving down at the lowering speed (`moving`) or at rest; `physics` is
        their own, if they have one, and `tethers` [V, K] their geodesic
        distances to their pins (default: the config's garment's)."""
        p, dev = self.sim.cfg.protocol, self.sim.device
        offset = torch.zeros_like(targets)
        offset[:, 2] = torch.tensor(n_lower * p.lower_speed_m_s * p.frame_dt_s, device=dev)
        down = self.down.expand_as(rest_at_pin) if moving else None
        state = ClothState.from_positions(rest_at_pin + offset[:, None], down)
        state.physics = physics
        vertex = torch.as_tensor(vertex, device=dev)
        pin = self.sim.held_solver.pin(vertex, targets + offset, self.down.expand_as(targets),
                                       tethers)  # fmt: skip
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
        when it diverges, which would only get worse, or reaches the cap. Under
        a timed release the cap is the release: a garment that reaches it is
        released as it is, and its settle seconds are the hold time.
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
        due = self.age >= self.max_frames
        if self.timed:  # released at the hold time, static or not: a settled trial
            static = due & ~diverged
        leaving = static | diverged | due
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


def _half(x: torch.Tensor) -> np.ndarray:
    return torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0).cpu().numpy().astype(np.float16)
