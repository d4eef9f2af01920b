"""Wall time of `hangnet info` on a dataset, start-up included, against its goal.

    .venv/bin/python benchmarks/info_time.py DATASET [--runs 12]

Runs the console script as a user would, each time in a new process, after
one warm-up run (so the file cache is warm, as it is for a user's second
look), and prints the median and the range. The goal: 0.5 s on a
15,000-sample dataset (ratio above 1: met). It also lists which of torch,
Numba and pydantic the command loads: torch and Numba it must not; pydantic
comes with typer 0.29's option parsing, not with hangnet.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

GOAL_S = 0.5
HANGNET = Path(sys.executable).with_name("hangnet")


def run_once(dataset: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([str(HANGNET), "info", dataset], check=True, capture_output=True)
    return time.perf_counter() - t0


def heavy_imports(dataset: str) -> list[str]:
    """Which of torch, Numba and pydantic `hangnet info` imports."""
    code = (
        "import sys\nfrom hangnet.cli import main\n"
        f"sys.argv = ['hangnet', 'info', {dataset!r}]\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "print(' '.join(m for m in ('torch', 'numba', 'pydantic') if m in sys.modules), "
        "file=sys.stderr)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                            text=True)  # fmt: skip
    return result.stderr.split()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--runs", type=int, default=12)
    args = parser.parse_args()
    run_once(args.dataset)  # warm the file cache
    times = sorted(run_once(args.dataset) for _ in range(args.runs))
    median = statistics.median(times)
    spread = f"{times[0]:.2f}-{times[-1]:.2f} s"
    print(f"hangnet info {args.dataset}: median {median:.2f} s over {args.runs} runs "
          f"({spread}); goal {GOAL_S} s: x{GOAL_S / median:.2f}")  # fmt: skip
    heavy = heavy_imports(args.dataset)
    print(f"loaded of torch, numba, pydantic: {', '.join(heavy) if heavy else 'none'}")


if __name__ == "__main__":
    main()
