"""The robot and the room in the depth image: drawn exactly, never part of the physics.

- The z-buffered gripper covers the pixels that ray casting its boxes covers,
  at the same depth, for every approach and wrist roll.
- A robot and a room change a trial's depth image only: every other array is
  bit for bit the same, and a config without them is the config it was.
- The room stands behind the held garment: every garment pixel keeps its depth.
- A gripper mesh that is missing or not a mesh is one clear error.
"""

import numpy as np
import pytest
import torch

from hangnet.config.robot import ParallelGripper, RobotConfig, RoomConfig
from hangnet.errors import HangnetError
from hangnet.presets import preset
from hangnet.sim import raycast
from hangnet.sim.camera import Camera
from hangnet.sim.picture import Picture
from hangnet.sim.robot import RobotDraw, gripper_frame, robot_mesh
from hangnet.sim.room import box_row
from hangnet.sim.trial import Simulator


def paper_camera():
    return Camera.from_config(preset("paper").camera)


def gripper_boxes(g: ParallelGripper, draw: RobotDraw, held: np.ndarray, pose) -> list:
    """The built-in gripper's three boxes as ray caster rows, posed as the robot is."""
    (px, py, pz), (fx, fy, fz), gap = g.palm_m, g.finger_m, g.opening_m / 2
    local = [((gap + fx / 2, 0, fz / 2), (fx / 2, fy / 2, fz / 2)),
             ((-gap - fx / 2, 0, fz / 2), (fx / 2, fy / 2, fz / 2)),
             ((0, 0, fz + pz / 2), (px / 2, py / 2, pz / 2))]  # fmt: skip
    frame = gripper_frame(draw, pose)
    return [box_row(held + frame @ np.array(c), h, frame) for c, h in local]


@pytest.mark.parametrize(
    "approach, roll, tilt", [("above", 0.0, 0.0), ("side", 35.0, 10.0), ("behind", -80.0, 20.0)]
)
def test_the_drawn_gripper_covers_the_pixels_its_boxes_cover(approach, roll, tilt):
    camera = paper_camera()
    robot = RobotConfig(approach=approach, forearm_length_m=0.0)
    draw = RobotDraw(approach, tilt, 40.0, roll, 1.0, 0.0, 0.08)
    held = np.array([0.0, 0.1, 1.45])
    verts, tris = robot_mesh(robot, draw, held, camera.world_from_camera)
    drawn = camera.garment_depth(torch.from_numpy(verts[None]).float(), torch.from_numpy(tris))[0]
    rows = np.array(gripper_boxes(robot.gripper, draw, held, camera.world_from_camera))
    reference = raycast.scene_depth(camera, (np.zeros((0, 6)), np.zeros((0, 7)), rows))
    mine, theirs = np.isfinite(drawn.numpy()), np.isfinite(reference)
    assert theirs.sum() > 200  # the gripper is in view, at a size worth comparing
    # A pixel centre within float32 rounding of an edge may fall either way.
    assert (mine != theirs).sum() <= 2
    both = mine & theirs
    np.testing.assert_allclose(drawn.numpy()[both], reference[both], atol=1e-5)


def robot_room_config():
    base = preset("tiny")
    return base.model_copy(
        update={
            "robot": RobotConfig(),
            "room": RoomConfig(wall_probability=1.0, table_probability=1.0, boxes=(1, 3)),
        }
    )


def test_a_robot_and_a_room_change_the_depth_image_only():
    seeds = np.array([11, 12, 13], np.uint64)
    plain = Simulator(preset("tiny")).run(seeds)
    drawn = Simulator(robot_room_config()).run(seeds)
    for name in plain.__dataclass_fields__:
        a, b = getattr(plain, name), getattr(drawn, name)
        if name == "depth_mm":
            assert (a != b).any(axis=(1, 2)).all()  # every trial's picture shows them
        elif name == "background_mm":
            assert a is None and b.shape == drawn.depth_mm.shape  # the room's trials only
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_a_config_without_robot_or_room_has_no_such_keys():
    """So that every dataset and model of such a config is stamped as before."""
    data = preset("paper").to_dict()
    assert "robot" not in data and "room" not in data and "robot" not in data["randomise"]
    assert "robot" in robot_room_config().to_dict()


def test_the_room_stands_behind_the_held_garment():
    """Where the garment is seen without the room, it is seen with it, at its depth."""
    cfg = preset("paper").model_copy(
        update={
            "room": RoomConfig(
                wall_probability=1.0,
                wall_distance_m=(0.05, 0.1),
                table_probability=1.0,
                clutter_distance_m=(0.05, 0.1),
                boxes=(3, 3),
            )
        }  # fmt: skip
    )
    camera = paper_camera()
    picture = Picture(cfg, camera)
    seeds = np.array([5, 6], np.uint64)
    sim = Simulator(preset("paper"))
    batch = sim.run(seeds)
    for k, seed in enumerate(seeds):
        garment = batch.released[k]
        room = picture.room_depth(camera, int(seed), garment.numpy())
        alone = camera.garment_depth(garment[None], sim.garment.triangles)[0]
        seen = torch.isfinite(alone) & (alone < sim.scene_depth)
        assert seen.sum() > 100
        assert (room[seen] > alone[seen]).all()


def test_a_gripper_mesh_that_is_missing_or_not_a_mesh_is_one_clear_error(tmp_path):
    from hangnet.config.robot import MeshGripper

    camera = paper_camera()
    draw = RobotDraw("above", 0.0, 0.0, 0.0, 1.0, 0.3, 0.08)
    bad = tmp_path / "gripper.obj"
    bad.write_text("this is not a mesh\n")
    for path, message in ((tmp_path / "none.stl", "does not exist"), (bad, "gripper.obj")):
        robot = RobotConfig(gripper=MeshGripper(path=str(path)))
        with pytest.raises(HangnetError, match=message) as info:
            robot_mesh(robot, draw, np.zeros(3), camera.world_from_camera)
        assert "\n" not in str(info.value)


def test_a_gripper_mesh_file_is_drawn_where_its_triangles_are(tmp_path):
    """A box exported as STL, drawn as the gripper, covers what ray casting the box covers."""
    import trimesh

    from hangnet.config.robot import MeshGripper

    path = tmp_path / "gripper.stl"
    trimesh.creation.box(extents=(60.0, 40.0, 80.0)).export(path)  # millimetres, centred
    robot = RobotConfig(gripper=MeshGripper(path=str(path), scale=0.001), forearm_length_m=0.0)
    camera = paper_camera()
    draw = RobotDraw("side", 0.0, 0.0, 30.0, 1.0, 0.0, 0.08)
    held = np.array([0.0, -0.1, 1.35])
    verts, tris = robot_mesh(robot, draw, held, camera.world_from_camera)
    drawn = camera.garment_depth(torch.from_numpy(verts[None]).float(), torch.from_numpy(tris))[0]
    frame = gripper_frame(draw, camera.world_from_camera)
    row = box_row(held, (0.03, 0.02, 0.04), frame)
    reference = raycast.scene_depth(camera, (np.zeros((0, 6)), np.zeros((0, 7)), row[None]))
    mine, theirs = np.isfinite(drawn.numpy()), np.isfinite(reference)
    assert theirs.sum() > 200 and (mine != theirs).sum() <= 0.02 * theirs.sum()


def test_the_config_refuses_a_robot_it_cannot_draw():
    from hangnet.config import config_from_dict

    data = preset("paper").to_dict()
    with pytest.raises(HangnetError, match="give the robot section too"):
        config_from_dict({**data, "randomise": {**data["randomise"], "robot": {}}})
    with pytest.raises(HangnetError, match="drawn by hangnet's engine only"):
        config_from_dict({**data, "robot": {}, "engine": {"name": "blender"}})


def test_a_dataset_with_a_room_stores_each_trials_background(tmp_path):
    """The background is the picture without garment and robot: only they differ from
    it, each nearer than what it hides, and the room is in it."""
    from hangnet.api import generate, open_dataset

    cfg = robot_room_config()
    generate(cfg, 8, tmp_path / "room.zarr", seed=3, progress=False)
    ds = open_dataset(tmp_path / "room.zarr")
    depth, background = ds["depth_mm"], ds["background_mm"]
    far = np.iinfo(np.uint16).max
    seen, behind = (np.where(a == 0, far, a).astype(np.int64) for a in (depth, background))
    assert (seen <= behind).all()  # garment and robot stand in front of the background
    differs = (seen != behind).mean(axis=(1, 2))
    assert (differs > 0).all() and (differs < 0.3).all()
    empty = Simulator(preset("tiny")).camera.to_mm(Simulator(preset("tiny")).scene_depth[None])
    assert (background != empty).any(axis=(1, 2)).all()  # every trial's wall is in view


@pytest.mark.parametrize("suffix", [".yaml", ".toml"])
def test_a_robot_and_a_room_round_trip_through_config_files(tmp_path, suffix):
    from hangnet.config import load_config
    from hangnet.config.robot import MeshGripper

    cfg = preset("paper-robot").model_copy(update={
        "robot": RobotConfig(gripper=MeshGripper(path="g.stl", scale=0.001), approach="behind",
                             forearm_length_m=0.2, forearm_thickness_m=0.05, wrist_roll_deg=10),
    })  # fmt: skip
    path = tmp_path / f"robot{suffix}"
    cfg.save(path)
    assert load_config(path) == cfg
