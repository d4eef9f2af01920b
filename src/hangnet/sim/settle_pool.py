"""The settle's pool: garments of any batches lowered onto their pins and held until static.

A batch (`Pending`) waits from its pins' draw to its drop while its garments
settle in one shared pool (`SettlePool`); `settle_batches` takes batches in as
the pool empties and hands each one on once all of its garments are static,
so that the solver's blocks stay full (sim/trial.py runs the rest of the trial).
"""

from __future__ import annotations

import itertools
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from hangnet.config import Config
from hangnet.config.trials import MATERIAL_SCALES
from hangnet.sim.solver import ClothState, TrialPhysics


@dataclass
class Pending:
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


class SettlePool:
    """Garments being lowered onto their pins and held until static, from any batches.

    Each garment keeps its own clock (frames since it joined), so when it
    joined and who shares its block change nothing. `held_solver` is the
    config's solver for held garments (`make_solver(..., held=True)`).
    """

    def __init__(self, cfg: Config, held_solver, device: torch.device):
        self.cfg, self.held_solver, self.device = cfg, held_solver, device
        p = cfg.protocol
        self.down = torch.tensor([0.0, 0.0, -p.lower_speed_m_s], device=device)
        self.timed = p.release == "timed"
        self.max_frames = (
            p.hold_frames() if self.timed else int(math.ceil(p.settle_max_s / p.frame_dt_s))
        )
        self.state: ClothState | None = None
        self.pin = None
        self.targets = torch.zeros(0, 3, device=device)  # [K, 3] where each pin ends
        self.lowering = torch.zeros(0, dtype=torch.long, device=device)  # frames of lowering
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
        p, dev = self.cfg.protocol, self.device
        offset = torch.zeros_like(targets)
        offset[:, 2] = torch.tensor(n_lower * p.lower_speed_m_s * p.frame_dt_s, device=dev)
        down = self.down.expand_as(rest_at_pin) if moving else None
        state = ClothState.from_positions(rest_at_pin + offset[:, None], down)
        state.physics = physics
        vertex = torch.as_tensor(vertex, device=dev)
        pin = self.held_solver.pin(vertex, targets + offset, self.down.expand_as(targets),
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
        p, dev = self.cfg.protocol, self.device
        age = torch.as_tensor(self.age, device=dev)
        arrived = self.lowering <= age
        self.pin.velocity = torch.where(arrived[None], 0.0, self.pin.velocity)
        self.pin.target = torch.where(arrived[None], self.targets.T, self.pin.target)
        solver = self.held_solver
        speed = solver.step_frame(self.state, self.pin, p.pinned_damping_per_s).cpu().numpy()
        self.age += 1
        lowered = (self.lowering <= age + 1).cpu().numpy()
        static = (speed < p.settle_speed_m_s) & lowered
        diverged = ~np.isfinite(speed) | (speed > self.cfg.solver.max_speed_m_s)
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

    def settle(self, pending: Pending) -> None:
        """Step until the pool is empty, its garments all of `pending`'s batch."""
        while self.size:
            for _, row, positions, secs in self.step():
                pending.arrive(row, positions, secs)

    def _keep(self, rows: np.ndarray) -> None:
        index = torch.as_tensor(rows, device=self.device)
        self.state, self.pin = self.state.select(index), self.pin.select(index)
        self.targets, self.lowering = self.targets[index], self.lowering[index]
        self.age, self.owner = self.age[rows], self.owner[rows]


def settle_batches(batches, pool: SettlePool, start, refill_below: int, clock: PhaseClock):
    """Yield each batch of `batches` ((key, seeds) pairs, taken lazily) as a `Pending`
    once every one of its garments is static.

    `start(key, seeds, batch_id)` draws a batch's pins, puts the garments that
    need settling into `pool` and returns its `Pending`. The next batch is
    taken in once fewer than `refill_below` garments are settling, so batches
    may finish out of order.
    """
    waiting: dict[int, Pending] = {}
    source, exhausted, ids = iter(batches), False, itertools.count()
    while True:
        while not exhausted and pool.size < refill_below:
            item = next(source, None)
            if item is None:
                exhausted = True
            else:
                key, seeds = item
                with clock("settle"):
                    pending = start(key, seeds, next(ids))
                waiting[pending.id] = pending
        for done in [p for p in waiting.values() if p.unsettled == 0]:
            del waiting[done.id]
            yield done
        if pool.size == 0:  # so every batch taken in is done
            if exhausted:
                return
            continue
        with clock("settle"):
            for batch_id, row, positions, secs in pool.step():
                waiting[batch_id].arrive(row, positions, secs)


class PhaseClock:
    """`with clock("name"):` adds the block's wall time to timings["name"]."""

    def __init__(self, timings):
        self.timings = timings

    @contextmanager
    def __call__(self, name):
        t = time.perf_counter()
        yield
        if self.timings is not None:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t
