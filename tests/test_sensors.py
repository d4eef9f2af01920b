"""Depth sensor models: each effect's statistics against its formula, by hand."""

import math

import numpy as np
import pytest
from cli_helper import run_cli

from hangnet.data.sensors import apply_sensor, sensor, sensor_rng, view_angle_deg
from hangnet.errors import HangnetError

CAMERA = {"fx": 207.846, "fy": 207.846, "cx": 120.0, "cy": 120.0}
QUIET = {"lateral_px": 0, "disparity_step_px": 0, "edge_hole_rate": 0, "grazing_hole_rate": 0,
         "flying_rate": 0, "dropout": 0}  # fmt: skip


def plane(z_m: float, hw=(240, 240)) -> np.ndarray:
    return np.full(hw, round(z_m * 1000), np.uint16)


@pytest.mark.parametrize(
    "name, z, sigma",
    [
        # Nguyen et al. 2012: 0.0012 + 0.0019 (z - 0.4)^2
        ("kinect-v1", 1.0, 0.0012 + 0.0019 * 0.6**2),
        ("kinect-v1", 1.8, 0.0012 + 0.0019 * 1.4**2),
        # time of flight: 0.5 mm + 1 mm per metre beyond 0.5 m
        ("tof", 1.0, 0.0005 + 0.001 * 0.5),
        ("tof", 1.8, 0.0005 + 0.001 * 1.3),
    ],
)
def test_axial_noise_has_the_formulas_mean_and_sigma(name, z, sigma):
    """57,600 pixels: the mean within 4 standard errors of z, the spread within 3 %
    of sigma (rounding to whole millimetres adds 1/12 mm^2 of variance)."""
    model = sensor(name, **QUIET)
    out = model.apply(plane(z), CAMERA, np.random.default_rng(0)).astype(np.float64) / 1000
    n = out.size
    assert abs(out.mean() - z) < 4 * sigma / math.sqrt(n)
    expected = math.sqrt(sigma**2 + 1e-6 / 12)
    assert out.std() == pytest.approx(expected, rel=0.03)


def test_disparity_quantisation_gives_the_kinects_depth_steps():
    """Depths come out at f b / (k / 8) for whole k: at 1.5 m, steps of
    z^2 / (8 f b) = 6.5 mm with f = 580 px and b = 7.5 cm."""
    model = sensor("kinect-v1", **{**QUIET, "disparity_step_px": 1 / 8, "axial_m": 0,
                                   "axial_quad": 0})  # fmt: skip
    ramp = np.linspace(1400, 1600, 240).round().astype(np.uint16)[None].repeat(4, 0)
    out = model.apply(ramp, CAMERA, np.random.default_rng(0))
    fb = 580 * 0.075
    k = np.round(fb / (out / 1000) * 8)  # the disparity in 1/8 px
    np.testing.assert_allclose(out, fb / (k / 8) * 1000, atol=0.5)  # its depth, to the mm
    levels = np.unique(out)
    step = np.diff(levels[(levels > 1490) & (levels < 1510)])
    assert step.min() >= 6 and step.max() <= 7  # 6.5 mm, rounded to whole mm
    assert np.abs(out.astype(int) - ramp).max() <= 4  # at most half a step off


def test_lateral_noise_moves_a_pixel_by_rounded_normal_steps():
    """Left half at 1.0 m, right half at 1.5 m: the column just left of the step
    reads the right side when its column offset rounds to 1 or more,
    P(N(0, 0.8^2) > 0.5) = 0.266."""
    model = sensor("kinect-v1", **{**QUIET, "lateral_px": 0.8, "axial_m": 0, "axial_quad": 0})
    step = np.full((2000, 40), 1000, np.uint16)
    step[:, 20:] = 1500
    out = model.apply(step, CAMERA, np.random.default_rng(1))
    moved = (out[:, 19] == 1500).mean()
    p = 0.5 * math.erfc(0.5 / 0.8 / math.sqrt(2))
    assert abs(moved - p) < 4 * math.sqrt(p * (1 - p) / 2000)
    assert set(np.unique(out)) <= {1000, 1500}  # it moves values, never mixes them


def test_holes_fall_on_the_near_side_of_edges_and_dropout_anywhere():
    """A 1.0 m square on a 1.5 m wall: with edge_hole_rate 1 every pixel of the
    square's rim is lost and nothing else; dropout 0.1 loses a tenth."""
    scene = plane(1.5)
    scene[80:160, 80:160] = 1000
    rim = np.zeros(scene.shape, bool)
    rim[80:160, 80:160] = True
    rim[81:159, 81:159] = False
    model = sensor("kinect-v1", **{**QUIET, "axial_m": 0, "axial_quad": 0, "edge_hole_rate": 1})
    out = model.apply(scene, CAMERA, np.random.default_rng(2))
    np.testing.assert_array_equal(out == 0, rim)
    drop = sensor("kinect-v1", **{**QUIET, "axial_m": 0, "axial_quad": 0, "dropout": 0.1})
    lost = (drop.apply(scene, CAMERA, np.random.default_rng(3)) == 0).mean()
    assert abs(lost - 0.1) < 4 * math.sqrt(0.09 / scene.size)


def test_flying_pixels_lie_between_the_two_sides():
    scene = plane(1.5)
    scene[80:160, 80:160] = 1000
    model = sensor("tof", **{**QUIET, "axial_m": 0, "axial_per_m": 0, "flying_rate": 1})
    out = model.apply(scene, CAMERA, np.random.default_rng(4))
    changed = out != scene
    assert changed.sum() > 300  # the 316 rim pixels, all flying
    assert ((out[changed] > 1000) & (out[changed] < 1500)).all()


def test_the_view_angle_of_a_tilted_plane():
    """z = 1 + 2 x in camera axes: the normal (2, 0, -1) makes atan(2) = 63.4
    degrees with the optical axis, at the image centre."""
    h = w = 240
    v, u = np.mgrid[0:h, 0:w] + 0.5
    x_over_z = (u - CAMERA["cx"]) / CAMERA["fx"]
    z = 1 / (1 - 2 * x_over_z)  # the ray's depth where it meets the plane
    z = np.where(z > 0, z, 0)
    angle = view_angle_deg(z, z > 0, CAMERA)
    assert angle[120, 120] == pytest.approx(math.degrees(math.atan(2)), abs=0.5)


def test_noise_is_seeded_per_sample_and_epoch():
    """Sample 5's noise is its own whatever its batch, and new in the next epoch."""
    model = sensor("kinect-v1")
    images = np.stack([plane(1.2), plane(1.4)])
    both = apply_sensor(model, images, [3, 5], CAMERA, seed=7, epoch=0)
    alone = apply_sensor(model, images[1:], [5], CAMERA, seed=7, epoch=0)
    np.testing.assert_array_equal(both[1], alone[0])
    later = apply_sensor(model, images[1:], [5], CAMERA, seed=7, epoch=1)
    assert (later[0] != alone[0]).mean() > 0.5
    assert sensor_rng(7, 0, 5).random() == sensor_rng(7, 0, 5).random()
    assert apply_sensor(sensor("ideal"), images, [0, 1], CAMERA) is images


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: sensor("kinect-v2"), "unknown sensor 'kinect-v2'"),
        (lambda: sensor("tof", axial_m=-0.001), "axial_m must be 0 or more"),
        (lambda: sensor("tof", dropout=1.5), "dropout is a probability"),
        (lambda: sensor("tof", noise=1), "unknown parameter 'noise'"),
    ],
)
def test_bad_sensor_settings_are_one_line(call, message):
    with pytest.raises(HangnetError, match=message) as err:
        call()
    assert "\n" not in str(err.value)


def test_show_draws_clean_noisy_and_difference(tmp_path, capsys):
    from PIL import Image
    from toy_dataset import write_toy_dataset

    toy = write_toy_dataset(tmp_path / "toy.zarr", hw=(48, 48))
    out = tmp_path / "kinect.png"
    code, stdout, err = run_cli(["show", toy, "--n", "3", "--sensor", "kinect-v1", "--out", out],
                                capsys)  # fmt: skip
    assert code == 0, err
    width, height = Image.open(out).size
    assert width > height  # three columns: clean, noisy, difference
    code, _, err = run_cli(["show", toy, "--sensor", "kinect-v9", "--out", out], capsys)
    assert code == 1 and "unknown sensor 'kinect-v9'" in err


def test_training_and_evaluation_read_images_through_the_sensor(tmp_path):
    """Training images get new noise each epoch and the same noise within one;
    validation and test images are fixed; a sensor report is not written into
    model.json; an unknown sensor and a state model with a sensor are refused."""
    from toy_dataset import write_toy_dataset

    from hangnet import api
    from hangnet.training.data import load_splits

    toy = write_toy_dataset(tmp_path / "toy.zarr", hw=(48, 48))
    clean = load_splits(toy, ("train",)).splits["train"]
    noisy = load_splits(toy, ("train",), "kinect-v1", noise_seed=3).splits["train"]
    positions = np.arange(4)
    first, again = noisy.images.read(positions, 0), noisy.images.read(positions, 0)
    np.testing.assert_array_equal(first, again)
    assert (noisy.images.read(positions, 1) != first).any()
    assert (first != clean.images.read(positions)).any()

    model = api.train(toy, "classification", tmp_path / "m", epochs=1, progress=False,
                      sensor="kinect-v1")  # fmt: skip
    assert api.load_model(model).meta["training"]["sensor"] == "kinect-v1"
    report = api.evaluate(toy, [model], tmp_path / "r", sensor="tof")
    assert "`tof` depth sensor model" in report.read_text()
    assert "test" not in api.load_model(model).meta.get("metrics", {})
    with pytest.raises(HangnetError, match="unknown sensor 'kinect'"):
        api.train(toy, "classification", tmp_path / "m2", sensor="kinect", progress=False)
    with pytest.raises(HangnetError, match="applies to image models"):
        api.train(toy, "state", tmp_path / "m3", sensor="tof", progress=False)


SQUARE = {"height": 240, "width": 240, "world_from_camera": np.eye(4).tolist()}


def bar_scene() -> np.ndarray:
    """An empty scene: a floor at 1.9 m behind a bar at 1.2 m (rows 100-109)."""
    scene = plane(1.9)
    scene[100:110] = 1200
    return scene


def garment_mask(net, depth_mm: np.ndarray):
    import torch

    from hangnet.data.preprocess import preprocess_depth

    x = torch.as_tensor(preprocess_depth(depth_mm))[None, None]
    return (x[:, 0] < net.scene - net.garment_mm / 2000.0)[0]


@pytest.mark.parametrize("name", ["kinect-v1", "tof"])
def test_the_garment_margin_keeps_sensor_noise_on_the_empty_scene_out_of_the_mask(name):
    """Through a noisy sensor the empty scene reads as garment in hundreds of
    pixels at exact images' 3 mm and 1 pixel (which moves HANGres's crop off the
    garment), and in none at `garment_margin`'s; the garment's crop centre stays."""
    from hangnet.data.preprocess import preprocess_depth
    from hangnet.data.sensors import garment_margin
    from hangnet.models.res import HANGres

    camera = {**CAMERA, **SQUARE, "max_range_m": 2.0}
    model = sensor(name)
    margin_mm, window = garment_margin(model, camera)
    assert garment_margin(sensor("ideal"), camera) == (3.0, 1)
    assert margin_mm > 3.0 and window > 1
    scene = bar_scene()
    exact = HANGres((240, 240), camera, crop=64).set_scene(preprocess_depth(scene))
    robust = HANGres((240, 240), camera, crop=64, garment_mm=margin_mm, scene_window=window)
    robust.set_scene(preprocess_depth(scene))
    for i in range(10):
        noisy = model.apply(scene, camera, sensor_rng(0, 0, i))
        assert int(garment_mask(exact, noisy).sum()) > 20
        assert int(garment_mask(robust, noisy).sum()) == 0
    dressed = scene.copy()
    dressed[60:170, 40:90] = 1000  # a garment hanging in front of the bar
    seen = model.apply(dressed, camera, sensor_rng(0, 0, 99))
    rows, cols = robust._crop_indices(garment_mask(robust, seen)[None])
    clean_rows, clean_cols = exact._crop_indices(garment_mask(exact, dressed)[None])
    assert abs(int(rows[0, 0] - clean_rows[0, 0])) <= 2
    assert abs(int(cols[0, 0] - clean_cols[0, 0])) <= 2


def test_hangres_holds_the_scenes_nearest_depth_over_its_window():
    import torch

    from hangnet.models.res import HANGres

    camera = {**CAMERA, **SQUARE}
    scene = torch.full((240, 240), 0.9)
    scene[100, 50] = 0.6
    net = HANGres((240, 240), camera, crop=64, scene_window=5).set_scene(scene)
    assert torch.all(net.scene[98:103, 48:53] == 0.6)
    assert net.scene[97, 50] == 0.9 and net.scene[100, 53] == 0.9
    with pytest.raises(ValueError, match="odd"):
        HANGres((240, 240), camera, crop=64, scene_window=4)


def test_training_with_a_sensor_takes_its_garment_margin_unless_given():
    from hangnet.data.sensors import garment_margin
    from hangnet.training.recipes import TrainConfig

    camera = {**CAMERA, **SQUARE, "max_range_m": 2.0}
    noisy = TrainConfig.for_task("multi", "res", sensor="kinect-v1")
    params = noisy.architecture_params(False, camera)
    assert (params["garment_mm"], params["scene_window"]) == garment_margin(sensor("kinect-v1"),
                                                                             camera)  # fmt: skip
    clean = TrainConfig.for_task("multi", "res").architecture_params(False, camera)
    assert (clean["garment_mm"], clean["scene_window"]) == (3.0, 1)
    given = TrainConfig.for_task("multi", "res", sensor="tof", garment_mm=20.0, scene_window=7)
    assert given.architecture_params(False, camera)["garment_mm"] == 20.0
    for bad, message in (({"garment_mm": -1.0}, "--garment-mm must be 0 or more"),
                         ({"scene_window": 4}, "--scene-window must be an odd")):  # fmt: skip
        with pytest.raises(HangnetError, match=message):
            TrainConfig.for_task("multi", "res", **bad).check()
