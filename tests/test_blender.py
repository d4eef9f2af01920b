"""The Blender engine: physical facts, the common dataset, crashes, and the cross-check.

These run Blender's cloth for real, through bpy in its own Python
(`make install-blender`). `make test` installs it and sets
HANGNET_REQUIRE_BLENDER=1, so there a missing Blender fails instead of skipping.
"""

import json
import os

import numpy as np
import pytest
import torch
from cli_helper import run_cli
from conftest import tiny_config

import hangnet
from hangnet.config import Config
from hangnet.config.scene import CameraConfig, SceneConfig
from hangnet.data.dataset import Dataset
from hangnet.errors import HangnetError
from hangnet.sim.sampling import sample_seeds


def _blender_or_skip():
    from hangnet.sim.blender import blender_python, blender_version

    try:
        return blender_python(), blender_version()
    except HangnetError as exc:
        if os.environ.get("HANGNET_REQUIRE_BLENDER") == "1":
            raise
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def blender():
    return _blender_or_skip()


def small_blender_config(**update) -> Config:
    cfg = tiny_config(camera=CameraConfig(width=64, height=64))
    engine = cfg.engine.model_copy(update={"name": "blender"})
    return cfg.model_copy(update={"engine": engine, **update})


def test_free_fall_in_blender_drops_4_905_m_in_one_second_within_1_percent(blender):
    from hangnet.sim.blender import BlenderSimulator

    sim = BlenderSimulator(Config(scene=SceneConfig(primitives=[])))
    start = sim.rest + np.array([0.0, 0.0, 10.0])
    frames = sim.drop(start[None], 25)  # frame 0 and 24 frames of 1/24 s
    drop = frames[0, 0, :, 2].mean() - frames[0, 24, :, 2].mean()
    assert drop == pytest.approx(4.905, rel=0.01)


def test_a_cloth_dropped_centred_over_the_bar_drapes_over_it_in_blender(blender):
    """Draped, not lying flat on the bar, nor slid off one side: each half hangs
    down. A half (0.25 m) tilted at least 30 degrees from the horizontal puts its
    lowest vertex 0.125 m or more below the bar's top (z = 1.0), and the centre
    of mass under the top; a cloth lying flat would keep every vertex above it."""
    from hangnet.sim.blender import BlenderSimulator

    cfg = Config()
    sim = BlenderSimulator(cfg)
    start = sim.rest + np.array([0.0, 0.0, 1.2])
    frames = sim.drop(start[None], 72)  # 3 s
    assert np.isfinite(frames).all()
    last = frames[0, -1]
    half = cfg.garment.width_m / 2
    assert cfg.protocol.floor_threshold_m < last[:, 2].mean() < 1.0
    for side in (last[:, 0] < 0, last[:, 0] > 0):
        assert side.sum() > 0.3 * len(last), "the cloth slid to one side of the bar"
        assert last[side, 2].min() < 1.0 - half * np.sin(np.radians(30))


def test_the_hanging_start_puts_the_centre_below_the_pin():
    from hangnet.sim.blender import hanging_sheet
    from hangnet.sim.garment import build_garment

    cfg = Config()
    rest = build_garment(cfg.garment, cfg.material).rest_positions.numpy().astype(float)
    for vertex in (0, 10, 37, 220):
        sheet = hanging_sheet(rest, vertex)
        assert np.allclose(sheet[vertex], 0.0)
        centre = sheet.mean(0)
        if vertex != 220:  # the centre vertex: the sheet stays flat
            assert abs(centre[0]) < 1e-9 and abs(centre[1]) < 1e-9 and centre[2] < 0
        # A rigid turn keeps every distance.
        d0 = np.linalg.norm(rest[:, None] - rest[None], axis=-1)
        assert np.allclose(np.linalg.norm(sheet[:, None] - sheet[None], axis=-1), d0)


@pytest.fixture(scope="module")
def blender_dataset(blender, tmp_path_factory):
    root = tmp_path_factory.mktemp("blender-data")
    cfg = small_blender_config()
    cfg.save(root / "tiny.yaml")
    out = root / "tiny.zarr"
    _generate_tiny(root, out, workers=2)
    return root, out


def _generate_tiny(root, out, workers: int) -> str:
    """`hangnet generate` of the module's 8-sample Blender dataset; returns its stdout."""
    code, stdout, err = _cli(
        ["generate", "--config", root / "tiny.yaml", "--n", 8, "--seed", 3, "--out", out,
         "--workers", workers, "--batch", 4]
    )  # fmt: skip
    assert code == 0, err
    return stdout


def _cli(args):
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "hangnet.cli", *map(str, args)], capture_output=True, text=True
    )
    return proc.returncode, proc.stdout, proc.stderr


def test_a_blender_dataset_loads_with_the_common_reader(blender, blender_dataset):
    _, out = blender_dataset
    ds = Dataset(out)
    assert ds.config.engine.name == "blender"
    assert ds.config.engine.version == blender[1]
    assert (ds.status == 1).sum() >= 6
    ok = ds.status == 1
    com = ds["com"][:]
    assert com.shape == (8, 51, 3)
    floor = (com[:, -1, 2] < 0.81).astype(np.uint8)
    assert (ds["floor"][:][ok] == floor[ok]).all()
    assert "engine    blender" in ds.info()


def test_blender_depth_equals_the_default_cameras_depth_for_the_same_geometry(blender_dataset):
    from hangnet.sim.camera import Camera
    from hangnet.sim.garment import build_garment
    from hangnet.sim.world import World

    _, out = blender_dataset
    ds = Dataset(out)
    cfg = ds.config
    camera = Camera.from_config(cfg.camera)
    garment = build_garment(cfg.garment, cfg.material)
    ok = np.flatnonzero(ds.status == 1)
    verts = torch.tensor(ds["verts_release"][:][ok].astype(np.float32))
    ours = camera.depth_mm(
        verts, garment.triangles, camera.scene_depth(World.from_config(cfg.scene))
    )
    theirs = ds["depth_mm"][:][ok]
    diff = np.abs(ours.astype(int) - theirs.astype(int))
    assert (theirs > 0).mean() > 0.05
    # float16 vertices at ~1.5 m are good to about 1 mm; silhouettes may move a pixel.
    assert (diff <= 3).mean() > 0.99


def test_blender_datasets_do_not_depend_on_the_worker_count(blender, blender_dataset):
    root, out = blender_dataset
    again = root / "again.zarr"
    _generate_tiny(root, again, workers=1)
    a, b = Dataset(out), Dataset(again)
    for name in ("depth_mm", "com", "floor", "status", "verts_release"):
        assert np.array_equal(a[name][:], b[name][:]), name


def test_a_crash_inside_blender_fails_that_trial_not_the_run(blender, monkeypatch):
    from hangnet.sim.blender import BlenderSimulator

    monkeypatch.setenv("HANGNET_BLENDER_CRASH_AT_TRIAL", "1")  # the worker aborts there
    batch = BlenderSimulator(small_blender_config()).run(sample_seeds(5, np.arange(3)))
    assert batch.status.tolist()[1] == 2
    assert "crashed" in batch.reasons[1]
    assert batch.status[0] == 1 and batch.status[2] == 1


def test_without_bpy_the_blender_engine_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setenv("HANGNET_BLENDER_PYTHON", sys.executable)  # hangnet's Python: no bpy
    code, out, err = run_cli(
        ["generate", "--engine", "blender", "--n", 2, "--out", tmp_path / "x.zarr"], capsys
    )
    assert code != 0
    assert "make install-blender" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_small_crosscheck_reports_consistent_numbers(blender, tmp_path):
    from hangnet.eval.crosscheck import crosscheck

    cfg = small_blender_config().with_seed(11)
    summary = crosscheck(cfg, 6, tmp_path / "cc", workers=2, progress=False)
    for name in ("report.md", "crosscheck.json", "offset.png", "com_gap.png", "trials.npz"):
        assert (tmp_path / "cc" / name).stat().st_size > 0
    assert np.sum(summary["confusion"]) == summary["both_ok"]
    trials = np.load(tmp_path / "cc" / "trials.npz")
    for name in ("hangnet", "blender"):
        ok = trials[f"{name}_status"] == 1
        assert summary["engines"][name]["ok"] == ok.sum()
        rate = 1 - trials[f"{name}_floor"][ok].mean()
        assert summary["engines"][name]["hang_rate"] == pytest.approx(rate)
    same = (trials["hangnet_floor"] == trials["blender_floor"])[
        (trials["hangnet_status"] == 1) & (trials["blender_status"] == 1)
    ]
    assert summary["agreement"] == pytest.approx(same.mean())
    c = np.asarray(summary["confusion"]) / summary["both_ok"]
    chance = c.sum(1) @ c.sum(0)
    assert summary["chance_agreement"] == pytest.approx(chance)
    if chance < 1:
        assert summary["kappa"] == pytest.approx((same.mean() - chance) / (1 - chance))
    assert json.loads((tmp_path / "cc" / "crosscheck.json").read_text())["n"] == 6
    assert "Label agreement" in (tmp_path / "cc" / "report.md").read_text()


def test_a_setting_this_blender_lacks_stops_the_run_naming_version_and_feature(
    blender, tmp_path, capsys
):
    cfg = small_blender_config()
    blender_cfg = cfg.engine.blender.model_copy(update={"cloth_settings": {"warp_drive": 1.0}})
    cfg = cfg.model_copy(update={"engine": cfg.engine.model_copy(update={"blender": blender_cfg})})
    cfg.save(tmp_path / "c.yaml")
    code, _, err = run_cli(
        ["generate", "--config", tmp_path / "c.yaml", "--n", 2, "--out", tmp_path / "x.zarr"],
        capsys,
    )
    assert code != 0 and "Traceback" not in err
    assert f"Blender {blender[1]}" in err and "warp_drive" in err and "cloth" in err


def test_a_blender_run_resumes_only_the_missing_samples_to_the_same_result(
    blender, blender_dataset, tmp_path
):
    import shutil

    import zarr

    root, out = blender_dataset
    partial = tmp_path / "partial.zarr"
    shutil.copytree(out, partial)
    group = zarr.open_group(str(partial), mode="r+")
    status = group["status"][:]
    status[4:] = 0  # the second shard never finished
    group["status"][:] = status
    group["com"][4:] = 0
    assert "(4 trials run" in _generate_tiny(root, partial, workers=1)
    a, b = Dataset(out), Dataset(partial)
    for name in ("depth_mm", "com", "floor", "status"):
        assert np.array_equal(a[name][:], b[name][:]), name


def test_a_blender_trial_does_not_depend_on_the_trials_before_it(blender):
    from hangnet.sim.blender import BlenderSimulator

    sim = BlenderSimulator(small_blender_config())
    seeds = sample_seeds(8, np.arange(3))
    together = sim.run(seeds)  # one Blender process runs all three in turn
    alone = sim.run(seeds[2:])
    assert np.array_equal(together.com[2], alone.com[0])
    assert np.array_equal(together.depth_mm[2], alone.depth_mm[0])


def test_cloth_settings_cannot_override_what_the_trial_drives():
    from hangnet.config import BlenderConfig, config_from_dict

    with pytest.raises(HangnetError, match="air_damping"):
        config_from_dict({"engine": {"blender": {"cloth_settings": {"air_damping": 1.0}}}})
    assert BlenderConfig(cloth_settings={"bending_model": "LINEAR"}).cloth_settings


def test_a_flat_start_in_blender_is_held_at_its_pin_for_the_hold_time(blender):
    """The paper preset's protocol (the published code's) in Blender: laid flat at
    the pin, held for 200/24 s whether static or not, then released."""
    from hangnet.sim.blender import BlenderSimulator

    cfg = hangnet.preset("paper").with_engine("blender")
    batch = BlenderSimulator(cfg).run(sample_seeds(0, np.arange(2)))
    assert (batch.status == 1).all()
    assert batch.settle_s == pytest.approx([200 / 24] * 2)
    released = batch.verts_release.astype(np.float32)
    at_pin = released[np.arange(2), batch.pin_vertex]
    assert at_pin == pytest.approx(batch.pin_xyz, abs=2e-3)  # float16 storage
    assert (batch.com[:, 0, 2] < batch.pin_xyz[:, 2] - 0.1).all()  # hanging from the pin
