"""Training throughput and inference latency of HANGnet_classify at 240 x 240.

    .venv/bin/python benchmarks/train_throughput.py [--steps 10] [--threads 0]
        [--device auto|cpu|cuda] [--variants ...] [--compile]

Times the real training step (forward, weighted BCE + the L2 term, backward,
Adam) at batch 32 on random images (speed does not depend on the pixels), in
four variants: float32 NCHW, channels-last, bfloat16 autocast, and both. Then
inference latency at batch 1 and 64. The issue's goals are printed as ratios
(goal / measured time; above 1 means the goal is met):
  - 10 epochs of 9,600 images in under 15 minutes (107 images/s);
  - batch-1 inference under 10 ms.
bf16 also reports how far its P(floor) strays from float32 for the same weights.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from contextlib import nullcontext

import torch

from hangnet.models.nets import HANGnetClassify
from hangnet.train.losses import l2_penalty, weighted_bce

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
    variant: str, device: str, steps: int, batch: int = 32, compile: bool = False
) -> float:
    channels_last, bf16 = VARIANTS[variant]
    torch.manual_seed(0)
    net, x = prepare(torch.rand(batch, 1, *HW), HANGnetClassify(HW), channels_last, device)
    forward = torch.compile(net) if compile else net
    y = torch.randint(0, 2, (batch,), device=device)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    autocast = torch.autocast(device, dtype=torch.bfloat16) if bf16 else nullcontext()

    def step():
        with autocast:
            logit = forward(x)["floor_logit"]
        loss = weighted_bce(logit.float(), y, (1.0, 1.0)) + l2_penalty(net, 0.01)
        opt.zero_grad(set_to_none=True)
        loss.backward()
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
    parser.add_argument("--compile", action="store_true", help="also torch.compile the net")
    parser.add_argument("--latency-only", action="store_true", help="skip the training timing")
    args = parser.parse_args()
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    devices = [args.device] if args.device != "auto" else ["cpu"]
    if args.device == "auto" and torch.cuda.is_available():
        devices.append("cuda")
    for device in devices:
        report(device, args.variants, 0 if args.latency_only else args.steps, args.compile)


def report(device: str, variants: list[str], steps: int, compile: bool) -> None:
    print(f"device {device}, {torch.get_num_threads()} threads, torch {torch.__version__}"
          + (", training step torch.compile'd" if compile else ""))  # fmt: skip
    if device == "cuda":
        print(f"gpu {torch.cuda.get_device_name()}")
    print(f"{'variant':<20}{'train img/s':>12}{'10 ep (min)':>13}{'goal ratio':>11}"
          f"{'b1 ms':>8}{'ratio':>7}{'b64 ms':>9}{'ms/img':>8}")  # fmt: skip
    for variant in variants:
        rate = train_images_per_s(variant, device, steps, compile=compile) if steps else math.nan
        projected = GOAL_IMAGES / rate
        b1 = latency_s(variant, device, 1, repeats=20)
        b64 = latency_s(variant, device, 64, repeats=3)
        print(f"{variant:<20}{rate:>12.1f}{projected / 60:>13.1f}{GOAL_TRAIN_S / projected:>11.2f}"
              f"{b1 * 1e3:>8.2f}{GOAL_LATENCY_S / b1:>7.2f}{b64 * 1e3:>9.1f}"
              f"{b64 * 1e3 / 64:>8.2f}")  # fmt: skip
    if any(VARIANTS[v][1] for v in variants):
        print(f"bf16: max |P(floor) - fp32| on 64 random images: {bf16_deviation(device):.1e}")


if __name__ == "__main__":
    main()
