"""The public API (`hangnet.api`, re-exported lazily by `hangnet`): its examples
run as written, and the CLI is a layer over it."""

import doctest
import os
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest
from cli_helper import run_cli

import hangnet
import hangnet.config
import hangnet.plan
import hangnet.sim.trial
from hangnet import api
from hangnet.errors import HangnetError

REPO = Path(__file__).parents[1]


def run_examples(module, folder: Path) -> doctest.TestResults:
    """Run a module's docstring examples in `folder`, in the order they are
    written (each may read the files that earlier ones wrote), like a script."""
    finder = doctest.DocTestFinder()
    tests = sorted(finder.find(module), key=lambda t: t.lineno or 0)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    before = Path.cwd()
    os.chdir(folder)
    try:
        for test in tests:
            runner.run(test)
    finally:
        os.chdir(before)
    return runner.summarize(verbose=False)


def test_every_public_name_has_a_runnable_example(tmp_path):
    """Each function of the API shows how it is called, and the example runs
    (on the tiny preset, and the shipped models under pretrained/)."""
    (tmp_path / "pretrained").symlink_to(REPO / "pretrained")
    for module in (api, hangnet.config, hangnet.plan, hangnet.sim.trial):
        results = run_examples(module, tmp_path)
        assert results.failed == 0 and results.attempted > 0, module.__name__
    for name in api.__all__:
        assert ">>>" in getattr(api, name).__doc__, f"{name} has no example"


def test_the_package_exports_the_api_lazily():
    """`import hangnet` loads no torch or Numba; each name resolves on first use."""
    code = (
        "import sys, hangnet\n"
        "assert 'torch' not in sys.modules and 'numba' not in sys.modules\n"
        "assert hangnet.generate is hangnet.api.generate\n"
        "assert hangnet.Simulator.__name__ == 'Simulator'\n"
        "assert set(hangnet.__all__) == set(hangnet.api.__all__)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    with pytest.raises(AttributeError, match="no attribute 'genrate'"):
        hangnet.genrate  # noqa: B018


def test_train_options_are_trainconfig_fields_and_unknown_ones_are_refused(tmp_path):
    """`hangnet train` offers one option per TrainConfig option field, declared
    there; a misspelt keyword to `hangnet.train` is an error naming it."""
    from hangnet.cli import app
    from hangnet.training.recipes import TrainConfig

    command = next(c for c in app.registered_commands if c.callback.__name__ == "train")
    import inspect

    offered = set(inspect.signature(command.callback).parameters)
    options = {f.name for f in fields(TrainConfig) if "help" in f.metadata}
    assert options <= offered and "loss_weights" not in offered
    with pytest.raises(HangnetError, match="unknown training option 'epoch'"):
        api.train(tmp_path / "none.zarr", "classification", tmp_path / "m", epoch=3)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"task": "classification", "sweep": "paper"}, "--sweep and --all-steps apply to"),
        ({"task": "regression", "sweep": "paper", "time_step": 10}, "give --time-step or"),
        ({"task": "regression", "sweep": "some"}, "unknown sweep 'some'"),
    ],
)
def test_train_refuses_a_sweep_that_cannot_be(tmp_path, kwargs, message):
    from toy_dataset import write_toy_dataset

    toy = write_toy_dataset(tmp_path / "toy.zarr", split=False)
    with pytest.raises(HangnetError, match=message):
        api.train(toy, out=tmp_path / "m", progress=False, epochs=1, **kwargs)
    assert not (tmp_path / "m").exists()


def test_config_helpers_check_their_values():
    cfg = api.preset("paper")
    assert cfg.with_batch(None) is cfg
    assert cfg.with_batch(32).generation.chunk_size == 32  # a smaller batch is the chunk
    assert cfg.with_engine("blender").with_batch(None).generation.batch_size == 64
    with pytest.raises(HangnetError, match="positive multiple of the chunk size 64"):
        cfg.with_batch(100)
    with pytest.raises(HangnetError, match="unknown --engine 'bullet'"):
        cfg.with_engine("bullet")
    with pytest.raises(HangnetError, match=r"--seed must lie in 0..2\*\*63-1"):
        cfg.with_seed(-1)
    assert api._as_config("tiny") == api.preset("tiny")


def test_split_through_the_cli_prints_the_api_counts(tmp_path, capsys):
    from toy_dataset import write_toy_dataset

    toy = write_toy_dataset(tmp_path / "toy.zarr", split=False)
    code, out, err = run_cli(["split", toy, "--seed", "3"], capsys)
    assert code == 0, err
    counts = api.split(toy, seed=3)
    text = f"train {counts['train']}  val {counts['val']}  test {counts['test']}"
    assert out == f"{toy}: {text} (seed 3)\n"
    assert sum(counts.values()) == int((api.open_dataset(toy).status == 1).sum())


def test_the_published_network_trains_saves_and_predicts(tmp_path):
    """A network picked by name goes through the whole chain: train, model.json, load, predict."""
    import numpy as np
    from toy_dataset import write_toy_dataset

    toy = write_toy_dataset(tmp_path / "toy.zarr", hw=(64, 64))
    name = "HANGnet_classify_published"
    out = api.train(toy, "classification", tmp_path / "m", architecture=name, epochs=1,
                    progress=False)  # fmt: skip
    model = api.load_model(out)
    assert model.meta["architecture"] == name
    p = model.predict(np.full((3, 64, 64), 1.2, np.float32))["p_floor"]
    assert p.shape == (3,) and ((p > 0) & (p < 1)).all()
