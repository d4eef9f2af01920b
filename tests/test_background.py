"""A measured background (`--background`): a real camera's picture of the empty scene.

- An image with a wall behind the hanger, given its background, is the
  wall-free image: the same garment pixels at the same depths, the model's
  scene elsewhere; and the shipped model's P(floor) is the wall-free one's.
- A background of another size, or from a camera that moved, is a one-line
  error that names the problem and the fix, and nothing is written.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from hangnet.config.robot import RoomConfig
from hangnet.errors import HangnetError
from hangnet.models.background import garment_margin_mm, model_empty_scene, on_model_scene
from hangnet.models.files import load_model
from hangnet.presets import preset
from hangnet.sim.trial import Simulator

REPO = Path(__file__).parents[1]
MODEL = REPO / "pretrained" / "paper-classify"


@pytest.fixture(scope="module")
def walled():
    """Four paper trials photographed as they are, and with a wall behind (and its background)."""
    seeds = np.array([21, 22, 23, 24], np.uint64)
    plain = Simulator(preset("paper")).run(seeds)
    room = RoomConfig(wall_probability=1.0, wall_distance_m=(0.3, 0.35), table_probability=1.0)
    cfg = preset("paper").model_copy(update={"room": room})
    return plain, Simulator(cfg).run(seeds)


def garment_pixels(depth_mm, empty_mm, margin_mm):
    """Where an image is nearer than the model's empty scene by more than its margin."""
    behind = np.where(empty_mm == 0, np.inf, empty_mm.astype(float))
    return (depth_mm > 0) & (depth_mm.astype(float) < behind - margin_mm)


def test_an_image_with_a_wall_and_its_background_is_the_wall_free_image(walled):
    plain, room = walled
    model = load_model(MODEL)
    sim = Simulator(preset("paper"))
    empty = model_empty_scene(model)
    np.testing.assert_array_equal(empty, sim.camera.to_mm(sim.scene_depth[None])[0])
    assert (room.depth_mm != plain.depth_mm).mean() > 0.05  # the wall is in view
    margin = garment_margin_mm(model)
    cleaned = np.stack([on_model_scene(d, b, model)
                        for d, b in zip(room.depth_mm, room.background_mm)])  # fmt: skip
    for k in range(len(plain.status)):
        np.testing.assert_array_equal(garment_pixels(cleaned[k], empty, margin),
                                      garment_pixels(plain.depth_mm[k], empty, margin))  # fmt: skip
        assert np.abs(cleaned[k].astype(int) - plain.depth_mm[k].astype(int)).max() <= margin
    p_plain = model.predict_mm(plain.depth_mm)["p_floor"]
    p_wall = model.predict_mm(room.depth_mm)["p_floor"]
    p_cleaned = model.predict_mm(cleaned)["p_floor"]
    assert np.abs(p_cleaned - p_plain).max() < 0.02 < np.abs(p_wall - p_plain).max()


def write_png(path: Path, depth_mm: np.ndarray) -> Path:
    Image.fromarray(depth_mm.astype(np.uint16)).save(path)
    return path


def run_predict(*args):
    command = [sys.executable, "-m", "hangnet.cli", "predict", str(MODEL), *map(str, args)]
    return subprocess.run(command, capture_output=True, text=True)


def test_predict_takes_a_background_and_refuses_a_wrong_one(walled, tmp_path):
    _, room = walled
    image = write_png(tmp_path / "image.png", room.depth_mm[0])
    background = write_png(tmp_path / "empty.png", room.background_mm[0])
    ok = run_predict(image, "--background", background, "--json")
    assert ok.returncode == 0, ok.stderr
    small = write_png(tmp_path / "small.png", room.background_mm[0][:200, :300])
    moved = write_png(tmp_path / "moved.png", np.roll(room.background_mm[0], 40, axis=1) // 2)
    before = sorted(tmp_path.iterdir())
    for bad, message in ((small, "is 320x240 but the background is 300x200"),
                         (moved, "the camera moved")):  # fmt: skip
        res = run_predict(image, "--background", bad)
        assert res.returncode == 1 and message in res.stderr, res.stderr
        assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert sorted(tmp_path.iterdir()) == before


def test_a_background_of_another_shape_is_refused_in_the_api():
    model = load_model(MODEL)
    with pytest.raises(HangnetError, match="one depth image"):
        on_model_scene(np.zeros((240, 320), np.uint16), np.zeros((2, 240, 320), np.uint16), model)


def test_a_room_datasets_images_read_with_their_backgrounds_are_the_plain_ones(tmp_path):
    """`load_splits(background=True)` (robustness --background): the stored backgrounds
    swapped for the empty scene give the room-free dataset's images."""
    from hangnet.api import generate, split
    from hangnet.training.data import load_splits

    room = RoomConfig(wall_probability=1.0, boxes=(2, 2), box_lift_m=(0.8, 1.2))
    tiny = preset("tiny")
    generate(tiny, 8, tmp_path / "plain.zarr", seed=4, progress=False)
    generate(tiny.model_copy(update={"room": room}), 8, tmp_path / "room.zarr", seed=4,
             progress=False)  # fmt: skip
    for name in ("plain", "room"):
        split(tmp_path / f"{name}.zarr", seed=0, test=0.5, val=0.0)
    plain = load_splits(tmp_path / "plain.zarr", ("test",)).splits["test"]
    walled = load_splits(tmp_path / "room.zarr", ("test",)).splits["test"]
    swapped = load_splits(tmp_path / "room.zarr", ("test",), background=True).splits["test"]
    positions = np.arange(len(plain))
    a, b, c = (s.images.read(positions) for s in (plain, walled, swapped))
    assert np.abs(a - b).max() > 0.01  # the room is in the raw images
    assert np.abs(a - c).max() <= 0.003 / 2 + 1e-6  # preprocessing halves metres; margin 3 mm
