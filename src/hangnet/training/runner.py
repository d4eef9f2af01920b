"""Where and how a network runs in training: the device, the threads, and the
layout and precision that batches are moved to the device in."""

from __future__ import annotations

import os
from contextlib import nullcontext

import numpy as np
import torch

from hangnet.errors import HangnetError
from hangnet.sim.backend import check_device
from hangnet.training.data import Split, in_order
from hangnet.training.recipes import TrainConfig, native_bf16

# Images per pass on the CPU, training (micro_batch 0) and validation alike:
# 8 x 16 x 240 x 240 bfloat16 is 15 MB a full-resolution layer, which stays in
# cache; 32 or 64 at once spill to memory and run 1.5-1.8x slower (docs/models.md).
CPU_PIECE = 8
GPU_EVAL_BATCH = 64  # bounds the activations held at once (about 240 MB a layer at 240 x 240)


def pick_device(device: str) -> torch.device:
    if device not in ("cpu", "cuda"):
        raise HangnetError(f"--device must be cpu or cuda (got {device!r})")
    check_device(device)
    return torch.device(device)


def set_threads(threads: int | None) -> None:
    """All cores by default."""
    torch.set_num_threads(threads if threads else os.cpu_count() or 1)


class Runner:
    """Moves batches to the device in the configured layout and precision."""

    def __init__(self, net: torch.nn.Module, cfg: TrainConfig, device: torch.device):
        self.cfg, self.device = cfg, device
        on_cpu = device.type == "cpu"
        self.micro_batch = cfg.micro_batch or (CPU_PIECE if on_cpu else cfg.batch_size)
        self.eval_batch = CPU_PIECE if on_cpu else GPU_EVAL_BATCH
        self.bf16 = cfg.bf16 if cfg.bf16 is not None else native_bf16(device)
        self.net = net.to(device)
        if cfg.channels_last:
            self.net = self.net.to(memory_format=torch.channels_last)

    def __call__(self, images: np.ndarray) -> dict[str, torch.Tensor]:
        x = torch.from_numpy(np.ascontiguousarray(images))[:, None].to(self.device)
        if self.cfg.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        bf16 = torch.autocast(self.device.type, dtype=torch.bfloat16)
        with bf16 if self.bf16 else nullcontext():
            return self.net(x)

    @torch.no_grad()
    def outputs(self, split: Split) -> dict[str, torch.Tensor]:
        """Raw outputs for a whole split, in eval batches, on the CPU in float32."""
        self.net.eval()
        parts: dict[str, list] = {}
        for _, images in in_order(split):
            for start in range(0, len(images), self.eval_batch):
                for key, value in self(images[start : start + self.eval_batch]).items():
                    parts.setdefault(key, []).append(value.float().cpu())
        self.net.train()
        return {key: torch.cat(values) for key, values in parts.items()}
