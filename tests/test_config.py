"""Configs: the paper preset, round trips through files, and one-line errors for bad keys."""

import subprocess
import sys

import pytest
from pydantic import BaseModel

from hangnet.config import BlenderConfig, Config, EngineConfig, config_from_dict, load_config
from hangnet.config.scene import (
    Box,
    CameraConfig,
    Capsule,
    GarmentConfig,
    MaterialConfig,
    Plane,
    SceneConfig,
)
from hangnet.config.trials import (
    GenerationConfig,
    ProtocolConfig,
    RandomiseConfig,
    SamplingConfig,
    SolverConfig,
)
from hangnet.errors import HangnetError
from hangnet.presets import preset, published


def test_the_default_preset_is_the_published_setup():
    """`paper`, what the CLI uses without --preset, is the published code's setup."""
    from hangnet.cli import named_config

    cfg = named_config(None, None)
    assert cfg == preset("paper") == published()
    assert cfg.protocol.start == "flat" and cfg.garment.resolution == (12, 12)
    assert (cfg.camera.width, cfg.camera.height) == (320, 240)


def test_paper_text_preset_is_config_defaults_and_matches_section_4_1_1():
    cfg = preset("paper-text")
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


def nondefault_config() -> Config:
    """A value other than the default in every section, nested ones included."""
    return Config(
        engine=EngineConfig(name="blender", version="5.0.1", blender=BlenderConfig(
            quality=7, bending_stiffness=0.25, collision_distance_m=0.006, self_collision=False,
            cloth_settings={"vel_damping": 0.9, "use_dynamic_mesh": True,
                            "bending_model": "LINEAR"},
            time_scale=1.25)),
        scene=SceneConfig(primitives=[
            Plane(point=(0.0, 0.0, 0.02), normal=(0.0, 0.1, 1.0)),
            Capsule(start=(0.1, -0.6, 1.1), end=(0.1, 0.6, 1.1), radius=0.012),
            Box(center=(0.5, 0.0, 0.4), half_extents=(0.2, 0.3, 0.4), yaw_deg=30.0),
        ], gravity=(0.0, 0.0, -9.8)),
        garment=GarmentConfig(kind="mesh", mesh_path="garments/shirt.obj", mesh_scale=0.01,
                              width_m=0.6, height_m=0.7, resolution=(15, 25), edge_m=0.04,
                              mass_kg=0.2),
        material=MaterialConfig(stretch_compliance=2e-5, shear_compliance=5e-4,
                                bend_compliance=0.1, thickness_m=0.003, friction=0.25,
                                damping_per_s=0.5, self_collision_m=0.006),
        sampling=SamplingConfig(distribution="uniform", pin_min=(0.0, -0.4, 1.3),
                                pin_max=(0.04, 0.2, 1.7), pin_mean=(0.02, -0.1, 1.6),
                                pin_std=(0.0, 0.3, 0.1), pin_clearance_m=0.0,
                                pin_vertices=[0, 20, 440], yaw_range_deg=90.0),
        camera=CameraConfig(width=320, height=200, position=(2.0, 0.5, 1.4),
                            forward=(-2.0, -0.4, -0.5), up=(0.0, 0.0, 1.0), hfov_deg=50.0,
                            max_range_m=3.0),
        solver=SolverConfig(substeps_per_frame=48, held_substeps_per_frame=64,
                            max_speed_m_s=20.0),
        protocol=ProtocolConfig(frame_dt_s=0.02, n_frames=26, floor_threshold_m=0.7,
                                settle_max_s=5.0, settle_speed_m_s=0.02,
                                pinned_damping_per_s=2.0, lower_speed_m_s=0.25,
                                start="flat", release="timed", hold_s=4.0),
        generation=GenerationConfig(batch_size=96, chunk_size=32),
        randomise=RandomiseConfig(camera_shift_m=(-0.02, 0.03), camera_turn_deg=(-1.0, 2.0),
                                  stretch_compliance_scale=(0.5, 2.0),
                                  bend_compliance_scale=(0.25, 1.5),
                                  friction_scale=(0.5, 1.5), thickness_scale=(0.75, 1.25)),
        seed=12345,
    )  # fmt: skip


# The same config as a user would write it by hand.
NONDEFAULT_TOML = """
seed = 12345

[engine]
name = "blender"
version = "5.0.1"

[engine.blender]
quality = 7
bending_stiffness = 0.25
collision_distance_m = 0.006
self_collision = false
time_scale = 1.25
cloth_settings = { vel_damping = 0.9, use_dynamic_mesh = true, bending_model = "LINEAR" }

[scene]
gravity = [0.0, 0.0, -9.8]

[[scene.primitives]]
kind = "plane"
point = [0.0, 0.0, 0.02]
normal = [0.0, 0.1, 1.0]

[[scene.primitives]]
kind = "capsule"
start = [0.1, -0.6, 1.1]
end = [0.1, 0.6, 1.1]
radius = 0.012

[[scene.primitives]]
kind = "box"
center = [0.5, 0.0, 0.4]
half_extents = [0.2, 0.3, 0.4]
yaw_deg = 30.0

[garment]
kind = "mesh"
mesh_path = "garments/shirt.obj"
mesh_scale = 0.01
width_m = 0.6
height_m = 0.7
resolution = [15, 25]
edge_m = 0.04
mass_kg = 0.2

[material]
stretch_compliance = 2e-5
shear_compliance = 5e-4
bend_compliance = 0.1
thickness_m = 0.003
friction = 0.25
damping_per_s = 0.5
self_collision_m = 0.006

[sampling]
distribution = "uniform"
pin_min = [0.0, -0.4, 1.3]
pin_max = [0.04, 0.2, 1.7]
pin_mean = [0.02, -0.1, 1.6]
pin_std = [0.0, 0.3, 0.1]
pin_clearance_m = 0.0
pin_vertices = [0, 20, 440]
yaw_range_deg = 90.0

[camera]
width = 320
height = 200
position = [2.0, 0.5, 1.4]
forward = [-2.0, -0.4, -0.5]
hfov_deg = 50.0
max_range_m = 3.0

[solver]
substeps_per_frame = 48
held_substeps_per_frame = 64
max_speed_m_s = 20.0

[protocol]
frame_dt_s = 0.02
n_frames = 26
floor_threshold_m = 0.7
settle_max_s = 5.0
settle_speed_m_s = 0.02
pinned_damping_per_s = 2.0
lower_speed_m_s = 0.25
start = "flat"
release = "timed"
hold_s = 4.0

[generation]
batch_size = 96
chunk_size = 32

[randomise]
camera_shift_m = [-0.02, 0.03]
camera_turn_deg = [-1.0, 2.0]
stretch_compliance_scale = [0.5, 2.0]
bend_compliance_scale = [0.25, 1.5]
friction_scale = [0.5, 1.5]
thickness_scale = [0.75, 1.25]
"""


def test_every_section_of_the_nondefault_config_differs_from_the_default():
    # Otherwise a save that dropped that section would still round-trip.
    cfg, default = nondefault_config(), Config()
    # The robot and the room refuse the Blender engine that this config names:
    # tests/test_picture.py saves and reloads them.
    for section in set(Config.model_fields) - {"robot", "room"}:
        assert getattr(cfg, section) != getattr(default, section), section
        if isinstance(getattr(default, section), BaseModel):
            # The camera's up stays +Z. The towel's size factors refuse the
            # nondefault mesh garment: tests/test_randomise.py saves and reloads them.
            kept = ("up", "garment_size_scale", "garment_aspect_scale", "robot")
            for key in type(getattr(default, section)).model_fields:
                if key not in kept:
                    assert getattr(getattr(cfg, section), key) != getattr(
                        getattr(default, section), key), f"{section}.{key}"  # fmt: skip


def assert_hand_written_values(cfg: Config):
    """Values read back from where a user wrote them, with their types."""
    plane, capsule, box = cfg.scene.primitives
    assert isinstance(plane, Plane) and plane.normal == (0.0, 0.1, 1.0)
    assert isinstance(capsule, Capsule) and capsule.radius == 0.012
    assert isinstance(box, Box) and box.yaw_deg == 30.0 and box.half_extents == (0.2, 0.3, 0.4)
    assert cfg.engine.blender.cloth_settings == {"vel_damping": 0.9, "use_dynamic_mesh": True,
                                                 "bending_model": "LINEAR"}  # fmt: skip
    assert cfg.engine.blender.cloth_settings["use_dynamic_mesh"] is True  # a bool, not 1.0
    assert cfg.engine.blender.collision_distance_m == 0.006
    assert cfg.engine.blender.self_collision is False and cfg.engine.version == "5.0.1"
    assert cfg.garment.mesh_path == "garments/shirt.obj" and cfg.garment.resolution == (15, 25)
    assert cfg.material.stretch_compliance == 2e-5 and cfg.material.friction == 0.25
    assert cfg.sampling.pin_vertices == [0, 20, 440] and cfg.sampling.yaw_range_deg == 90.0
    assert cfg.camera.width == 320 and cfg.camera.height == 200 and cfg.camera.hfov_deg == 50.0
    assert cfg.camera.forward == (-2.0, -0.4, -0.5) and cfg.camera.look_at is None
    assert cfg.sampling.distribution == "uniform" and cfg.sampling.pin_max == (0.04, 0.2, 1.7)
    assert cfg.solver.held_substeps_per_frame == 64
    assert cfg.protocol.n_frames == 26 and cfg.protocol.frame_dt_s == 0.02
    assert cfg.generation.chunk_size == 32 and cfg.seed == 12345


def test_a_hand_written_toml_file_loads_as_written(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(NONDEFAULT_TOML)
    cfg = load_config(path)
    assert cfg == nondefault_config()
    assert_hand_written_values(cfg)


@pytest.mark.parametrize("suffix", [".yaml", ".toml"])
def test_a_nondefault_config_round_trips_through_files(tmp_path, suffix):
    cfg = nondefault_config()
    path = tmp_path / f"c{suffix}"
    cfg.save(path)
    loaded = load_config(path)
    assert loaded == cfg
    assert_hand_written_values(loaded)
    # A `None` (Blender's default contact distance) is left out of TOML, which has no
    # null, and must read back as None, not as the value it had before.
    data = cfg.to_dict()
    data["engine"]["blender"]["collision_distance_m"] = None
    unset = config_from_dict(data)
    unset.save(path, force=True)  # over the first: refused without force
    assert load_config(path).engine.blender.collision_distance_m is None
    assert load_config(path) == unset


def test_a_saved_toml_file_holds_each_hand_written_value_where_a_user_writes_it(tmp_path):
    import tomllib

    def assert_within(written, saved, where="") -> None:
        if isinstance(written, dict):
            for key, value in written.items():
                assert key in saved, f"{where}{key} missing from the saved file"
                assert_within(value, saved[key], f"{where}{key}.")
        elif isinstance(written, list) and written and isinstance(written[0], dict):
            assert len(saved) == len(written), where
            for k, (a, b) in enumerate(zip(written, saved)):
                assert_within(a, b, f"{where}{k}.")
        else:
            assert saved == written, where

    nondefault_config().save(tmp_path / "c.toml")
    assert_within(tomllib.loads(NONDEFAULT_TOML), tomllib.loads((tmp_path / "c.toml").read_text()))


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

    from hangnet.sim.sampling import sample_pins, sample_seeds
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
    from hangnet.sim.sampling import sample_pins

    cfg = config_from_dict(
        {"sampling": {"pin_mean": [0.0, 0.0, 1.0], "pin_std": [0, 0, 0], "pin_clearance_m": 0.02}}
    )
    with pytest.raises(HangnetError, match="pin_clearance_m") as err:
        sample_pins(cfg, [1, 2, 3], 441)
    assert "\n" not in str(err.value)


# The paper's published code draws the pin uniformly in this box (issue text:
# x in [-0.01, 0.01], y in [-0.40, 0.40], z in [1.3, 1.7]).
BOX = {"distribution": "uniform", "pin_min": [-0.01, -0.4, 1.3], "pin_max": [0.01, 0.4, 1.7]}


def test_uniform_pins_fill_their_box_evenly():
    """Every pin lies in the box, each quarter of each axis holds a quarter of
    them (within 4 standard errors), and the moments are the box's."""
    import numpy as np

    from hangnet.sim.sampling import sample_pins, sample_seeds

    cfg = config_from_dict({"sampling": BOX})
    _, xyz, _ = sample_pins(cfg, sample_seeds(0, np.arange(4000)), 441)
    lo, hi = np.array(BOX["pin_min"]), np.array(BOX["pin_max"])
    assert ((xyz >= lo) & (xyz <= hi)).all()
    quarters = np.floor((xyz - lo) / (hi - lo) * 4).clip(0, 3)
    for axis in range(3):
        share = np.bincount(quarters[:, axis].astype(int), minlength=4) / len(xyz)
        assert np.abs(share - 0.25).max() < 4 * np.sqrt(0.25 * 0.75 / len(xyz))
    assert cfg.sampling.location_mean() == pytest.approx((0.0, 0.0, 1.5))
    assert cfg.sampling.location_std() == pytest.approx((0.02, 0.8, 0.4) / np.sqrt(12))


@pytest.mark.parametrize(
    "sampling, expected",
    [
        ({**BOX, "pin_min": [-0.01, 0.5, 1.3]}, "pin_min.y = 0.5 is above pin_max.y = 0.4"),
        ({"distribution": "uniform", "pin_min": [0, 0, 1]}, "needs pin_min and pin_max"),
        ({"pin_min": [0, 0, 1], "pin_max": [0, 0, 2]}, "apply to distribution: uniform only"),
        ({**BOX, "pin_min": [-0.01, -0.4, -0.1]}, "puts pins under a plane"),
    ],
)
def test_a_bad_pin_box_is_one_line_naming_it(sampling, expected):
    with pytest.raises(HangnetError) as err:
        config_from_dict({"sampling": sampling})
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_a_camera_by_forward_vector_and_horizontal_fov_is_the_same_camera():
    """The published code's camera: 320 x 240, 58 degrees across, so 45.15 up
    and a focal length of 160 / tan(29 degrees) px; looking along `forward` is
    looking at position + forward."""
    import math

    import numpy as np

    from hangnet.sim.camera import Camera

    position, forward = (0.8636, 1.0357, 0.8729), (-0.7080, -0.6710, 0.2203)
    common = {"width": 320, "height": 240, "position": position, "up": (0.1562, 0.1554, 0.9754)}
    by_forward = Camera.from_config(CameraConfig(**common, forward=forward, hfov_deg=58.0))
    target = tuple(p + f for p, f in zip(position, forward))
    vfov = 2 * math.degrees(math.atan(math.tan(math.radians(29)) * 240 / 320))
    by_target = Camera.from_config(CameraConfig(**common, look_at=target, vfov_deg=vfov))
    assert by_forward.fx == pytest.approx(160 / math.tan(math.radians(29)))
    assert (by_forward.fx, by_forward.fy) == pytest.approx((by_target.fx, by_target.fy))
    np.testing.assert_allclose(by_forward.world_from_camera, by_target.world_from_camera,
                               atol=1e-12)  # fmt: skip
    assert vfov == pytest.approx(45.15, abs=0.01)


@pytest.mark.parametrize(
    "camera, expected",
    [
        ({"forward": [0, 0, -1]}, "up is parallel to the viewing direction"),
        ({"forward": [1, 0, 0], "look_at": [0, 0, 1]}, "give look_at or forward, not both"),
        ({"hfov_deg": 50, "vfov_deg": 40}, "give vfov_deg or hfov_deg, not both"),
        ({"width": 0}, "camera.width"),
    ],
)
def test_a_bad_camera_is_one_line_naming_it(tmp_path, camera, expected):
    import yaml

    path = tmp_path / "cam.yaml"
    path.write_text(yaml.safe_dump({"camera": camera}))
    res = run_cli("generate", "--config", str(path), "--n", "4", "--out", str(tmp_path / "o.zarr"))
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert expected in res.stderr and res.stderr.strip().count("\n") == 0, res.stderr
    assert not (tmp_path / "o.zarr").exists()
