"""Configs: the paper preset, round trips through files, and one-line errors for bad keys."""

import subprocess
import sys

import pytest

from hangnet.config import Config, config_from_dict, load_config, preset
from hangnet.errors import HangnetError


def test_paper_preset_is_the_default_and_matches_section_4_1_1():
    cfg = preset("paper")
    assert cfg == Config()
    assert cfg.sampling.pin_mean == (0.0, 0.0, 1.5)
    assert cfg.sampling.pin_std == (0.01, 0.4, 0.2)
    assert cfg.protocol.n_frames == 51
    assert cfg.protocol.floor_threshold_m == 0.81
    assert cfg.garment.resolution == (21, 21) and cfg.garment.mass_kg == 0.15


@pytest.mark.parametrize("suffix", [".yaml", ".toml"])
def test_config_round_trips_through_files(tmp_path, suffix):
    cfg = Config(seed=7)
    path = tmp_path / f"c{suffix}"
    cfg.save(path)
    assert load_config(path) == cfg


@pytest.mark.parametrize(
    "data, expected",
    [
        ({"garment": {"widht_m": 1.0}}, "garment.widht_m: unknown key"),
        ({"garment": {"width_m": -1}}, "garment.width_m: Input should be greater than 0"),
        ({"garment": {"resolution": [0, 5]}}, "garment.resolution.0"),
        ({"camera": {"width": "wide"}}, "camera.width"),
        ({"sampling": {"pin_mean": [0, 0, 0.3]}}, "puts pins under a plane"),
    ],
)
def test_bad_config_gives_one_line_naming_the_key(data, expected):
    with pytest.raises(HangnetError) as err:
        config_from_dict(data)
    assert expected in str(err.value)
    assert "\n" not in str(err.value)


def run_cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "hangnet.cli", *args], capture_output=True, text=True, cwd=cwd
    )


def test_cli_reports_a_bad_config_file_in_one_line_without_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("garment:\n  width_m: -0.5\n")
    res = run_cli("generate", "--config", str(bad), "--n", "4", "--out", str(tmp_path / "o.zarr"))
    assert res.returncode == 1
    assert res.stderr.strip().count("\n") == 0, res.stderr
    assert "garment.width_m" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize("args", [["--n", "0"], ["--n", "5", "--batch", "-8"]])
def test_cli_refuses_zero_or_negative_sizes(tmp_path, args):
    res = run_cli("generate", "--out", str(tmp_path / "o.zarr"), *args)
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "positive" in res.stderr


def pins_and_paths(seed: int, n: int, clearance: float):
    """Pins with a given clearance, and each one's distance from the scene on its way down,
    sampled every mm from the pin up to 1.2 m (independently of the sampler's own check)."""
    import numpy as np
    import torch

    from hangnet.sim.trial import sample_pins, sample_seeds
    from hangnet.sim.world import World

    base = Config()
    cfg = base.model_copy(
        update={"sampling": base.sampling.model_copy(update={"pin_clearance_m": clearance})}
    )
    vertex, xyz, yaw = sample_pins(cfg, sample_seeds(seed, np.arange(n)), 441)
    world = World.from_config(cfg.scene)
    path = []
    for z in np.arange(0.0, 1.2, 0.001):
        above = xyz + [0.0, 0.0, z]
        path.append(world.signed_distance(torch.as_tensor(above.T))[0].numpy())
    return vertex, xyz, yaw, np.min(path, axis=0)


def test_pins_are_reachable_from_above_and_a_redraw_changes_only_its_own_trial():
    plain_vertex, plain_xyz, plain_yaw, plain_path = pins_and_paths(0, 5000, 0.0)
    vertex, xyz, yaw, path = pins_and_paths(0, 5000, 0.02)
    assert (plain_path < 0.01).sum() >= 5  # the paper's spread does put pins under or in the bar
    assert path.min() >= 0.02 - 0.0025  # the sampler tests every 5 mm of the way down
    moved = (xyz != plain_xyz).any(1)
    assert moved.sum() >= 5
    assert (plain_path[moved] < 0.0225).all() and (plain_path[~moved] >= 0.0175).all()
    assert (vertex == plain_vertex).all() and (yaw == plain_yaw).all()


def test_a_pin_distribution_inside_the_hanger_is_refused_in_one_line():
    from hangnet.sim.trial import sample_pins

    cfg = config_from_dict(
        {"sampling": {"pin_mean": [0.0, 0.0, 1.0], "pin_std": [0, 0, 0], "pin_clearance_m": 0.02}}
    )
    with pytest.raises(HangnetError, match="pin_clearance_m") as err:
        sample_pins(cfg, [1, 2, 3], 441)
    assert "\n" not in str(err.value)
