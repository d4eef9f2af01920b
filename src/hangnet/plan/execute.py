"""Carrying out a release in the simulator: bring the garment there, let it settle,
photograph it, let go, and see whether it hangs.

A robot never lets go exactly where it aimed: each executed release is the
planned point plus Gaussian placement noise, drawn from the trial's own
stream, so that every planner meets the same noise on the same trial.
"""

from __future__ import annotations

import numpy as np
import torch

from hangnet.sim.phases import Settled
from hangnet.sim.records import STATUS_OK, TrialBatch
from hangnet.sim.trial import Simulator

# Independent of the streams that draw pins and re-drop noise.
PLACEMENT_STREAM = 0x706C_616E


def placement_noise(seed: int, trial: int, sigma_m: float, copies: int = 1,
                    stream: int = PLACEMENT_STREAM) -> np.ndarray:  # fmt: skip
    """Offsets [copies, 3] (metres) of trial `trial`'s executed releases; another
    `stream` gives offsets independent of these."""
    rng = np.random.default_rng([int(seed), int(stream), int(trial)])
    return rng.standard_normal((copies, 3)) * sigma_m


def settle_at(sim: Simulator, vertex: np.ndarray, xyz: np.ndarray) -> Settled:
    """Garments held by `vertex` [N] brought to `xyz` [N, 3] and settled."""
    return sim.settle(np.asarray(vertex, np.int64), np.asarray(xyz, np.float64))


def photograph(sim: Simulator, released: torch.Tensor, vertex=None, seeds=None) -> np.ndarray:
    """The depth images [N, H, W] (uint16 mm) of settled garments [N, V, 3], taken by the
    config's camera, as the dataset stores them. Given the held `vertex` [N] and the
    trials' `seeds` [N], the config's robot holds each one and its room stands behind
    (a config without them: the same images)."""
    if vertex is None or seeds is None or not sim.picture.draws:
        return sim.photograph(released).depth_mm
    return sim.photograph(released, np.asarray(seeds), vertex).depth_mm


def hanged(floor: np.ndarray, status: np.ndarray) -> np.ndarray:
    """bool: releases that settled, dropped without failing, and hung (eq. 2)."""
    return (status == STATUS_OK) & (floor == 0)


def simulate_releases(sim: Simulator, vertex, xyz, batch: int = 256):
    """Settle and drop garments held by `vertex` [N] at `xyz` [N, 3]; label them (eq. 2).

    Returns (floor [N] uint8, status [N] uint8): a garment that never got
    static or exploded is STATUS_FAILED and never labelled.
    """
    vertex, xyz = np.asarray(vertex, np.int64), np.asarray(xyz, np.float64)
    floor = np.zeros(len(vertex), np.uint8)
    status = np.zeros(len(vertex), np.uint8)
    for lo in range(0, len(vertex), batch):
        part = slice(lo, lo + batch)
        floor[part], status[part] = drop_and_label(sim, settle_at(sim, vertex[part], xyz[part]))
    return floor, status


def drop_and_label(sim: Simulator, settled: Settled) -> tuple[np.ndarray, np.ndarray]:
    """Let go of settled garments and label them (eq. 2): (floor [N] uint8, status [N]
    uint8). A garment that never got still or exploded is STATUS_FAILED and never
    labelled."""
    return sim.outcome(settled.settled, sim.drop(settled.positions))


def trials_at(sim: Simulator, vertex: np.ndarray, xyz: np.ndarray, seeds: np.ndarray) -> TrialBatch:
    """Trials held where a planner chose, `vertex` [B] at `xyz` [B, 3], unturned:
    settled, photographed by the config's camera, let go and labelled.
    `seeds` [B] are kept as the trials' seeds; the material and garment are
    the config's (the batch leaves their columns to it)."""
    settled = sim.settle(vertex, xyz)
    released = settled.positions
    depth = photograph(sim, released, vertex, seeds)
    dropped = sim.drop(released)
    floor, status = sim.outcome(settled.settled, dropped)
    # float16 as they are, a failed garment's non-finite vertices too: the bytes
    # a views dataset (plan/views.py) holds, so that one resumes as it began.
    return TrialBatch(
        depth_mm=depth,
        com=dropped.com.astype(np.float32),
        floor=floor,
        pin_vertex=np.asarray(vertex).astype(np.int32),
        pin_xyz=np.asarray(xyz).astype(np.float32),
        pin_yaw_deg=np.zeros(len(vertex), np.float32),
        seed=np.asarray(seeds).astype(np.uint64),
        status=status,
        settle_s=np.asarray(settled.settle_s, np.float32),
        verts_release=released.cpu().numpy().astype(np.float16),
        verts_final=dropped.final.cpu().numpy().astype(np.float16),
    )
