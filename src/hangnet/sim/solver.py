"""A batched small-steps XPBD cloth solver on PyTorch tensors.

Method: extended position-based dynamics (Macklin et al. 2016) with one
constraint pass per substep and many substeps (Macklin et al. 2019, "Small
Steps in Physics Simulation"). Small steps converge stiff constraints far
better than extra iterations and keep the integrator symplectic Euler, so free
fall is exact to O(dt) and a resting cloth's energy cannot grow.

Layout: every trial of a batch advances in the same tensor operations. Arrays
are component-first with the batch last, x and v of shape [3, V, B]: gathering
a vertex then copies a contiguous row of B trials, and every constraint
expression vectorises over trials. (A [B, V, 3] layout is 5-10x slower on the
CPU: its size-3 inner axis defeats SIMD.)

The solver knows nothing of the trial protocol: it owns a `ClothState`, an
optional `Pin` that holds one vertex per trial on a kinematic path, and
`step_frame`, which advances one frame of substeps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from hangnet.config import Config
from hangnet.config.scene import MaterialConfig
from hangnet.errors import HangnetError
from hangnet.sim.backend import resolve_backend
from hangnet.sim.compiling import compile_dynamic
from hangnet.sim.contact import Contacts
from hangnet.sim.fused import FusedSolver
from hangnet.sim.garment import Garment, largest_garment_edge
from hangnet.sim.world import World


@dataclass
class TrialPhysics:
    """Each trial's own garment size and material, where the trials of a batch
    differ (`randomise`). Every array has the batch last."""

    # Per constraint [C, B], in the garment's colour order (`garment_compliances`):
    rest: torch.Tensor  # rest length, m
    compliance: torch.Tensor  # XPBD compliance, m/N
    mass: torch.Tensor  # [V, B] vertex masses, kg
    friction: torch.Tensor  # [B] Coulomb coefficient against the scene
    thickness: torch.Tensor  # [B] contact distance from the scene, m
    edge: torch.Tensor  # [B] the garment's longest colliding edge, m

    def select(self, rows: torch.Tensor) -> TrialPhysics:
        return TrialPhysics(*(t.index_select(-1, rows) for t in self._arrays()))

    def concat(self, other: TrialPhysics) -> TrialPhysics:
        return TrialPhysics(*(torch.cat(ts, -1) for ts in zip(self._arrays(), other._arrays())))

    def _arrays(self) -> tuple[torch.Tensor, ...]:
        return self.rest, self.compliance, self.mass, self.friction, self.thickness, self.edge


@dataclass
class ClothState:
    x: torch.Tensor  # [3, V, B] positions, m
    v: torch.Tensor  # [3, V, B] velocities, m/s
    # Each trial's own size and material, or None: the config's, shared.
    physics: TrialPhysics | None = None

    @property
    def batch(self) -> int:
        return self.x.shape[-1]

    def positions(self) -> torch.Tensor:
        """Positions as [B, V, 3]."""
        return self.x.permute(2, 1, 0)

    def com(self) -> torch.Tensor:
        """Centre of mass as the paper defines it, the mean vertex position [B, 3].

        Summed in float64: a float32 mean's rounding depends on the batch's
        width (torch vectorises across it), and a trial's CoM should not.
        """
        return self.x.double().mean(dim=1).T.float()

    def select(self, rows: torch.Tensor) -> ClothState:
        """The trials `rows` [K] of the batch, as a new state."""
        own = None if self.physics is None else self.physics.select(rows)
        return ClothState(self.x.index_select(2, rows), self.v.index_select(2, rows), own)

    def concat(self, other: ClothState) -> ClothState:
        """This batch's trials, then `other`'s."""
        own = None
        if (self.physics is None) != (other.physics is None):
            raise ValueError("cannot join trials with their own physics to trials without")
        if self.physics is not None:
            own = self.physics.concat(other.physics)
        return ClothState(torch.cat([self.x, other.x], 2), torch.cat([self.v, other.v], 2), own)

    @staticmethod
    def from_positions(positions: torch.Tensor, velocities=None) -> ClothState:
        x = positions.permute(2, 1, 0).contiguous()
        v = torch.zeros_like(x) if velocities is None else velocities.permute(2, 1, 0).contiguous()
        return ClothState(x, v)


@dataclass
class Pin:
    """One held vertex per trial, moving at a constant velocity (zero to hold still)."""

    vertex: torch.Tensor  # [B] long
    target: torch.Tensor  # [3, B] where the held vertex is now
    velocity: torch.Tensor  # [3, B]
    # Long-range attachments (Kim et al. 2012): no vertex may be farther from the
    # pin than its geodesic rest distance. Stops a hanging sheet from sagging
    # under the whole garment's weight concentrated on the pin's few edges.
    max_distance: torch.Tensor  # [V, B]

    def select(self, rows: torch.Tensor) -> Pin:
        """The pins of trials `rows` [K] of the batch."""
        return Pin(
            self.vertex[rows],
            self.target[:, rows],
            self.velocity[:, rows],
            self.max_distance[:, rows],
        )

    def concat(self, other: Pin) -> Pin:
        """This batch's pins, then `other`'s."""
        return Pin(
            torch.cat([self.vertex, other.vertex]),
            torch.cat([self.target, other.target], 1),
            torch.cat([self.velocity, other.velocity], 1),
            torch.cat([self.max_distance, other.max_distance], 1),
        )


class Solver:
    def __init__(
        self,
        garment: Garment,
        world: World,
        material: MaterialConfig,
        frame_dt: float,
        substeps: int,
        compile: bool = False,
        backend: str = "auto",
        max_edge_length: float | None = None,
    ):
        """`max_edge_length`: the longest edge of any trial's garment, where trials
        have their own size (`TrialPhysics`); the garment's by default."""
        self.garment = garment
        self.world = world
        self.frame_dt = frame_dt
        self.substeps = substeps
        self.dt = frame_dt / substeps
        self.damping_per_s = material.damping_per_s
        self.mass = garment.mass[:, None]  # [V, 1]
        self.inv_mass = 1.0 / self.mass
        self.gravity = world.gravity
        # Per colour: vertex indices, rest lengths and XPBD's alpha / dt^2, as [K, 1].
        self.colors = [
            (c.i, c.j, c.rest[:, None], c.compliance[:, None] / self.dt**2) for c in garment.colors
        ]
        self.contacts = Contacts(garment, world, material)
        self.collides = not world.empty  # a plain bool: torch.compile cannot test tuples
        # Contact candidates are found every `refresh` substeps, with a margin
        # for how far a vertex can move in that time. The margin grows with the
        # interval, and the narrow phase's cost with the margin: at 96 substeps
        # a search every 8 (3.5 ms) makes a drop substep 1.5x faster than every
        # 24, with bit-identical results (every 6: no faster; docs/decisions.md).
        self.refresh = max(1, substeps // 12)
        self.backend = resolve_backend(backend, garment.mass.device.type)
        if material.self_collision_m > 0 and self.backend != "fused":
            raise HangnetError(
                "material.self_collision_m runs in the fused CPU solver only: "
                "use --device cpu (backend auto or fused), or set it to 0"
            )
        self.fused = (
            FusedSolver(garment, world, material, self.colors, self.dt, max_edge_length)
            if self.backend == "fused"
            else None
        )
        # torch.compile fuses the dense part of a substep (integration, the
        # constraint pass, the tethers) and each contact kernel into a few
        # loops: 2-3x faster than eager, which is memory-bound at one pass over
        # the arrays per operation. dynamic=True gives one kernel for every
        # batch and candidate count, so shrinking batches do not recompile.
        self._predict = self._predict_eager
        if compile and self.backend == "torch":
            self._predict = compile_dynamic(self._predict_eager, lambda x, *_: x.shape[-1])
            self.contacts.compile()

    # --- public API ----------------------------------------------------------

    def rest_state(self, batch: int) -> ClothState:
        x = self.garment.rest_positions.T[:, :, None].expand(3, -1, batch).contiguous()
        return ClothState(x, torch.zeros_like(x))

    def pin(self, vertex: torch.Tensor, target: torch.Tensor, velocity=None, tether=None) -> Pin:
        """Hold `vertex` [B] at `target` [B, 3], moving at `velocity` [B, 3]; `tether`
        [V, B] is each trial's geodesic distances to its pin (default: the garment's)."""
        velocity = torch.zeros_like(target) if velocity is None else velocity
        tether = self.garment.geodesic[:, vertex] if tether is None else tether
        return Pin(vertex, target.T.contiguous(), velocity.T.contiguous(), tether)

    def step_frame(self, state: ClothState, pin: Pin | None = None, pinned_damping: float = 0.0):
        """Advance one frame of substeps in place.

        Returns each trial's largest vertex speed averaged over the frame [B]:
        displacement over frame time, as a camera at the frame rate would see
        it. (The last substep's velocity also carries the solver's sub-frame
        jitter, about 1e-5 m per substep.)
        """
        w = self._inverse_masses(state, pin)
        keep = math.exp(-pinned_damping * self.dt)
        damping = 1.0 - math.exp(-self.damping_per_s * self.frame_dt)
        if self.backend == "fused":  # moves x in place, and damps in the kernel
            x_start = state.x.clone()
            own = None if state.physics is None else self._own_physics(state.physics)
            self.fused.step_frame(state, w, pin, keep, self.substeps, self.refresh, damping, own)
        else:  # makes new tensors
            if state.physics is not None:
                raise HangnetError(
                    "trials with their own size or material run in the fused CPU solver "
                    "only: use --device cpu, or leave randomise's garment and material "
                    "scales at (1, 1)"
                )
            x_start = state.x
            self._step_frame_torch(state, w, pin, keep)
            if damping > 0:
                damp_deformation(state, self.mass, damping)
        moved = state.x - x_start
        return (moved * moved).sum(0).amax(0).sqrt() / self.frame_dt

    def _step_frame_torch(self, state: ClothState, w, pin: Pin | None, keep: float) -> None:
        x, v = state.x, state.v
        for k in range(self.substeps):
            if k % self.refresh == 0:
                near = self.contacts.find(x, v, w, self.refresh * self.dt)
            if pin is None:
                x, v = self._substep(x, v, w, near)
            else:
                x, v, pin.target = self._substep(
                    x,
                    v,
                    w,
                    near,
                    pin.vertex,
                    pin.target.contiguous(),
                    pin.velocity,
                    pin.max_distance,
                    keep,
                )
        state.x, state.v = x, v

    def energy(self, state: ClothState) -> torch.Tensor:
        """Kinetic plus gravitational energy per trial [B], J."""
        kinetic = 0.5 * (self.mass * (state.v * state.v).sum(0)).sum(0)
        height = sum(state.x[k] * self.gravity[k] for k in range(3))
        return kinetic - (self.mass * height).sum(0)

    # --- one substep ---------------------------------------------------------

    def _own_physics(self, physics: TrialPhysics) -> dict:
        """A trial's own physics as the fused kernels take it (`FusedSolver.step_frame`)."""
        return {
            "rest": physics.rest.numpy(),
            # The same division as self.colors' alphas, so a trial's own equal the
            # alphas of a garment built with its material, bit for bit.
            "alpha": (physics.compliance / self.dt**2).numpy(),
            "mass": physics.mass.numpy(),
            "friction": physics.friction.numpy(),
            "thickness": physics.thickness.numpy(),
            "edge": physics.edge.numpy(),
        }

    def _inverse_masses(self, state: ClothState, pin: Pin | None) -> torch.Tensor:
        batch = state.batch
        if state.physics is None:
            w = self.inv_mass.expand(-1, batch).clone()
        else:  # the same division as self.inv_mass's
            w = 1.0 / state.physics.mass
        if pin is not None:
            w[pin.vertex, torch.arange(batch, device=w.device)] = 0.0  # kinematic: infinite mass
        return w

    def _substep(
        self,
        x,
        v,
        w,
        near,
        pin_vertex=None,
        target=None,
        pin_velocity=None,
        tether=None,
        keep=1.0,
    ):
        x_prev = x
        x, target = self._predict(x, v, w, pin_vertex, target, pin_velocity, tether, keep)
        if self.collides:
            x = self.contacts.collide(x, x_prev, w, near)
        v = (x - x_prev) / self.dt
        return (x, v) if pin_vertex is None else (x, v, target)

    def _predict_eager(self, x, v, w, pin_vertex, target, pin_velocity, tether, keep):
        """Positions after gravity, the pin, one constraint pass and the tethers."""
        dt = self.dt
        x_prev = x
        v = v + torch.tensor(self.gravity, dtype=x.dtype, device=x.device).reshape(3, 1, 1) * dt
        if pin_vertex is not None:
            # Decay motion relative to the pin only, so a moving pin feels no drag.
            v = pin_velocity[:, None] + (v - pin_velocity[:, None]) * keep
            v = _hold_yaw(x_prev, v, target, self.mass)
            target = target + pin_velocity * dt
        x = x_prev + v * dt
        if pin_vertex is not None:
            x = x.clone()
            x[:, pin_vertex, torch.arange(x.shape[-1], device=x.device)] = target
        x = self._project_distances(x, w)
        if pin_vertex is not None:
            x = _project_tethers(x, target, tether)
        return x, target

    def _project_distances(self, x, w):
        """One Gauss-Seidel pass of XPBD distance constraints, a colour at a time.

        No two constraints of a colour share a vertex, so a colour's corrections
        are written with plain indexed stores.
        """
        x = x.clone()
        for i, j, rest, alpha in self.colors:
            # index_select/index_copy_: plain x[:, i] indexing is ~8x slower on the CPU.
            xi, xj = x.index_select(1, i), x.index_select(1, j)
            wi, wj = w.index_select(0, i), w.index_select(0, j)
            d = xi - xj
            length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
            # With one pass per substep the Lagrange multiplier starts at zero.
            dlam = (rest - length) / (wi + wj + alpha).clamp_min(1e-12)
            scale = dlam / length.clamp_min(1e-9)
            x.index_copy_(1, i, xi + (wi * scale) * d)
            x.index_copy_(1, j, xj - (wj * scale) * d)
        return x


def make_solver(
    cfg: Config, garment: Garment, world: World, held: bool, compile: bool, backend: str = "auto"
) -> Solver:
    """The solver for the free drop, or the one for a held garment."""
    substeps = cfg.solver.held_substeps_per_frame if held else cfg.solver.substeps_per_frame
    frame_dt = cfg.protocol.frame_dt_s
    edge = None
    if cfg.randomise.varies_garment:
        r = cfg.randomise
        edge = largest_garment_edge(garment, cfg.garment, r.garment_size_scale,
                                    r.garment_aspect_scale)  # fmt: skip
        edge = max(edge, garment.max_edge_length)
    return Solver(garment, world, cfg.material, frame_dt, substeps, compile, backend=backend,
                  max_edge_length=edge)  # fmt: skip


def _hold_yaw(x, v, pivot, mass):
    """Remove the spin about the vertical through the pin: a pinch grip resists it.

    A garment hanging from one point has no restoring force about that axis,
    so without this the solver's tiny Gauss-Seidel ordering torques keep a
    held garment turning slowly forever and it never becomes static.
    """
    rx, ry = x[0] - pivot[0], x[1] - pivot[1]
    spin = (mass * (rx * v[1] - ry * v[0])).sum(0) / (mass * (rx * rx + ry * ry)).sum(0).clamp_min(
        1e-12
    )
    return torch.stack([v[0] + spin * ry, v[1] - spin * rx, v[2]])


def _project_tethers(x, target, max_distance):
    r = x - target[:, None]
    dist = (r * r).sum(0).sqrt()
    excess = (dist - max_distance).clamp_min(0.0)
    return x - (excess / dist.clamp_min(1e-9)) * r


def damp_deformation(state: ClothState, mass: torch.Tensor, fraction: float) -> None:
    """Remove `fraction` of each vertex's velocity relative to the rigid motion.

    Rigid motion (translation plus rotation, Mueller et al. 2007) is kept, so
    damping never slows free fall or a free spin. mass is [V, 1].
    """
    total = mass.sum()
    xc = (mass * state.x).sum(1, keepdim=True) / total  # [3, 1, B]
    vc = (mass * state.v).sum(1, keepdim=True) / total
    r = state.x - xc
    momentum = (mass * torch.cross(r, state.v - vc, dim=0)).sum(1)  # [3, B]
    rr = (r * r).sum(0)  # [V, B]
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    outer = torch.einsum("ivb,jvb->bij", mass * r, r)
    inertia = eye * (mass * rr).sum(0)[:, None, None] - outer + 1e-9 * eye
    omega = torch.linalg.solve(inertia, momentum.T).T  # [3, B]
    v_rigid = vc + torch.cross(omega[:, None].expand_as(r), r, dim=0)
    state.v = state.v - fraction * (state.v - v_rigid)
