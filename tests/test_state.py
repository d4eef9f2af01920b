"""Mirror symmetries of a setup, and the state model that reads trials through them."""

import json

import numpy as np
import pytest
from conftest import tiny_config

from hangnet.config.scene import CameraConfig, Capsule, SceneConfig
from hangnet.data.dataset import Dataset, split_indices
from hangnet.data.layout import dataset_attrs
from hangnet.data.split import write_split
from hangnet.data.writer import DatasetWriter
from hangnet.errors import HangnetError
from hangnet.models.files import load_model
from hangnet.presets import preset
from hangnet.sim.camera import Camera
from hangnet.sim.garment import build_garment
from hangnet.sim.records import STATUS_OK, TrialBatch
from hangnet.sim.symmetry import canonical, image_mirror, scene_mirrors, trial_mirrors
from hangnet.training.recipes import TrainConfig
from hangnet.training.state import train_state

ALL = [(1, 1), (-1, 1), (1, -1), (-1, -1)]


def towel(cfg):
    return build_garment(cfg.garment, cfg.material)


def test_the_paper_setup_has_all_four_mirrors_and_the_camera_sees_one():
    cfg = preset("paper-text")
    assert scene_mirrors(cfg.scene) == ALL
    mirrors = trial_mirrors(cfg, towel(cfg))
    assert list(mirrors) == ALL
    # Vertex (row r, column c) of the 21 x 21 towel lies at x = col, y = row.
    r, c = 3, 5
    assert mirrors[(-1, 1)][21 * r + c] == 21 * r + (20 - c)
    assert mirrors[(1, -1)][21 * r + c] == 21 * (20 - r) + c
    assert image_mirror(cfg, towel(cfg))


def test_a_bar_off_centre_or_a_camera_off_the_plane_breaks_the_mirror():
    cfg = preset("paper-text")
    shifted = [p.model_copy(update={"start": (0.0, -0.54, 1.0), "end": (0.0, 0.5, 1.0)})
               if isinstance(p, Capsule) and p.start[2] == p.end[2] else p
               for p in cfg.scene.primitives]  # fmt: skip
    lopsided = cfg.model_copy(update={"scene": SceneConfig(primitives=shifted)})
    assert scene_mirrors(lopsided.scene) == [(1, 1), (-1, 1)]
    assert not image_mirror(lopsided, towel(lopsided))  # only the x = 0 mirror is left
    off = cfg.model_copy(update={"camera": CameraConfig(position=(1.5, 0.2, 1.2))})
    assert not image_mirror(off, towel(off))
    # On the plane x = 0 the flip is the x -> -x mirror trial, whose trajectory
    # would be read back with X negated, not Y: refused.
    side = cfg.model_copy(update={"camera": CameraConfig(position=(0.0, 1.5, 1.2))})
    assert not image_mirror(side, towel(side))


def test_canonical_maps_the_four_mirror_images_of_a_trial_onto_one():
    cfg = preset("paper-text")
    mirrors = trial_mirrors(cfg, towel(cfg))
    rng = np.random.default_rng(0)
    vertex = rng.integers(0, 441, 200)
    xyz = rng.normal((0, 0, 1.5), (0.01, 0.4, 0.2), (200, 3))
    first = canonical(vertex, xyz, mirrors)
    for (sx, sy), perm in mirrors.items():
        again = canonical(perm[vertex], xyz * [sx, sy, 1], mirrors)
        np.testing.assert_array_equal(again[0], first[0])
        np.testing.assert_allclose(again[1], first[1])
    # A canonical vertex lies in one quadrant of the grid.
    rows, cols = np.divmod(first[0], 21)
    assert rows.max() <= 10 and cols.max() <= 10


def synthetic_state_dataset(path, n=1600, seed=0, **update):
    """Pins of a 7 x 7 towel whose label is a mirror-invariant rule: hanged iff the
    pinned vertex is in the middle column and the pin is within 0.3 m of y = 0."""
    cfg = tiny_config(seed=seed, camera=CameraConfig(width=16, height=16), **update)
    rng = np.random.default_rng(seed)
    vertex = rng.integers(0, 49, n).astype(np.int32)
    xyz = rng.normal((0, 0, 1.5), (0.01, 0.4, 0.2), (n, 3)).astype(np.float32)
    hanged = (vertex % 7 == 3) & (np.abs(xyz[:, 1]) < 0.3)
    attrs = dataset_attrs(cfg, Camera.from_config(cfg.camera).attrs())
    writer = DatasetWriter.open(path, cfg, n, attrs, 49)
    com = np.zeros((n, 51, 3), np.float32)
    com[:, -1, 2] = np.where(hanged, 0.9, 0.05)
    batch = TrialBatch(
        depth_mm=np.zeros((n, 16, 16), np.uint16), com=com, floor=(~hanged).astype(np.uint8),
        pin_vertex=vertex, pin_xyz=xyz, pin_yaw_deg=np.zeros(n, np.float32),
        seed=np.arange(n, dtype=np.uint64), status=np.full(n, STATUS_OK, np.uint8),
        settle_s=np.ones(n, np.float32), verts_release=np.zeros((n, 49, 3), np.float16),
        verts_final=np.zeros((n, 49, 3), np.float16),
    )  # fmt: skip
    for start in range(0, n, 8):
        writer.write(start, batch.rows(start, start + 8))
    write_split(path, seed)
    return path


@pytest.fixture(scope="module")
def state_model(tmp_path_factory):
    root = tmp_path_factory.mktemp("state")
    data = synthetic_state_dataset(root / "pins.zarr")
    cfg = TrainConfig.for_task("state", epochs=40, batch_size=64)
    train_state(data, root / "state", cfg, threads=1, progress=False)
    return data, load_model(root / "state")


def test_the_state_model_learns_a_rule_of_vertex_and_location(state_model):
    data, model = state_model
    ds = Dataset(data)
    test = split_indices(ds, "test")
    p = model.predict(ds["pin_vertex"][test], ds["pin_xyz"][test])["p_floor"]
    accuracy = ((p > 0.5) == ds["floor"][test].astype(bool)).mean()
    assert accuracy > 0.95, accuracy
    assert model.meta["task"] == "state" and model.meta["architecture"] == "HANGstate"


def test_the_state_model_gives_mirror_trials_the_same_probability(state_model):
    _, model = state_model
    mirrors = model.net.mirrors()
    assert len(mirrors) == 4
    rng = np.random.default_rng(1)
    vertex, xyz = rng.integers(0, 49, 50), rng.normal((0, 0, 1.5), (0.01, 0.4, 0.2), (50, 3))
    base = model.predict(vertex, xyz)["p_floor"]
    for (sx, sy), perm in mirrors.items():
        np.testing.assert_array_equal(model.predict(perm[vertex], xyz * [sx, sy, 1])["p_floor"],
                                      base)  # fmt: skip


def test_soft_labels_need_re_drops(state_model, tmp_path):
    data, _ = state_model
    cfg = TrainConfig.for_task("state", epochs=1, soft_labels=True)
    with pytest.raises(HangnetError, match="no p_floor_sim for .* --soft-labels needs"):
        train_state(data, tmp_path / "soft", cfg, threads=1, progress=False)
    assert not (tmp_path / "soft").exists()


def test_the_report_evaluates_a_state_model_from_its_pins(state_model, tmp_path):
    from hangnet.eval.report import evaluate

    data, model = state_model
    out = evaluate(data, [model.directory], tmp_path / "report")
    metrics = json.loads((out / "metrics.json").read_text())
    (row,) = metrics["classifiers"].values()
    assert row["accuracy"] > 0.95, row


def test_a_garment_turned_at_random_is_refused_by_the_state_model(tmp_path):
    turned = tiny_config().sampling.model_copy(update={"yaw_range_deg": 90.0})
    data = synthetic_state_dataset(tmp_path / "turned.zarr", n=64, sampling=turned)
    cfg = TrainConfig.for_task("state", epochs=1)
    with pytest.raises(HangnetError, match="turn by up to 90.0 degrees"):
        train_state(data, tmp_path / "state", cfg, threads=1, progress=False)
    assert not (tmp_path / "state").exists()


def test_soft_labels_keep_the_label_where_every_re_drop_failed(tmp_path):
    """A re-dropped sample whose copies all failed has no p_floor_sim; rerunning resim
    would not give it one, so soft labels fall back to its observed label."""
    import zarr

    from hangnet.training.data import soft_targets

    data = synthetic_state_dataset(tmp_path / "pins.zarr", n=64)
    failed, pending = split_indices(Dataset(data), "train")[:2]
    group = zarr.open_group(str(data), mode="r+")
    floor = group["floor"][:]
    p = floor.astype(np.float32) * 0.75
    p[[failed, pending]] = np.nan
    status = np.ones(64, np.uint8)
    status[pending] = 0  # not re-dropped yet
    group.create_array("p_floor_sim", data=p)
    group.create_array("resim_status", data=status)
    re_dropped = np.setdiff1d(np.arange(64), [pending])
    targets = soft_targets(Dataset(data), re_dropped, floor[re_dropped], "train")
    assert targets[re_dropped == failed] == floor[failed]
    keep = re_dropped != failed
    np.testing.assert_array_equal(targets[keep], p[re_dropped][keep])
    with pytest.raises(HangnetError, match="no p_floor_sim for 1 train samples"):
        soft_targets(Dataset(data), np.array([pending]), floor[[pending]], "train")
    cfg = TrainConfig.for_task("state", epochs=1, batch_size=16, soft_labels=True)
    with pytest.raises(HangnetError, match="no p_floor_sim for 1 train samples"):
        train_state(data, tmp_path / "soft", cfg, threads=1, progress=False)
    group["p_floor_sim"][pending], group["resim_status"][pending] = 0.5, 1
    train_state(data, tmp_path / "soft", cfg, threads=1, progress=False)
    assert load_model(tmp_path / "soft").meta["training"]["soft_labels"] is True
