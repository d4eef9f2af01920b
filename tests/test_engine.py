"""Both engines behind one interface (sim/engine.py), and the one place the backend is chosen."""

import inspect
import subprocess
import sys

import numpy as np
import pytest
from conftest import tiny_config

from hangnet.sim.backend import resolve_backend, uses_kernels
from hangnet.sim.blender import BlenderSimulator
from hangnet.sim.engine import Engine, make_engine
from hangnet.sim.sampling import sample_seeds
from hangnet.sim.trial import Simulator


def _parameters(fn) -> list[tuple[str, object]]:
    return [(p.name, p.default) for p in inspect.signature(fn).parameters.values()]


@pytest.mark.parametrize("cls", [Simulator, BlenderSimulator])
def test_both_engines_take_the_same_run(cls):
    assert _parameters(cls.run) == _parameters(Engine.run)
    # run_batches may take more, but with defaults, after the protocol's own.
    own, protocol = _parameters(cls.run_batches), _parameters(Engine.run_batches)
    assert own[: len(protocol)] == protocol
    assert all(default is not inspect.Parameter.empty for _, default in own[len(protocol) :])
    assert isinstance(cls.trials_are_independent, bool | property)


def test_make_engine_picks_the_engine_the_config_names(monkeypatch):
    cfg = tiny_config()
    sim = make_engine(cfg)
    assert isinstance(sim, Simulator) and sim.backend == "fused" and sim.trials_are_independent
    batch = sim.run(sample_seeds(3, np.arange(2)), on_done=(done := []).append)
    assert done == [2] and len(batch.status) == 2
    monkeypatch.setattr("hangnet.sim.blender.blender_python", lambda: "python-with-bpy")
    blender_cfg = cfg.model_copy(
        update={"engine": cfg.engine.model_copy(update={"name": "blender"})}
    )
    blender = make_engine(blender_cfg, workers=3)
    assert isinstance(blender, BlenderSimulator) and blender.workers == 3
    assert blender.trials_are_independent


def test_the_backend_is_chosen_from_the_device():
    assert resolve_backend("auto", "cpu") == "fused"
    assert resolve_backend("auto", "cuda") == "torch"
    assert resolve_backend("torch", "cpu") == "torch"
    with pytest.raises(ValueError, match="CPU only"):
        resolve_backend("fused", "cuda")
    assert uses_kernels("cpu") and not uses_kernels("cuda")


def test_the_engine_module_imports_no_engine():
    code = (
        "import sys, hangnet.sim.engine; "
        "assert 'torch' not in sys.modules and 'numba' not in sys.modules"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
