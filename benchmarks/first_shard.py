"""Seconds from starting `hangnet generate` to its progress bar's first counted trials.

A new user's first minute (issue 40): in a fresh NUMBA_CACHE_DIR the kernels
compile before the first shard lands; after `python -m hangnet.sim.warmup`
(what `make install` runs) they are on disk already.

    python benchmarks/first_shard.py               # this checkout's kernel cache
    python benchmarks/first_shard.py --cold        # a fresh cache: the compile included
    python benchmarks/first_shard.py --cold --warm-up   # a fresh cache, warmed up first
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def first_count(n: int, env: dict, out: Path) -> tuple[float, float]:
    """(seconds to the first counted trials, seconds to the end) of one generate."""
    hangnet = str(Path(sys.executable).with_name("hangnet"))
    command = [hangnet, "generate", "--preset", "paper", "--n", str(n), "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, env=env)
    seen, first = b"", None
    while chunk := os.read(proc.stderr.fileno(), 4096):
        seen += chunk
        if first is None and re.search(rb"\| *[1-9]\d*/%d" % n, seen):
            first = time.perf_counter() - t0
    if proc.wait() != 0:
        sys.exit(f"first_shard: hangnet generate failed:\n{seen.decode()[-500:]}")
    return first, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=512, help="trials (two shards of 256)")
    parser.add_argument("--cold", action="store_true", help="a fresh NUMBA_CACHE_DIR")
    parser.add_argument("--warm-up", action="store_true", help="run hangnet.sim.warmup first")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ)
        if args.cold:
            env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba")
        if args.warm_up:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "hangnet.sim.warmup"], env=env, check=True)
            print(f"warm-up: {time.perf_counter() - t0:.1f} s")
        first, total = first_count(args.n, env, Path(tmp) / "first.zarr")
    print(f"first trials counted at {first:.1f} s; {args.n} trials done at {total:.1f} s")


if __name__ == "__main__":
    main()
