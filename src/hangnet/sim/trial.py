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
flat to the release. The pins come from sim/sampling.py; the garments being
settled wait in sim/settle_pool.py's pool.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from hangnet.config import Config
from hangnet.config.trials import MATERIAL_SCALES
from hangnet.errors import HangnetError
from hangnet.sim import kernels, raycast
from hangnet.sim.backend import resolve_backend
from hangnet.sim.camera import Camera
from hangnet.sim.garment import (
    Garment,
    SizedGarments,
    build_garment,
    check_self_contact_sizes,
    garment_compliances,
    garment_sizes,
    sized_garments,
)
from hangnet.sim.phases import Dropped, Photographed, Settled
from hangnet.sim.picture import Picture
from hangnet.sim.records import STATUS_FAILED, STATUS_OK, TrialBatch, label_floor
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
from hangnet.sim.settle_pool import Pending, PhaseClock, SettlePool, settle_batches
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
        self.picture = Picture(cfg, self.camera)  # the robot and the room, if any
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
        clock = PhaseClock(timings)
        for pending in self.settle_batches(batches, clock, refill_below):
            yield pending.key, self._finish(pending, record_frames, clock)

    def settle_batches(self, batches, clock=None, refill_below=4 * kernels.LANES):
        """Lower and settle batches of trials; yields each batch's `Pending` once static.

        Garments still settling from one batch share their blocks with the
        next batch's, so lanes do not idle while a batch's last few slow
        garments settle (settled one batch at a time, a third of the settle's
        lanes would). The next batch is taken in once fewer than `refill_below`
        garments are settling, so batches may finish out of order. Where
        trials are not independent, each batch settles alone.
        """
        clock = clock or PhaseClock(None)
        pool = SettlePool(self.cfg, self.held_solver, self.device)
        if not self.trials_are_independent:
            refill_below = 1  # take the next batch only once the pool is empty

        def start(key, seeds, batch_id):
            return self._start(key, seeds, pool, batch_id)

        yield from settle_batches(batches, pool, start, refill_below, clock)

    def _start(self, key, seeds, pool: SettlePool, batch_id: int, drawn=None) -> Pending:
        """Draw a batch's pins; garments that meet the hanger on their way down join `pool`.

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
                                    pool)  # fmt: skip
        shape, pins = self.rest.placed(vertex, xyz, yaw)
        pending = Pending(
            batch_id, key, seeds, vertex, xyz, yaw, shape,
            self.rest.settle_s[vertex].astype(np.float64), self.rest.settled[vertex].copy(),
        )  # fmt: skip
        lift = first_contact_lift(
            shape, self.world, self.cfg.material.thickness_m, self.garment.max_edge_length
        )
        touching = np.flatnonzero(np.isfinite(lift))
        if len(touching):
            n_lower = lowering_frames(lift[touching], p.lower_speed_m_s * p.frame_dt_s)
            pool.add(batch_id, touching, shape[touching], vertex[touching], pins[touching],
                     n_lower)  # fmt: skip
            pending.unsettled = len(touching)
        return pending

    def _start_flat(self, batch_id, key, seeds, vertex, xyz, yaw, scales, sizes, pool):
        """Every garment of the batch joins `pool` flat, at rest, held at its pin.
        `scales` [B, 4] and `sizes` [B, 2] are the trials' factors on their
        material and their garments' sides (`draw_physics`)."""
        garments, flat, tethers = None, self.garment.rest_positions, None
        if self.cfg.randomise.varies_garment:
            garments = self.sized(sizes)
            flat, tethers = garments.flat, garments.tethers(vertex)
        shape, pins = flat_placed(flat, vertex, xyz, yaw)
        n = len(seeds)
        pending = Pending(batch_id, key, seeds, vertex, xyz, yaw, shape,
                          np.full(n, math.inf), np.zeros(n, bool), unsettled=n,
                          material_scale=scales, garment_size=sizes,
                          physics=self.physics(scales, sizes, garments))  # fmt: skip
        pool.add(batch_id, np.arange(n), shape, vertex, pins, np.zeros(n, np.int64),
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

    def _finish(self, pending: Pending, record_frames: bool, clock) -> TrialBatch:
        """Photograph the settled garments, release them, label."""
        released = pending.shape
        with clock("depth"):
            photo = self.photograph(released, pending.seeds, pending.vertex)
        with clock("drop"):
            dropped = self.drop(released, record_frames, pending.physics)
        floor, status = self.outcome(pending.settled, dropped)
        friction, thickness = self.contact_params(pending.material_scale)
        batch = TrialBatch(
            depth_mm=photo.depth_mm,
            com=dropped.com.astype(np.float32),
            floor=floor,
            pin_vertex=pending.vertex.astype(np.int32),
            pin_xyz=pending.xyz.astype(np.float32),
            pin_yaw_deg=pending.yaw.astype(np.float32),
            seed=pending.seeds.astype(np.uint64),
            status=status,
            settle_s=pending.settle_s.astype(np.float32),
            verts_release=_half(released),
            verts_final=_half(dropped.final),
            camera_pose=photo.camera_pose,
            compliance_scale=pending.material_scale[:, :2].astype(np.float32),
            friction=friction.numpy(),
            thickness_m=thickness.numpy(),
            garment_size_m=self._sizes(pending).astype(np.float32),
            background_mm=photo.background_mm,
        )
        batch.released = released  # float32 [B, V, 3], not stored: for re-drops
        if record_frames:
            batch.frames = dropped.frames  # [T, B, V, 3] float32, for tests and debugging
        return batch

    def _sizes(self, pending: Pending) -> np.ndarray:
        """The batch's garment width and height [B, 2]: its own, or the config's."""
        if pending.garment_size is not None:
            return pending.garment_size
        return self.draw_physics(None, len(pending.seeds))[1]

    def photograph(self, released: torch.Tensor, seeds: np.ndarray | None = None,
                   vertex: np.ndarray | None = None) -> Photographed:  # fmt: skip
        """Depth images of the released garments [B, V, 3] and the pose of the camera
        that took each: the config's camera; or, under `randomise` and given the
        trials' `seeds` [B], that camera moved by each trial's own draw, the
        scene ray cast again from there. Given `seeds` and the held vertex `vertex`
        [B], the config's robot holds each garment by it, and its room stands
        behind (sim/picture.py)."""
        triangles = self.garment.triangles
        moves = seeds is not None and self.cfg.randomise.moves_camera
        drawn = seeds is not None and vertex is not None and self.picture.draws
        if drawn:
            rows = torch.arange(len(released))
            held = released[rows, torch.as_tensor(np.asarray(vertex))].cpu().numpy()
        if not moves and not drawn:
            depth = self.camera.depth_mm(released, triangles, self.scene_depth)
            pose = self.camera.world_from_camera.astype(np.float32)
            return Photographed(depth, np.broadcast_to(pose, (len(released), 4, 4)).copy())
        if moves and self._scene_arrays is None:
            self._scene_arrays = raycast.scene_arrays(self.world)
        offsets = zip(*sample_camera_offsets(self.cfg, seeds)) if moves else None
        robots = self.picture.robots(seeds) if drawn else None
        depth, poses, backgrounds = [], [], []
        for k in range(len(released)):
            camera, scene = self.camera, self.scene_depth
            if moves:
                camera = self.camera.moved(*next(offsets))
                scene = camera.scene_depth_kernel(self._scene_arrays)
            garment = released[k : k + 1]
            if drawn:
                robot = robots[k] if robots else None
                image, background = self.picture.depth_mm(
                    camera, scene, garment, triangles, int(seeds[k]), held[k], robot
                )
                depth.append(image)
                backgrounds.append(background)
            else:
                depth.append(camera.depth_mm(garment, triangles, scene))
            poses.append(camera.world_from_camera.astype(np.float32))
        background = np.concatenate(backgrounds) if self.cfg.room is not None and drawn else None
        return Photographed(np.concatenate(depth), np.stack(poses), background)

    def settle(self, vertex: np.ndarray, xyz: np.ndarray, yaw_deg=None) -> Settled:
        """Garments lowered onto their pins, `vertex` [B] at `xyz` [B, 3], and held still.

        Each free-hanging shape is turned by `yaw_deg` [B] (default 0) about
        the vertical through its pin.
        """
        seeds = np.zeros(len(vertex), np.uint64)
        yaw = np.zeros(len(vertex)) if yaw_deg is None else np.asarray(yaw_deg, np.float64)
        drawn = (np.asarray(vertex), np.asarray(xyz, np.float64), yaw)
        pool = SettlePool(self.cfg, self.held_solver, self.device)
        pending = self._start(None, seeds, pool, 0, drawn=drawn)
        pool.settle(pending)
        return Settled(pending.shape, pending.settle_s, pending.settled)

    def drop(self, released: torch.Tensor, record_frames: bool = False, physics=None) -> Dropped:
        """Release the garments [B, V, 3] and track them; frame 0 is the release instant.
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
        return Dropped(com, final, exploded.cpu().numpy(), frames)

    def outcome(self, settled: np.ndarray, dropped: Dropped) -> tuple[np.ndarray, np.ndarray]:
        """(floor [B] uint8, status [B] uint8) of dropped garments: the paper's label
        (eq. 2), and STATUS_FAILED, never labelled, where a garment never got
        static (`settled` [B] False) or its drop exploded."""
        ok = np.asarray(settled, bool) & ~dropped.exploded
        status = np.where(ok, STATUS_OK, STATUS_FAILED).astype(np.uint8)
        return label_floor(dropped.com, status, self.cfg.protocol.floor_threshold_m), status


def _half(x: torch.Tensor) -> np.ndarray:
    return torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0).cpu().numpy().astype(np.float16)
