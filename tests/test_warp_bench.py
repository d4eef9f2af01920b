"""The Warp kernels of benchmarks/warp_vs_torch.py compute the solver's constraint pass.

Warp is the optional [warp] extra (`make bench` installs it): without it these tests skip.
"""

import importlib.util
from pathlib import Path

import pytest
import torch

pytest.importorskip("warp")

from hangnet.config import Config  # noqa: E402

BENCH = Path(__file__).parents[1] / "benchmarks" / "warp_vs_torch.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("warp_vs_torch", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def solver(bench):
    return bench.make_solver(Config())


@pytest.mark.parametrize("variant", ["color_bv", "color_3vb", "per_trial"])
def test_warp_pass_matches_torch(bench, solver, variant):
    x, w = bench.perturbed_state(solver, 3, seed=2)
    want = solver._project_distances(x, w)
    run, result = bench.WarpPass(solver).setup(variant, x, w)
    run()
    assert (want - x).abs().max() > 1e-4  # the pass moved the vertices
    torch.testing.assert_close(result(), want, atol=1e-6, rtol=0)


def test_warp_substep_matches_torch(bench, solver):
    x, w = bench.perturbed_state(solver, 3, seed=3)
    v = 0.1 * torch.randn(x.shape, generator=torch.Generator().manual_seed(4))
    want_x, want_v = bench.free_substep_torch(solver)(x, v, w)
    run, result = bench.WarpPass(solver).setup_substep(x, v, w)
    run()
    got_x, got_v = result()
    torch.testing.assert_close(got_x, want_x, atol=1e-6, rtol=0)
    torch.testing.assert_close(got_v, want_v, atol=1e-6 / solver.dt, rtol=0)
