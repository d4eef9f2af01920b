"""Generation throughput of a preset: trials/s and where the time goes.

    .venv/bin/python benchmarks/generate_throughput.py [--preset paper-text] [--batches 64 128 256]
        [--trials 1024]

For each batch size it times one worker on one thread (the generator runs one
such worker per core), split into the phases of a trial: settle (lowering and
holding the garments that meet the hanger), depth rendering, the 51-frame drop,
and writing to Zarr. Rest shapes are computed first and reported separately:
they are cached on disk per garment and material, so a dataset pays once.
The `paper` preset (the default) has none: its flat start simulates every
garment from flat to the release, and its goal is 25 trials/s on 2 cores
(paper-text: 50; paper-camera, which renders each trial from its own camera
pose, 25 as paper).

In the same run it times Blender's cloth (`--blender-trials`, needs
`make install-blender`) on the same trials, one process, and the "x Blender"
column divides by that measured rate instead of the issue's 1.43 s/trial.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch

from hangnet.config import Config
from hangnet.config.trials import GenerationConfig
from hangnet.data.layout import dataset_attrs
from hangnet.data.writer import DatasetWriter
from hangnet.presets import preset
from hangnet.sim.rest import RestShapes
from hangnet.sim.sampling import sample_seeds
from hangnet.sim.trial import Simulator

BLENDER_PER_CORE = 1 / 1.43  # trials/s, the figure (Blender 5.0.1, quality 5)
# trials/s per core on this 2-core machine; paper-camera and paper-random (the
# camera, and the material too, drawn per trial) keep the paper preset's goal.
GOALS = {"paper": 25 / 2, "paper-text": 50 / 2, "paper-camera": 25 / 2, "paper-random": 25 / 2}


def bench(base: Config, batch: int, trials: int, device: str, compile: bool, rest, backend) -> dict:
    generation = GenerationConfig(batch_size=batch, chunk_size=min(64, batch))
    cfg = base.model_copy(update={"generation": generation})
    sim = Simulator(cfg, device, compile, rest_shapes=rest, backend=backend)
    sim.run(sample_seeds(99, np.arange(batch)))  # warm-up: compilation and caches
    times: dict[str, float] = {}
    # Batches go through run_batches, as in the generator's workers: one
    # batch's slow settlers share blocks with the next batches' garments.
    batches = [(s, sample_seeds(0, np.arange(s, s + batch))) for s in range(0, trials, batch)]
    with tempfile.TemporaryDirectory() as tmp:
        attrs = dataset_attrs(cfg, sim.camera.attrs())
        writer = DatasetWriter.open(f"{tmp}/b.zarr", cfg, trials, attrs, sim.garment.n_vertices)
        for start, out in sim.run_batches(batches, timings=times):
            t = time.perf_counter()
            writer.write(start, out)
            times["write"] = times.get("write", 0.0) + time.perf_counter() - t
    return dict(batch=batch, trials=trials, **times, rate=trials / sum(times.values()))


def bench_blender(trials: int, base: Config) -> float | None:
    """Blender's trials/s on one process, or None when Blender is not installed."""
    from hangnet.errors import HangnetError
    from hangnet.sim.blender import BlenderSimulator, blender_version

    try:
        version = blender_version()
    except HangnetError as exc:
        print(f"blender: skipped ({exc})")
        return None
    sim = BlenderSimulator(base.with_engine("blender"))
    t = time.perf_counter()
    batch = sim.run(sample_seeds(0, np.arange(trials)))
    wall = time.perf_counter() - t
    ok = batch.status == 1
    print(
        f"blender {version}: {trials} trials in {wall:.1f} s on one process, "
        f"{trials / wall:.2f} trials/s/core ({wall / trials:.2f} s/trial), "
        f"hang rate {1 - batch.floor[ok].mean():.0%}"
    )
    return trials / wall


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="paper", choices=sorted(GOALS))
    p.add_argument("--batches", type=int, nargs="+", default=[64, 128, 256])
    p.add_argument("--trials", type=int, default=1024, help="per batch size; rounded up")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--no-compile", action="store_true", help="torch backend: no torch.compile")
    p.add_argument(
        "--backend",
        default="auto",
        choices=["auto", "fused", "torch"],
        help="the solver: auto is fused (Numba) on the CPU, torch on a GPU",
    )
    p.add_argument("--blender-trials", type=int, default=16, help="0 skips Blender")
    args = p.parse_args()
    torch.set_num_threads(1)
    base, goal = preset(args.preset), GOALS[args.preset]
    blender = bench_blender(args.blender_trials, base) if args.blender_trials > 0 else None
    per_core = blender or BLENDER_PER_CORE
    compile = not args.no_compile
    t = time.perf_counter()
    rest = None
    if base.protocol.start == "lowered":
        rest = RestShapes.compute(base, args.device, compile, args.backend)
    print(
        f"preset {args.preset}, device {args.device}, 1 thread, backend {args.backend}, "
        f"compile={compile}, torch {torch.__version__}"
    )
    if rest is not None:
        print(f"rest shapes (once per garment, cached on disk): {time.perf_counter() - t:.1f} s")
    print("batch  trials  settle_s  depth_s  drop_s  write_s  trials/s/core  x Blender  x goal")
    for b in args.batches:
        trials = -(-args.trials // b) * b
        r = bench(base, b, trials, args.device, compile, rest, args.backend)
        print(
            f"{b:5d}  {trials:6d}  {r['settle']:8.1f}  {r['depth']:7.2f}  {r['drop']:6.1f}  "
            f"{r['write']:7.2f}  {r['rate']:13.2f}  {r['rate'] / per_core:9.2f}  "
            f"{r['rate'] / goal:6.2f}"
        )


if __name__ == "__main__":
    main()
