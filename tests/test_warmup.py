"""The simulator's kernels compiled ahead (sim/warmup.py): a cold cache is told as such."""

import os
import subprocess
import sys


def test_a_fresh_cache_reads_as_not_compiled_and_this_checkout_as_compiled(tmp_path):
    ask = "from hangnet.sim.warmup import kernels_cached; print(kernels_cached())"
    fresh = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    cold = subprocess.run([sys.executable, "-c", ask], capture_output=True, text=True, env=fresh,
                          check=True)  # fmt: skip
    assert cold.stdout.strip() == "False"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    warm = subprocess.run([sys.executable, "-c", ask], capture_output=True, text=True, env=env,
                          check=True)  # fmt: skip
    assert warm.stdout.strip() == "True"  # make install compiled them; so does any earlier test
