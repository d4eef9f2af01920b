"""What each phase of a trial hands on: named results of `Simulator.settle`,
`photograph` and `drop` (sim/trial.py), for the trial itself and for callers
that run the phases one by one (plan/execute.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class Settled:
    """Garments lowered onto their pins and held until static (`Simulator.settle`)."""

    positions: torch.Tensor  # [B, V, 3] float32, at the release
    settle_s: np.ndarray  # [B] seconds simulated until static (inf: never)
    settled: np.ndarray  # [B] bool: got static; the others are failed trials


@dataclass(frozen=True)
class Photographed:
    """Depth images of released garments (`Simulator.photograph`)."""

    depth_mm: np.ndarray  # [B, H, W] uint16 mm
    camera_pose: np.ndarray  # [B, 4, 4] float32: world from camera, the camera that took each
    # [B, H, W] uint16 mm: the scene and the room without garment or robot; None: no room.
    background_mm: np.ndarray | None = None


@dataclass(frozen=True)
class Dropped:
    """Garments let go and tracked (`Simulator.drop`); frame 0 is the release."""

    com: np.ndarray  # [B, T, 3] centre of mass per frame
    final: torch.Tensor  # [B, V, 3] positions at the last frame
    exploded: np.ndarray  # [B] bool: diverged, or faster than solver.max_speed_m_s
    frames: np.ndarray | None = None  # [T, B, V, 3] float32, with record_frames
