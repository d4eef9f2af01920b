"""HANGres (the res recipe): training images/s, the recipe's projected time, latency.

    .venv/bin/python benchmarks/hangres_throughput.py [--steps 20] [--threads 0]
        [--dataset data/paper.zarr --limit 8192] [--train 85432 --epochs 12]

Times the trainer's step (`batch_gradient` over a batch of 64 random images,
then fused AdamW and the one-cycle schedule) as `hangnet train --recipe res`
runs it, and batch-1 prediction through `Model.predict_preprocessed`
(float32, the image and its mirror: two passes). With `--dataset`, it also
runs the real trainer for one epoch on the first `--limit` training samples,
streamed from Zarr, validation included. The issue's goals are printed as
ratios (above 1: met): the recipe's run (`--epochs` over `--train` images) in
60 minutes, and batch-1 inference in 10 ms.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import numpy as np
import torch

from hangnet.models.files import Model
from hangnet.models.res import HANGres
from hangnet.presets import preset
from hangnet.sim.camera import Camera
from hangnet.training.checkpoint import make_optimizer, make_schedule
from hangnet.training.data import ArrayImages, Split
from hangnet.training.loop import batch_gradient, train
from hangnet.training.recipes import TrainConfig
from hangnet.training.runner import Runner

GOAL_TRAIN_S = 60 * 60
GOAL_LATENCY_S = 0.010


def camera() -> dict:
    return Camera.from_config(preset("paper-text").camera).attrs()


def step_rate(cfg: TrainConfig, steps: int) -> float:
    torch.manual_seed(0)
    net = HANGres((240, 240), camera(), cfg.width, cfg.crop, cfg.downsample, mirror=True)
    run = Runner(net, cfg, torch.device("cpu"))
    opt = make_optimizer(run.net, cfg)
    sched = make_schedule(opt, cfg, steps + 2)
    rng = np.random.default_rng(0)
    n = cfg.batch_size
    images = (0.6 + 0.3 * rng.random((n, 240, 240))).astype(np.float32)
    com = rng.random((n, 51, 3), dtype=np.float32)
    split = Split(np.arange(n), ArrayImages(images), (rng.random(n) < 0.78).astype(np.uint8),
                  com, com[:, 0])  # fmt: skip
    idx = np.arange(n)

    def step():
        opt.zero_grad(set_to_none=True)
        mirrored = rng.random(n) < 0.5
        batch_gradient(run, split, cfg, (1.0, 1.0), idx, images, mirrored)
        opt.step()
        sched.step()

    step()
    step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * n / (time.perf_counter() - t0)


def latency_s(cfg: TrainConfig, repeats: int = 30) -> float:
    torch.manual_seed(0)
    net = HANGres((240, 240), camera(), cfg.width, cfg.crop, cfg.downsample, mirror=True)
    model = Model(net, {"task": "multi", "input_hw": [240, 240], "architecture": "HANGres"}, "-")
    image = np.full((1, 240, 240), 0.75, np.float32)
    times = []
    for i in range(repeats + 5):
        t0 = time.perf_counter()
        model.predict_preprocessed(image)
        if i >= 5:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--threads", type=int, default=0, help="CPU threads (0: all cores)")
    parser.add_argument("--dataset", default=None, help="a split dataset for the real trainer")
    parser.add_argument("--limit", type=int, default=8192, help="training samples for it")
    parser.add_argument("--train", type=int, default=85_432, help="the recipe run's train size")
    parser.add_argument("--epochs", type=int, default=None, help="its epochs (the recipe's)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    cfg = TrainConfig.for_task("multi", "res", epochs=args.epochs)
    print(f"HANGres, width {cfg.width}, crop {cfg.crop}, downsample {cfg.downsample}, "
          f"batch {cfg.batch_size}, {torch.get_num_threads()} threads, "
          f"torch {torch.__version__}")  # fmt: skip
    rate = step_rate(cfg, args.steps)
    run_s = cfg.epochs * args.train / rate
    print(f"training step: {rate:.1f} img/s; {cfg.epochs} epochs of {args.train:,} images: "
          f"{run_s / 60:.1f} min, goal ratio {GOAL_TRAIN_S / run_s:.2f}")  # fmt: skip
    if args.dataset:
        epoch_cfg = TrainConfig.for_task("multi", "res", epochs=1, train_limit=args.limit)
        records = []
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            train(args.dataset, out, epoch_cfg, threads=args.threads or None, progress=False,
                  on_epoch_end=records.append)  # fmt: skip
            wall = time.perf_counter() - t0
        streamed = records[0]["images_per_s"]
        run_s = cfg.epochs * args.train / streamed
        print(f"real trainer, 1 epoch of {args.limit:,} streamed from {args.dataset}: "
              f"{streamed:.1f} img/s while training, {wall:.0f} s with loading and validation; "
              f"{cfg.epochs} epochs of {args.train:,}: {run_s / 60:.1f} min, goal ratio "
              f"{GOAL_TRAIN_S / run_s:.2f}")  # fmt: skip
    b1 = latency_s(cfg)
    print(f"batch-1 prediction (float32, with its mirror): {b1 * 1e3:.2f} ms, goal ratio "
          f"{GOAL_LATENCY_S / b1:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
