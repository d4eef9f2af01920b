"""The shipped models: they load and predict from the repository as cloned, and they
were trained on the default preset (change the preset, retrain them)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hangnet
from hangnet.config import config_from_dict, preset
from hangnet.models.depth_input import read_depth_file

ROOT = Path(__file__).resolve().parent.parent
PRETRAINED = ROOT / "pretrained"
MODELS = ("paper-classify", "paper-state")


def config_without_seed(config: dict) -> dict:
    return {k: v for k, v in config.items() if k != "seed"}


@pytest.mark.parametrize("name", MODELS)
def test_a_shipped_model_matches_the_default_preset(name):
    """If this fails, the default preset changed: retrain the model (pretrained/README.md)."""
    meta = json.loads((PRETRAINED / name / "model.json").read_text())
    # Through Config, as a resume compares: keys added since, at their defaults, change nothing.
    trained = config_without_seed(config_from_dict(meta["dataset"]["config"]).to_dict())
    assert trained == config_without_seed(preset("paper").to_dict())


def test_the_classifier_predicts_the_example_images_from_the_command_line():
    """Each example is named after its simulated outcome; the model gets them right."""
    examples = sorted((PRETRAINED / "examples").glob("*.png"))
    assert len(examples) >= 4
    res = subprocess.run(
        [sys.executable, "-m", "hangnet.cli", "predict", str(PRETRAINED / "paper-classify"),
         *map(str, examples), "--json"], capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    assert [Path(r["file"]).name.split("-")[0] for r in rows] == [r["label"] for r in rows]
    assert all(np.shape(r["trajectory"]) == (51, 3) for r in rows)


def test_the_state_model_answers_for_a_pin():
    model = hangnet.load_model(PRETRAINED / "paper-state")
    # Held by the middle of an edge straight over the bar's middle: it hangs.
    # Held by a corner a metre beside the bar: it falls.
    p = model.predict([10, 0], [[0.0, 0.0, 1.4], [0.0, 1.0, 1.5]])["p_floor"]
    assert p[0] < 0.5 < p[1]


def test_the_examples_are_the_models_input_size():
    model = hangnet.load_model(PRETRAINED / "paper-classify")
    for path in (PRETRAINED / "examples").glob("*.png"):
        assert read_depth_file(path).shape == tuple(model.input_hw)


def test_the_planner_answers_with_the_shipped_state_model_in_the_region():
    """plan_release from a clone: a point of the default region, reachable from above,
    and for vertex 10 (the middle of an edge, held so the towel folds over the bar
    along its centre line) a confident P(hang)."""
    from hangnet.plan.region import ReleaseRegion, reachable

    xyz, p_hang = hangnet.plan_release(PRETRAINED / "paper-state", grasp_vertex=10)
    assert ReleaseRegion.default(preset("paper")).contains(xyz).all()
    assert reachable(preset("paper"), xyz[None]).all()
    assert p_hang > 0.9
