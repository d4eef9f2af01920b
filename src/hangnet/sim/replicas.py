"""Released garments dropped again, perturbed: how certain is each outcome?

The drop is chaotic: moving every vertex of a released garment by a
millimetre changes the label of some drops. `replicate_outcomes` drops K
copies of each released garment, each with its own Gaussian noise of sigma
on every vertex, and counts how many end on the floor. The fraction is the
outcome's own probability (`p_floor_sim` in the dataset), and its majority
is the best any predictor that knows the garment to within sigma can do.

A copy stops as soon as its outcome is known, which makes a re-drop about
twice as fast as the protocol's 51 frames (most garments land within half a
second). Nothing but gravity puts energy into a dropped garment, and contact
and damping only take it out, so its (mass-weighted) centre of mass can
never rise above

    h = z_com + kinetic energy / (M g).

A copy is on the floor for good once every vertex is below the floor
threshold (so the label's unweighted vertex mean is too, and nothing holds
the garment up there) and h is below it by `DECIDED_MARGIN_M`. The margin
covers what XPBD's projections may add and the gap between the weighted and
unweighted means, both bounded on whole drops by tests. Otherwise a copy
runs to the last frame and is labelled as the paper labels it (eq. 2).

Copies of all garments share the solver's blocks: a pool of `capacity` lanes
is refilled as copies leave. On the CPU trials are independent bit for bit
(`Simulator.trials_are_independent`), so a copy's outcome depends only on
its garment, its seed and its replica number, never on the pool.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import torch

from hangnet.sim.solver import ClothState, TrialPhysics

# Independent of the streams a trial draws its pin from (sim/trial.py).
NOISE_STREAM = 0x7265_7369
# Energy the solver may add to a garment below the threshold, as a height: at
# most 4.5 cm over 1,023 full paper drops (docs/simulator.md), twice that here.
# Checked on whole drops by tests/test_resim.py.
DECIDED_MARGIN_M = 0.10
FLOOR, HANGED, FAILED = 1, 0, 2


def replica_noise(seed: int, replica: int, n_vertices: int, sigma_m: float) -> np.ndarray:
    """The offset [V, 3] (float32, metres) of copy `replica` of the sample with `seed`."""
    rng = np.random.default_rng([int(seed), NOISE_STREAM, int(replica)])
    return (rng.standard_normal((n_vertices, 3)) * sigma_m).astype(np.float32)


@dataclass
class Outcomes:
    """Per garment: copies that ended on the floor, and copies that ran without failing."""

    floor: np.ndarray  # int64 [B]
    ok: np.ndarray  # int64 [B]
    lane_frames: int  # frames simulated, summed over copies (the cost)
    # With trajectories: the ok copies' CoM, mean and spread (std) per frame [B, T, 3].
    com_mean: np.ndarray | None = None
    com_std: np.ndarray | None = None

    @property
    def p_floor(self) -> np.ndarray:
        """float32 [B]: floor / ok, NaN where no copy ran."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.ok > 0, self.floor / self.ok, np.nan).astype(np.float32)


def replicate_outcomes(
    sim,
    released: torch.Tensor,
    seeds: np.ndarray,
    k: int,
    sigma_m: float,
    which: np.ndarray | None = None,
    capacity: int = 256,
    trajectories: bool = False,
    physics: TrialPhysics | None = None,
) -> Outcomes:
    """Drop K perturbed copies of each released garment [B, V, 3]; count the outcomes.

    `which` [B] bool picks the garments to drop (the others get no copies:
    failed trials). Copy r of garment b starts at rest from released[b] plus
    `replica_noise(seeds[b], r, V, sigma_m)`. With `trajectories`, every copy
    runs all frames and the mean and spread of the copies' CoM are kept.
    `physics` gives each garment its own size and material (`Simulator.physics`).
    """
    n, n_vertices = len(seeds), released.shape[1]
    which = np.ones(n, bool) if which is None else np.asarray(which, bool)
    floor, ok = np.zeros(n, np.int64), np.zeros(n, np.int64)
    frames = sim.cfg.protocol.n_frames
    sums = np.zeros((2, n, frames, 3)) if trajectories else None  # sum, sum of squares
    copies = iter([(b, r) for b in np.flatnonzero(which) for r in range(k)])
    pool = _Dropping(sim, trajectories)
    lane_frames = 0
    while True:
        taken = list(itertools.islice(copies, max(capacity - pool.size, 0)))
        if taken:
            rows = np.array([b for b, _ in taken])
            noise = np.stack([replica_noise(seeds[b], r, n_vertices, sigma_m) for b, r in taken])
            own = None if physics is None else physics.select(torch.as_tensor(rows))
            pool.add(rows, released[rows] + torch.from_numpy(noise).to(released.device), own)
        if pool.size == 0:
            return _outcomes(floor, ok, lane_frames, sums)
        lane_frames += pool.size
        for b, outcome, track in pool.step():
            ok[b] += outcome != FAILED
            floor[b] += outcome == FLOOR
            if sums is not None and outcome != FAILED:
                sums[0, b] += track
                sums[1, b] += track * track


def _outcomes(floor, ok, lane_frames, sums) -> Outcomes:
    if sums is None:
        return Outcomes(floor, ok, lane_frames)
    with np.errstate(invalid="ignore", divide="ignore"):
        count = ok[:, None, None].astype(np.float64)
        mean = sums[0] / count
        std = np.sqrt(np.maximum(sums[1] / count - mean * mean, 0.0))
    return Outcomes(floor, ok, lane_frames, mean.astype(np.float32), std.astype(np.float32))


class _Dropping:
    """Copies being dropped, each with its own clock (frames since release).

    With `trajectories` every copy runs to the last frame (no early stop) and
    its CoM is kept per frame; without, no track is kept at all.
    """

    def __init__(self, sim, trajectories: bool = False):
        self.sim, self.trajectories = sim, trajectories
        p, solver = sim.cfg.protocol, sim.solver
        self.last_frame = p.n_frames - 1
        self.threshold = p.floor_threshold_m
        # The shared masses serve copies of resized garments too: a garment's
        # masses are these times one factor (its area's), which cancels in
        # `reachable_height`'s energy over weight and in its centre of mass.
        self.mass = solver.mass.double()  # [V, 1]
        self.weight = float(self.mass.sum()) * math.hypot(*sim.world.gravity)  # M g, newtons
        self.max_speed = sim.cfg.solver.max_speed_m_s
        self.state: ClothState | None = None
        self.owner = np.zeros(0, np.int64)
        self.age = np.zeros(0, np.int64)
        self.track = np.zeros((0, p.n_frames if trajectories else 0, 3))  # CoM per frame

    @property
    def size(self) -> int:
        return len(self.owner)

    def add(self, owners: np.ndarray, positions: torch.Tensor, physics=None) -> None:
        state = ClothState.from_positions(positions)
        state.physics = physics
        self.state = state if self.state is None else self.state.concat(state)
        self.owner = np.concatenate([self.owner, owners])
        self.age = np.concatenate([self.age, np.zeros(len(owners), np.int64)])
        track = np.zeros((len(owners), *self.track.shape[1:]))
        if self.trajectories:
            track[:, 0] = state.com().cpu().numpy()
        self.track = np.concatenate([self.track, track])

    def step(self) -> list[tuple[int, int, np.ndarray]]:
        """One frame; returns (garment, outcome, CoM per frame) for each copy whose
        outcome is now known."""
        speed = self.sim.solver.step_frame(self.state).cpu().numpy()
        self.age += 1
        com = self.state.com().cpu().numpy()
        if self.trajectories:
            self.track[np.arange(self.size), self.age] = com
        failed = ~np.isfinite(speed) | (speed > self.max_speed)
        landed = np.zeros(self.size, bool) if self.trajectories else self.landed()
        last = self.age >= self.last_frame
        leaving = failed | landed | last
        if not leaving.any():
            return []
        floor = landed | (com[:, 2] < self.threshold)  # eq. 2 at the last frame
        outcome = np.where(failed, FAILED, np.where(floor, FLOOR, HANGED))
        out = [
            (int(self.owner[i]), int(outcome[i]), self.track[i]) for i in np.flatnonzero(leaving)
        ]
        keep = np.flatnonzero(~leaving)
        self.state = self.state.select(torch.as_tensor(keep, device=self.state.x.device))
        self.owner, self.age, self.track = self.owner[keep], self.age[keep], self.track[keep]
        return out

    def landed(self) -> np.ndarray:
        """[B] bool: copies that can no longer end above the floor threshold."""
        below = (self.state.x[2].amax(0) < self.threshold).cpu().numpy()
        return below & (
            reachable_height(self.state, self.mass, self.weight) < self.threshold - DECIDED_MARGIN_M
        )


def reachable_height(state: ClothState, mass: torch.Tensor, weight: float) -> np.ndarray:
    """[B] the highest the centre of mass could rise on its kinetic energy, metres.

    `mass` [V, 1] float64; `weight` = M g in newtons.
    """
    x, v = state.x.double(), state.v.double()  # [3, V, B]
    kinetic = 0.5 * (mass * (v * v).sum(0)).sum(0)
    com_z = (mass * x[2]).sum(0) / mass.sum()
    return (com_z + kinetic / weight).cpu().numpy()
