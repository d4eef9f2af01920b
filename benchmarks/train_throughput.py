"""Training throughput and inference latency of HANGnet_classify at 240 x 240.

    .venv/bin/python benchmarks/train_throughput.py [--steps 10] [--threads 0]
        [--device auto|cpu|cuda] [--variants ...] [--micro-batches 32 8] [--compile]
        [--fit-epochs 1]

Times the trainer's step (`batch_gradient`: forward, weighted BCE + the L2
term, backward; then Adam) at batch 32 on random images (speed does not depend on the pixels), in
four variants: float32 NCHW, channels-last, bfloat16 autocast, and both, and
for each micro-batch size: the batch's gradient summed over passes of that
many images, as `hangnet train --micro-batch` does. Then inference latency at
batch 1 and 64. The issue's goals are printed as ratios (goal / measured time;
above 1 means the goal is met):
  - 10 epochs of 9,600 images in under 15 minutes (107 images/s);
  - batch-1 inference under 10 ms.
bf16 also reports how far its P(floor) strays from float32 for the same weights.

`--fit-epochs N` then runs the real trainer (`hangnet.training.loop.fit`, its
defaults, validation and checkpoints included) for N epochs on 9,600 training
and 2,400 validation images of random pixels, and projects 10 epochs from it.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

from hangnet.models.nets import HANGnetClassify
from hangnet.training.data import ArrayImages, LoadedData, Split
from hangnet.training.loop import batch_gradient, fit
from hangnet.training.recipes import TrainConfig
from hangnet.training.runner import Runner

HW = (240, 240)
GOAL_TRAIN_S = 15 * 60  # for 10 epochs of 9,600 images
GOAL_IMAGES = 10 * 9600
GOAL_LATENCY_S = 0.010
VARIANTS = {"fp32": (False, False), "channels_last": (True, False), "bf16": (False, True),
            "channels_last+bf16": (True, True)}  # fmt: skip


def prepare(x: torch.Tensor, net: torch.nn.Module, channels_last: bool, device: str):
    net = net.to(device)
    x = x.to(device)
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    return net, x


def sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def train_images_per_s(
    variant: str, device: str, steps: int, micro: int, batch: int = 32, compile: bool = False
) -> float:
    """The trainer's own step (`batch_gradient`, then Adam) on one batch of random images."""
    channels_last, bf16 = VARIANTS[variant]
    cfg = TrainConfig.for_task("classification", batch_size=batch, micro_batch=micro,
                               channels_last=channels_last, bf16=bf16)  # fmt: skip
    torch.manual_seed(0)
    run = Runner(HANGnetClassify(HW), cfg, torch.device(device))
    if compile:
        run.net = torch.compile(run.net)
    split = random_split(batch, np.random.default_rng(0))
    idx = np.arange(batch)
    opt = torch.optim.Adam(run.net.parameters(), lr=cfg.lr, fused=True)  # as the trainer

    def step():
        opt.zero_grad(set_to_none=True)
        batch_gradient(run, split, cfg, (1.0, 1.0), idx, split.images.read(idx))
        opt.step()

    step()  # warm-up (and compilation)
    step()
    sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    sync(device)
    return steps * batch / (time.perf_counter() - t0)


@torch.inference_mode()
def latency_s(variant: str, device: str, batch: int, repeats: int) -> float:
    channels_last, bf16 = VARIANTS[variant]
    torch.manual_seed(0)
    net, x = prepare(torch.rand(batch, 1, *HW), HANGnetClassify(HW).eval(), channels_last, device)
    autocast = torch.autocast(device, dtype=torch.bfloat16) if bf16 else nullcontext()
    times = []
    warmup = 5  # oneDNN builds its kernels for a new shape on the first calls
    for i in range(repeats + warmup):
        sync(device)
        t0 = time.perf_counter()
        with autocast:
            net(x)
        sync(device)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


@torch.inference_mode()
def bf16_deviation(device: str) -> float:
    """Largest |P(floor) bf16 - P(floor) fp32| on 64 random images, same weights."""
    torch.manual_seed(0)
    net = HANGnetClassify(HW).eval().to(device)
    x = torch.rand(64, 1, *HW, device=device)
    p32 = torch.sigmoid(net(x)["floor_logit"])
    with torch.autocast(device, dtype=torch.bfloat16):
        p16 = torch.sigmoid(net(x)["floor_logit"].float())
    return float((p32 - p16).abs().max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=10, help="timed training steps (batch 32)")
    parser.add_argument("--threads", type=int, default=0, help="CPU threads (0: all cores)")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                        help="auto: the CPU, and the GPU too when there is one")  # fmt: skip
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--micro-batches", nargs="+", type=int, default=[32, 8],
                        help="images per pass within the batch of 32")  # fmt: skip
    parser.add_argument("--compile", action="store_true", help="also torch.compile the net")
    parser.add_argument("--fit-epochs", type=int, default=0,
                        help="then run the real trainer this many epochs (0: skip)")  # fmt: skip
    parser.add_argument("--latency-only", action="store_true", help="skip the training timing")
    args = parser.parse_args()
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    devices = [args.device] if args.device != "auto" else ["cpu"]
    if args.device == "auto" and torch.cuda.is_available():
        devices.append("cuda")
    for device in devices:
        steps = 0 if args.latency_only else args.steps
        report(device, args.variants, args.micro_batches, steps, args.compile)
        if args.fit_epochs:
            end_to_end(device, args.fit_epochs)


def report(device: str, variants: list[str], micros: list[int], steps: int, compile: bool) -> None:
    print(f"device {device}, {torch.get_num_threads()} threads, torch {torch.__version__}"
          + (", training step torch.compile'd" if compile else ""))  # fmt: skip
    if device == "cuda":
        print(f"gpu {torch.cuda.get_device_name()}")
    print(f"{'variant':<20}{'micro':>6}{'train img/s':>12}{'10 ep (min)':>13}{'goal ratio':>11}"
          f"{'b1 ms':>8}{'ratio':>7}{'b64 ms':>9}{'ms/img':>8}")  # fmt: skip
    for variant in variants:
        b1 = latency_s(variant, device, 1, repeats=20)
        b64 = latency_s(variant, device, 64, repeats=3)
        for micro in micros:
            rate = (
                train_images_per_s(variant, device, steps, micro, compile=compile)
                if steps
                else math.nan
            )
            projected = GOAL_IMAGES / rate
            print(f"{variant:<20}{micro:>6}{rate:>12.1f}{projected / 60:>13.1f}"
                  f"{GOAL_TRAIN_S / projected:>11.2f}{b1 * 1e3:>8.2f}{GOAL_LATENCY_S / b1:>7.2f}"
                  f"{b64 * 1e3:>9.1f}{b64 * 1e3 / 64:>8.2f}")  # fmt: skip
    if any(VARIANTS[v][1] for v in variants):
        print(f"bf16: max |P(floor) - fp32| on 64 random images: {bf16_deviation(device):.1e}")


def random_split(n: int, rng: np.random.Generator) -> Split:
    floor = (rng.random(n) < 0.75).astype(np.uint8)  # the paper's class balance
    com = rng.random((n, 51, 3), dtype=np.float32)
    images = rng.random((n, *HW), dtype=np.float32)
    return Split(np.arange(n), ArrayImages(images), floor, com, com[:, 0])


def end_to_end(device: str, epochs: int) -> None:
    """The real trainer on 9,600 + 2,400 random images; 10 epochs projected."""
    rng = np.random.default_rng(0)
    splits = {"train": random_split(9600, rng), "val": random_split(2400, rng)}
    data = LoadedData(Path("random"), "none", HW, 51, 1 / 24, 0, splits)
    cfg = TrainConfig.for_task("classification", epochs=epochs)
    records = []
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        fit(data, out, cfg, device, progress=True, on_epoch_end=records.append)
        wall = time.perf_counter() - t0
    train_s = sum(r["seconds"] for r in records)
    projected = wall * 10 / epochs
    print(f"fit, {epochs} epoch(s) of 9,600 + validation on 2,400, micro-batch "
          f"{cfg.micro_batch or 'auto'}: {wall:.0f} s ({train_s:.0f} s training, "
          f"{9600 * epochs / train_s:.1f} img/s); 10 epochs projected {projected / 60:.1f} min, "
          f"goal ratio {GOAL_TRAIN_S / projected:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
