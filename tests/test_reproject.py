"""A real camera's depth images remapped to a model's camera (models/reproject.py)."""

import json

import numpy as np
import pytest
from cli_helper import run_cli

from hangnet.errors import HangnetError
from hangnet.models.depth_input import write_png_mm
from hangnet.models.reproject import read_intrinsics, reproject

# A 320 x 240 sensor (OpenCV intrinsics) and hangnet's 240 x 240 paper camera.
SENSOR_CV = {"fx": 290.0, "fy": 290.0, "cx": 159.5, "cy": 119.5, "width": 320, "height": 240}
TARGET = {"fx": 207.846, "fy": 207.846, "cx": 120.0, "cy": 120.0, "width": 240, "height": 240}


def plane_depth(intr: dict, normal=(0.1, -0.05, 1.0), d=1.3) -> np.ndarray:
    """The depth (mm) of the plane n . P = d through each pixel centre, hangnet convention."""
    v, u = np.mgrid[0 : int(intr["height"]), 0 : int(intr["width"])] + 0.5
    x, y = (u - intr["cx"]) / intr["fx"], (v - intr["cy"]) / intr["fy"]
    z = d / (normal[0] * x + normal[1] * y + normal[2])
    return np.round(z * 1000).astype(np.uint16)


def test_a_plane_seen_by_another_camera_lands_where_the_model_camera_sees_it(tmp_path):
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(SENSOR_CV))
    source = read_intrinsics(path)
    assert source["cx"] == 160.0  # OpenCV's 159.5 is 160 on pixel corners
    remapped = reproject(plane_depth(source), source, TARGET)
    direct = plane_depth(TARGET)
    # Inside the sensor's field of view every target pixel receives a point
    # (1.4 sensor pixels per target pixel), within the plane's change over a pixel.
    v, u = np.mgrid[0:240, 0:240] + 0.5
    slope_x, slope_y = (u - 120) / 207.846, (v - 120) / 207.846
    margin = 1 / 207.846  # a target pixel's width, as a slope
    inside = (np.abs(slope_x) < 160 / 290 - margin) & (np.abs(slope_y) < 120 / 290 - margin)
    outside = (np.abs(slope_x) > 160 / 290 + margin) | (np.abs(slope_y) > 120 / 290 + margin)
    assert inside.sum() > 30_000 and outside.sum() > 10_000
    assert (remapped[inside] > 0).all()
    slope_mm = max(np.abs(np.diff(direct.astype(int), axis=a)).max() for a in (0, 1)) + 1
    assert np.abs(remapped[inside].astype(int) - direct[inside]).max() <= slope_mm
    assert (remapped[outside] == 0).all()  # outside the sensor's view: no return


def test_the_nearest_point_wins_and_a_batch_remaps_each_image():
    source = {**TARGET}
    image = np.full((240, 240), 1500, np.uint16)
    image[100:140, 100:140] = 900
    same = reproject(image, source, TARGET)
    np.testing.assert_array_equal(same, image)  # the same camera: the identity
    half = {**TARGET, "fx": TARGET["fx"] / 2, "fy": TARGET["fy"] / 2, "width": 120,
            "height": 120, "cx": 60.0, "cy": 60.0}  # fmt: skip
    small = reproject(np.stack([image, image]), source, half)
    assert small.shape == (2, 120, 120) and (small[:, 50:70, 50:70] == 900).all()


@pytest.mark.parametrize(
    "content, message",
    [
        ({"fx": 290, "fy": 290, "cx": 160}, "intrinsics lack cy"),
        ({"fx": -1, "fy": 290, "cx": 160, "cy": 120}, "fx and fy must be positive"),
        ({"fx": "wide", "fy": 290, "cx": 160, "cy": 120}, "fx must be a number"),
        ([1, 2, 3], "must be a JSON object"),
    ],
)
def test_bad_intrinsics_are_one_line(tmp_path, content, message):
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(content))
    with pytest.raises(HangnetError, match=message) as err:
        read_intrinsics(path)
    assert "\n" not in str(err.value)


def test_predict_remaps_a_sensor_png_to_the_shipped_model(tmp_path, capsys):
    """A 320 x 240 16-bit PNG: refused without --intrinsics (wrong size), predicted
    with them; an 8-bit PNG and a size that contradicts the intrinsics are refused."""
    from PIL import Image

    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(SENSOR_CV))
    png = write_png_mm(tmp_path / "sensor.png", plane_depth(read_intrinsics(cam)))
    code, _, err = run_cli(["predict", "pretrained/paper-text-classify", png], capsys)
    assert code == 1 and "the model expects 240x240" in err
    code, out, err = run_cli(["predict", "pretrained/paper-text-classify", png, "--intrinsics", cam,
                              "--json"], capsys)  # fmt: skip
    assert code == 0, err
    assert 0 <= json.loads(out)["p_floor"] <= 1
    Image.fromarray(np.zeros((240, 320), np.uint8)).save(tmp_path / "eight.png")
    code, _, err = run_cli(["predict", "pretrained/paper-text-classify", tmp_path / "eight.png",
                            "--intrinsics", cam], capsys)  # fmt: skip
    assert code == 1 and "16-bit PNG" in err
    wrong = write_png_mm(tmp_path / "wrong.png", np.full((100, 100), 1000, np.uint16))
    code, _, err = run_cli(["predict", "pretrained/paper-text-classify", wrong,
                            "--intrinsics", cam], capsys)  # fmt: skip
    assert code == 1 and "its intrinsics say 320x240" in err


def _sheet(n: int = 40) -> tuple:
    """A curved 0.5 m sheet hanging in front of the paper hanger's bar: vertices
    [1, V, 3] and triangles [F, 3] (torch), as the simulator hands them to a camera."""
    import torch

    s, t = np.meshgrid(np.linspace(-0.25, 0.25, n), np.linspace(0.0, 0.5, n), indexing="xy")
    verts = np.stack([0.08 + 0.06 * np.cos(6 * s), s, 1.35 - t], -1).reshape(-1, 3)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    tris = np.concatenate([np.stack(t, -1).reshape(-1, 3) for t in ((a, b, c), (b, d, c))])
    return torch.tensor(verts[None], dtype=torch.float32), torch.tensor(tris)


def test_a_garment_seen_from_a_moved_camera_is_aligned_to_the_calibrated_view():
    """The paper camera moved by 5 cm and turned by 3 degrees photographs a sheet;
    aligned to the calibrated pose it must match the calibrated camera's own
    photograph of it, pixel for pixel, except along the outline."""
    from scipy.ndimage import binary_dilation, binary_erosion

    from hangnet.models.reproject import align_view
    from hangnet.presets import preset
    from hangnet.sim import raycast
    from hangnet.sim.camera import Camera
    from hangnet.sim.world import World

    cfg = preset("paper")
    arrays = raycast.scene_arrays(World.from_config(cfg.scene))
    nominal = Camera.from_config(cfg.camera)
    moved = nominal.moved((0.05, -0.04, 0.03), (3.0, -2.0, 1.5))
    verts, tris = _sheet()
    scenes = [cam.scene_depth_kernel(arrays) for cam in (nominal, moved)]
    calibrated = nominal.depth_mm(verts, tris, scenes[0])[0].astype(np.int32)
    photo = moved.depth_mm(verts, tris, scenes[1])[0]
    aligned = align_view(photo, moved, nominal, scenes[1].numpy(), scenes[0].numpy())
    aligned = aligned.astype(np.int32)
    sheet = (calibrated > 0) & (calibrated < np.round(scenes[0].numpy() * 1000) - 3)
    assert sheet.sum() > 3000  # the sheet fills a good part of the image
    inner = binary_erosion(sheet)  # off the outline, where a pixel is partly cloth
    # Inside the outline the surface lands within the depth's 1 mm steps, up to a
    # few mm where the curved sheet is seen at a grazing angle; away from the
    # sheet the scene is the calibrated camera's.
    error = np.abs(aligned - calibrated)[inner]
    assert (error <= 1).mean() > 0.98 and error.max() <= 5
    far = ~binary_dilation(sheet, iterations=2)
    assert (aligned[far] == calibrated[far]).mean() > 0.999
    # Unaligned, the moved photograph is another image.
    assert (np.abs(photo.astype(np.int32) - calibrated)[inner] > 10).mean() > 0.5


def test_predict_aligns_a_moved_cameras_png_to_the_shipped_model(tmp_path, capsys):
    """--camera-pose: the shipped paper model, given a hanging towel photographed
    from a moved camera and that camera's pose, predicts what it predicts for the
    calibrated camera's photograph; without the pose it sees another image."""
    from dataclasses import replace

    import hangnet
    from hangnet.presets import preset
    from hangnet.sim import raycast
    from hangnet.sim.trial import Simulator

    sim = Simulator(preset("paper"))
    # The state planner's release for vertex 78 (docs/planner.md), which mostly
    # hangs: the model's P(floor) is low from the calibrated pose, high from the moved one.
    settled = sim.settle(np.array([78]), np.array([[-0.01, -0.32, 1.425]]))
    assert settled.settled.all()
    released = settled.positions
    arrays = raycast.scene_arrays(sim.world)
    moved = sim.camera.moved((0.05, -0.05, 0.03), (3.0, -3.0, 2.0))
    photos = [cam.depth_mm(released, sim.garment.triangles, cam.scene_depth_kernel(arrays))[0]
              for cam in (sim.camera, moved)]  # fmt: skip
    png = write_png_mm(tmp_path / "moved.png", photos[1])
    pose = tmp_path / "pose.json"
    pose.write_text(json.dumps({"world_from_camera": moved.world_from_camera.tolist()}))
    model = hangnet.load_model("pretrained/paper-classify")
    calibrated, raw = model.predict_mm(np.stack(photos))["p_floor"]
    code, out, err = run_cli(["predict", "pretrained/paper-classify", png, "--camera-pose", pose,
                              "--json"], capsys)  # fmt: skip
    assert code == 0, err
    aligned = json.loads(out)["p_floor"]
    assert abs(aligned - calibrated) < 0.02 and abs(raw - calibrated) > 0.3
    # A 640 x 480 sensor of its own intrinsics at that pose: aligned as well.
    sensor = replace(moved, width=640, height=480, fx=580.0, fy=580.0, cx=320.0, cy=240.0)
    big = sensor.depth_mm(released, sim.garment.triangles, sensor.scene_depth_kernel(arrays))[0]
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps({"fx": 580.0, "fy": 580.0, "cx": 319.5, "cy": 239.5}))
    code, out, err = run_cli(["predict", "pretrained/paper-classify",
                              write_png_mm(tmp_path / "big.png", big), "--camera-pose", pose,
                              "--intrinsics", cam, "--json"], capsys)  # fmt: skip
    assert code == 0, err
    assert abs(json.loads(out)["p_floor"] - calibrated) < 0.05


@pytest.mark.parametrize(
    "content, message",
    [
        ({"pose": []}, "world_from_camera must be a 4 x 4 matrix"),
        ({"world_from_camera": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "must be a 4 x 4 matrix"),
        ({"world_from_camera": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
         "must be a rigid motion"),
        ({"world_from_camera": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]},
         "must be a rigid motion"),
    ],
)  # fmt: skip
def test_a_bad_camera_pose_is_one_line(tmp_path, capsys, content, message):
    pose = tmp_path / "pose.json"
    pose.write_text(json.dumps(content))
    png = write_png_mm(tmp_path / "d.png", np.full((240, 320), 1500, np.uint16))
    code, _, err = run_cli(["predict", "pretrained/paper-classify", png, "--camera-pose", pose],
                           capsys)  # fmt: skip
    assert code == 1 and message in err and err.count("\n") <= 1


def test_a_crack_inside_the_garment_takes_the_layer_behind_and_a_real_gap_stays():
    """Up to 3 empty pixels between garment pixels, along a row or a column, are
    cloth seen edge-on: they take the farther side's depth. A wider gap is left."""
    from hangnet.models.reproject import _fill_cracks

    depth = np.full((6, 20), np.inf)
    depth[:, 0:4], depth[:, 6:10] = 1.2, 1.5  # a 2-pixel crack between two layers
    depth[:, 14:20] = 1.4  # 4 pixels away from the second layer: a real gap
    _fill_cracks(depth)
    np.testing.assert_array_equal(depth[:, 4:6], 1.5)
    assert np.isinf(depth[:, 10:14]).all()
    assert np.isfinite(depth[:, :10]).all()
