"""The shipped models: they load and predict from the repository as cloned, and each
was trained on its preset (change a preset, retrain its models: pretrained/README.md).

`paper-*` are the default preset's (the published code's setup), `paper-text-*`
the paper-text preset's."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hangnet
from hangnet.config import config_from_dict
from hangnet.models.depth_input import read_depth_file
from hangnet.presets import preset

ROOT = Path(__file__).resolve().parent.parent
PRETRAINED = ROOT / "pretrained"
PRESETS = ("paper", "paper-text")
EXAMPLES = {"paper": PRETRAINED / "examples", "paper-text": PRETRAINED / "paper-text-examples"}


def config_without_seed(config: dict) -> dict:
    return {k: v for k, v in config.items() if k != "seed"}


@pytest.mark.parametrize("kind", ["classify", "state"])
@pytest.mark.parametrize("name", PRESETS)
def test_a_shipped_model_matches_its_preset(name, kind):
    """If this fails, the preset changed: retrain its models (pretrained/README.md)."""
    meta = json.loads((PRETRAINED / f"{name}-{kind}" / "model.json").read_text())
    # Through Config, as a resume compares: keys added since, at their defaults, change nothing.
    trained = config_without_seed(config_from_dict(meta["dataset"]["config"]).to_dict())
    assert trained == config_without_seed(preset(name).to_dict())


def test_the_kinect_model_is_the_paper_presets_and_reads_the_examples_through_the_sensor():
    """Through the kinect-v1 sensor model the clean-trained classifier calls every
    example floor; the model fine-tuned through that sensor gets each right."""
    from hangnet.data.sensors import apply_sensor, garment_margin, sensor

    meta = json.loads((PRETRAINED / "paper-kinect-classify" / "model.json").read_text())
    trained = config_without_seed(config_from_dict(meta["dataset"]["config"]).to_dict())
    assert trained == config_without_seed(preset("paper").to_dict())
    params = meta["architecture_params"]
    assert (params["garment_mm"], params["scene_window"]) == garment_margin(
        sensor("kinect-v1"), params["camera"]
    )
    examples = sorted(EXAMPLES["paper"].glob("*.png"))
    images = np.stack([read_depth_file(path) for path in examples])
    noisy = apply_sensor(sensor("kinect-v1"), images, np.arange(len(images)), params["camera"])
    floor = np.array([path.name.startswith("floor") for path in examples])
    clean_model = hangnet.load_model(PRETRAINED / "paper-classify")
    kinect_model = hangnet.load_model(PRETRAINED / "paper-kinect-classify")
    assert (clean_model.predict_mm(noisy)["p_floor"] > 0.5).all()
    np.testing.assert_array_equal(kinect_model.predict_mm(noisy)["p_floor"] > 0.5, floor)


def test_the_views_model_pairs_with_the_paper_state_model_and_reads_the_examples():
    """The image planner's model (fine-tuned on its views): of the paper preset, of
    the state model's very setup (so that `hangnet plan` takes the pair), and still
    right on the examples of random releases."""
    from hangnet.plan import model_config

    views = hangnet.load_model(PRETRAINED / "paper-views-classify")
    state = hangnet.load_model(PRETRAINED / "paper-state")
    assert model_config(views).to_dict() == model_config(state).to_dict()
    trained = config_without_seed(config_from_dict(views.meta["dataset"]["config"]).to_dict())
    assert trained == config_without_seed(preset("paper").to_dict())
    examples = sorted(EXAMPLES["paper"].glob("*.png"))
    floor = np.array([path.name.startswith("floor") for path in examples])
    p_floor = views.predict_mm(np.stack([read_depth_file(path) for path in examples]))["p_floor"]
    np.testing.assert_array_equal(p_floor > 0.5, floor)


@pytest.mark.parametrize("name", PRESETS)
def test_the_classifier_predicts_the_example_images_from_the_command_line(name):
    """Each example is named after its simulated outcome; the model gets them right."""
    examples = sorted(EXAMPLES[name].glob("*.png"))
    assert len(examples) >= 4
    res = subprocess.run(
        [sys.executable, "-m", "hangnet.cli", "predict", str(PRETRAINED / f"{name}-classify"),
         *map(str, examples), "--json"], capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    assert [Path(r["file"]).name.split("-")[0] for r in rows] == [r["label"] for r in rows]
    assert all(np.shape(r["trajectory"]) == (51, 3) for r in rows)


@pytest.mark.parametrize("name", PRESETS)
def test_the_examples_are_the_models_input_size(name):
    model = hangnet.load_model(PRETRAINED / f"{name}-classify")
    for path in EXAMPLES[name].glob("*.png"):
        assert read_depth_file(path).shape == tuple(model.input_hw)


def test_the_paper_text_state_model_answers_for_a_pin():
    model = hangnet.load_model(PRETRAINED / "paper-text-state")
    # Held by the middle of an edge straight over the bar's middle: it hangs.
    # Held by a corner a metre beside the bar: it falls.
    p = model.predict([10, 0], [[0.0, 0.0, 1.4], [0.0, 1.0, 1.5]])["p_floor"]
    assert p[0] < 0.5 < p[1]


def test_the_paper_state_model_knows_a_centre_hold_hangs_more_than_a_corner():
    """In the published setup a garment held by the edge hangs in 20 % of drops and
    by the four middle vertices in 59 % (15,000 trials): held by a middle vertex
    high over the bar it hangs, held low by a corner it falls."""
    model = hangnet.load_model(PRETRAINED / "paper-state")
    p = model.predict([65, 0], [[-0.005, 0.0, 1.65], [0.005, 0.0, 1.35]])["p_floor"]
    assert p[0] < 0.5 < p[1]


@pytest.mark.parametrize("name, vertex", [("paper", 65), ("paper-text", 10)])
def test_the_planner_answers_with_the_shipped_state_model_in_the_region(name, vertex):
    """plan_release from a clone: a point of the preset's region, reachable, and a
    confident P(hang) for a vertex that hangs well (paper-text: the middle of an
    edge, held so the towel folds over the bar along its centre line; paper: a
    middle vertex)."""
    from hangnet.plan.region import ReleaseRegion, reachable

    xyz, p_hang = hangnet.plan_release(PRETRAINED / f"{name}-state", grasp_vertex=vertex)
    assert ReleaseRegion.default(preset(name)).contains(xyz).all()
    assert reachable(preset(name), xyz[None]).all()
    assert p_hang > 0.9
