"""The simulator's kernels, compiled once before the first run (`make install`).

Numba compiles the fused solver's kernels (sim/kernels.py) on their first
call, about a minute on 2 cores, and caches them on disk beside the module (or
under NUMBA_CACHE_DIR). Run ahead, that wait leaves a new user's first
`hangnet generate`; where it has not been run, `generate` says why its first
shard is slow.

    python -m hangnet.sim.warmup    # one trial of the default preset
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def kernels_cached() -> bool:
    """Whether the kernels of sim/kernels.py have been compiled here before: some
    have a copy on disk (a config compiles only the kernels it calls)."""
    from hangnet.sim import kernels

    jitted = [v for v in vars(kernels).values() if hasattr(v, "py_func") and hasattr(v, "_cache")]
    try:  # the cache's own folder (a private attribute of numba's dispatcher)
        folder = Path(jitted[0]._cache._cache_path)
    except (AttributeError, IndexError):
        return True  # cannot tell: say nothing
    names = {p.name.split("-")[0] for p in folder.glob("kernels.*.nbi")}
    return any(f"kernels.{f.py_func.__name__}" in names for f in jitted)


def compile_kernels() -> float:
    """Run one trial of the default preset, so that every kernel it calls is compiled
    and cached; returns the seconds it took."""
    from hangnet.presets import preset
    from hangnet.sim.trial import Simulator

    t0 = time.perf_counter()
    Simulator(preset("paper")).run(np.arange(1, dtype=np.uint64))
    return time.perf_counter() - t0


if __name__ == "__main__":
    if kernels_cached():
        print("hangnet: the simulator's kernels are compiled already")
    else:
        print("hangnet: compiling the simulator's kernels, once (about a minute) ...", flush=True)
        print(f"hangnet: compiled in {compile_kernels():.0f} s")
