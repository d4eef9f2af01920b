"""A small dataset in the real on-disk format, whose outcome is a known function of the image.

Written through the project's DatasetWriter and split with write_split, so
training and evaluation read it exactly as they read a generated dataset.
The simulator is too slow for the model tests on 2 cores; here the garment
"hangs" iff its pin is within 0.15 m of the origin in y (|y| < 0.15, about
30 %), and the depth image shows a patch whose
column follows y, whose row follows z and whose depth follows |y|, so a CNN
can learn the label.
"""

from __future__ import annotations

import numpy as np
from conftest import tiny_config

from hangnet.config.scene import CameraConfig
from hangnet.data.layout import dataset_attrs
from hangnet.data.split import write_split
from hangnet.data.writer import DatasetWriter
from hangnet.sim.camera import Camera
from hangnet.sim.records import STATUS_FAILED, STATUS_OK, TrialBatch

N_FRAMES = 51
N_VERTICES = 49


def toy_batch(n: int, hw: tuple[int, int], seed: int, n_failed: int = 0) -> TrialBatch:
    rng = np.random.default_rng(seed)
    h, w = hw
    pin = rng.normal((0.0, 0.0, 1.5), (0.01, 0.4, 0.2), size=(n, 3)).astype(np.float32)
    # A margin around the decision boundary, so that 32 samples can be fitted exactly.
    y = np.abs(pin[:, 1])
    pin[:, 1] = np.sign(pin[:, 1]) * np.where(
        (y > 0.1) & (y < 0.2), np.where(y < 0.15, 0.1, 0.2), y
    )
    hanged = np.abs(pin[:, 1]) < 0.15
    depth = np.zeros((n, h, w), dtype=np.uint16)  # 0 = no return (background)
    for i, (_, y, z) in enumerate(pin):
        col = int(np.clip((0.5 + y / 2.0) * w, 0, w - 1))
        row = int(np.clip((0.5 - (z - 1.5) / 1.0) * h, 0, h - 1))
        near = min(1900, 600 + 1000 * abs(y))  # the patch's depth also tells |y|
        depth[i, max(0, row - h // 8) : row + h // 8, max(0, col - w // 8) : col + w // 8] = near
    start = pin - np.float32([0, 0, 0.15])
    end = np.where(hanged[:, None], np.c_[pin[:, 0], np.zeros(n), np.full(n, 0.95)],
                   np.c_[pin[:, 0], pin[:, 1], np.full(n, 0.1)]).astype(np.float32)  # fmt: skip
    s = (np.arange(N_FRAMES) / (N_FRAMES - 1))[None, :, None] ** 2
    com = (start[:, None] + (end - start)[:, None] * s).astype(np.float32)
    status = np.full(n, STATUS_OK, dtype=np.uint8)
    status[n - n_failed :] = STATUS_FAILED
    verts = np.zeros((n, N_VERTICES, 3), dtype=np.float16)
    return TrialBatch(
        depth_mm=depth, com=com, floor=(com[:, -1, 2] < 0.81).astype(np.uint8),
        pin_vertex=np.zeros(n, np.int32), pin_xyz=pin, pin_yaw_deg=np.zeros(n, np.float32),
        seed=np.arange(n, dtype=np.uint64), status=status, settle_s=np.ones(n, np.float32),
        verts_release=verts, verts_final=verts,
    )  # fmt: skip


def write_toy_dataset(path, n: int = 64, hw=(32, 32), seed: int = 0, n_failed: int = 1, split=True,
                      camera=None):  # fmt: skip
    """Write (and by default split) a toy dataset of n samples at path."""
    camera = camera or CameraConfig(width=hw[1], height=hw[0])
    cfg = tiny_config(seed=seed, camera=camera)
    attrs = dataset_attrs(cfg, Camera.from_config(cfg.camera).attrs())
    writer = DatasetWriter.open(path, cfg, n, attrs, N_VERTICES)
    chunk = cfg.generation.chunk_size
    batch = toy_batch(n, hw, seed, n_failed)
    for start in range(0, n, chunk):
        part = batch.rows(start, start + chunk)
        writer.write(start, part)
    if split:
        write_split(path, seed)
    return path
