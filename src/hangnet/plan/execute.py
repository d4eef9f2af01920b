"""Carrying out a release in the simulator: bring the garment there, let it settle,
photograph it, let go, and see whether it hangs.

A robot never lets go exactly where it aimed: each executed release is the
planned point plus Gaussian placement noise, drawn from the trial's own
stream, so that every planner meets the same noise on the same trial.
"""

from __future__ import annotations

import numpy as np
import torch

from hangnet.data.records import STATUS_FAILED, STATUS_OK, label_floor
from hangnet.sim.trial import Simulator

# Independent of the streams that draw pins and re-drop noise.
PLACEMENT_STREAM = 0x706C_616E


def placement_noise(seed: int, trial: int, sigma_m: float, copies: int = 1,
                    stream: int = PLACEMENT_STREAM) -> np.ndarray:  # fmt: skip
    """Offsets [copies, 3] (metres) of trial `trial`'s executed releases; another
    `stream` gives offsets independent of these."""
    rng = np.random.default_rng([int(seed), int(stream), int(trial)])
    return rng.standard_normal((copies, 3)) * sigma_m


def settle_at(sim: Simulator, vertex: np.ndarray, xyz: np.ndarray):
    """Garments held by `vertex` [N] brought to `xyz` [N, 3] and settled:
    (positions [N, V, 3], settled [N] bool)."""
    released, _, settled = sim.settle(np.asarray(vertex, np.int64), np.asarray(xyz, np.float64))
    return released, np.asarray(settled, bool)


def photograph(sim: Simulator, released: torch.Tensor) -> np.ndarray:
    """The depth images [N, H, W] (uint16 mm) of settled garments, as the dataset stores them."""
    return sim.camera.depth_mm(released, sim.garment.triangles, sim.scene_depth)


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
        released, settled = settle_at(sim, vertex[part], xyz[part])
        _, _, floor[part], status[part] = drop_and_label(sim, released, settled)
    return floor, status


def drop_and_label(sim: Simulator, released: torch.Tensor, settled: np.ndarray):
    """Let go of settled garments [N, V, 3] and label them (eq. 2): (com [N, T, 3],
    final positions [N, V, 3], floor [N] uint8, status [N] uint8). A garment that
    never got still (`settled` False) or exploded is STATUS_FAILED and never labelled."""
    com, final, exploded, _ = sim.drop(released)
    status = np.where(np.asarray(settled, bool) & ~exploded, STATUS_OK, STATUS_FAILED)
    status = status.astype(np.uint8)
    return com, final, label_floor(com, status, sim.cfg.protocol.floor_threshold_m), status
