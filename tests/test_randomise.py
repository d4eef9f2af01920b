"""Domain randomisation: each trial's camera pose and material drawn from its own seed,
stored with it."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from cli_helper import run_cli

import hangnet
from hangnet.config.trials import RandomiseConfig
from hangnet.data.dataset import Dataset
from hangnet.sim import raycast
from hangnet.sim.camera import Camera
from hangnet.sim.garment import garment_sizes
from hangnet.sim.sampling import sample_garment_scales, sample_material_scales, sample_seeds
from hangnet.sim.trial import Simulator
from hangnet.sim.world import World

MOVED = RandomiseConfig(camera_shift_m=(-0.05, 0.05), camera_turn_deg=(-3.0, 3.0))
SOFT = RandomiseConfig(
    stretch_compliance_scale=(0.3, 3.0), bend_compliance_scale=(0.3, 3.0),
    friction_scale=(0.25, 2.5), thickness_scale=(0.5, 1.5),
    garment_size_scale=(0.6, 1.5), garment_aspect_scale=(0.5, 2.0),
)  # fmt: skip


@pytest.mark.parametrize("name", ["paper", "paper-text"])
def test_the_kernel_ray_caster_gives_world_ray_casts_depth(name):
    """The Numba scene depth is `World.ray_cast`'s, miss for miss, from moved
    cameras too (its rectangles must not cut a primitive short)."""
    cfg = hangnet.preset(name)
    camera, world = Camera.from_config(cfg.camera), World.from_config(cfg.scene)
    arrays = raycast.scene_arrays(world)
    for shift, turn in (((0, 0, 0), (0, 0, 0)), ((0.05, -0.05, 0.03), (3, -3, 2)),
                        ((-0.05, 0.04, -0.05), (-3, 2.5, -3))):  # fmt: skip
        moved = camera.moved(shift, turn)
        exact, fast = moved.scene_depth(world), moved.scene_depth_kernel(arrays)
        assert torch.equal(torch.isfinite(exact), torch.isfinite(fast))
        hit = torch.isfinite(exact)
        assert float((exact[hit] - fast[hit]).abs().max()) < 1e-6


def test_a_moved_camera_sees_a_fixed_point_where_the_pinhole_says():
    """Shifted right by s, a point at depth z moves left by fx s / z pixels; turned
    by yaw t to the right, a point on the optical axis moves left by fx tan t."""
    camera = Camera.from_config(hangnet.preset("paper").camera)
    pose = camera.world_from_camera
    z = 1.2
    ahead = torch.tensor(pose[:3, 3] + z * pose[:3, 2])[None, None]
    u0, v0, _ = camera.project(ahead)
    assert abs(float(u0) - camera.cx) < 1e-9 and abs(float(v0) - camera.cy) < 1e-9
    u, v, depth = camera.moved(0.04 * pose[:3, 0], (0, 0, 0)).project(ahead)
    assert float(u) == pytest.approx(camera.cx - camera.fx * 0.04 / z)
    assert float(v) == pytest.approx(camera.cy) and float(depth) == pytest.approx(z)
    u, v, _ = camera.moved((0, 0, 0), (0, 2.0, 0)).project(ahead)
    assert float(u) == pytest.approx(camera.cx - camera.fx * np.tan(np.radians(2.0)))
    turned = camera.moved((0, 0, 0), (1.0, -2.0, 3.0)).world_from_camera[:3, :3]
    np.testing.assert_allclose(turned.T @ turned, np.eye(3), atol=1e-12)


def test_a_randomised_trial_keeps_its_physics_and_is_photographed_from_its_own_pose():
    """Same seeds, with and without randomisation: the same drops and labels, other
    images. Each image is the z-buffer from its stored pose, each pose within the
    ranges, and a trial's draw is its own whatever its batch."""
    cfg = hangnet.preset("tiny")
    moved = cfg.model_copy(update={"randomise": MOVED})
    seeds = sample_seeds(3, np.arange(6))
    still, jittered = Simulator(cfg).run(seeds), Simulator(moved).run(seeds)
    np.testing.assert_array_equal(still.com, jittered.com)
    np.testing.assert_array_equal(still.floor, jittered.floor)
    assert ((still.depth_mm != jittered.depth_mm).mean((1, 2)) > 0.01).all()
    nominal = Camera.from_config(cfg.camera).world_from_camera
    np.testing.assert_allclose(still.camera_pose, np.broadcast_to(nominal, (6, 4, 4)), atol=1e-6)
    shift = jittered.camera_pose[:, :3, 3] - nominal[:3, 3]
    assert (np.abs(shift) <= 0.05 + 1e-6).all() and np.abs(shift).max() > 0.01
    sim = Simulator(moved)
    for k in (0, 4):
        # The stored pose is float32: render from it and allow for the rounding.
        at_pose = replace(sim.camera, world_from_camera=jittered.camera_pose[k].astype(np.float64))
        scene = at_pose.scene_depth(sim.world)
        again = at_pose.depth_mm(jittered.released[k : k + 1], sim.garment.triangles, scene)
        assert (np.abs(again[0].astype(int) - jittered.depth_mm[k]) > 1).mean() < 0.001
    alone = Simulator(moved).run(seeds[4:5])
    np.testing.assert_array_equal(alone.depth_mm[0], jittered.depth_mm[4])
    np.testing.assert_array_equal(alone.camera_pose[0], jittered.camera_pose[4])


def test_the_dataset_stores_each_trials_camera_pose(tmp_path, capsys, monkeypatch):
    path = tmp_path / "moved.zarr"
    config = tmp_path / "moved.yaml"
    hangnet.preset("tiny").model_copy(update={"randomise": MOVED}).save(config)
    code, _, err = run_cli(["generate", "--config", config, "--n", "4", "--out", path], capsys)
    assert code == 0, err
    ds = Dataset(path)
    poses = ds.camera_poses()
    assert poses.shape == (4, 4, 4) and len({p.tobytes() for p in poses}) == 4
    nominal = np.asarray(ds.attrs["camera"]["world_from_camera"], np.float32)
    assert np.abs(poses[:, :3, 3] - nominal[:3, 3]).max() <= 0.05 + 1e-6
    assert "moved per trial: shift [-0.05, 0.05] m, turn [-3.0, 3.0] deg" in ds.info()
    # Read with align_camera, each image is aligned from its own pose.
    from hangnet.data.preprocess import preprocess_depth
    from hangnet.models.reproject import align_view
    from hangnet.training.data import load_splits

    code, _, err = run_cli(["split", path, "--test", "0.99", "--val", "0"], capsys)
    assert code == 0, err
    test = load_splits(path, ("test",), align_camera=True).splits["test"]
    images = test.images.read(np.arange(len(test.index)))
    arrays = raycast.scene_arrays(World.from_config(ds.config.scene))
    nominal = Camera.from_config(ds.config.camera)
    for k, sample in enumerate(test.index):
        source = replace(nominal, world_from_camera=poses[sample].astype(np.float64))
        expected = align_view(ds["depth_mm"][sample], source, nominal,
                              source.scene_depth_kernel(arrays).numpy(),
                              nominal.scene_depth_kernel(arrays).numpy())  # fmt: skip
        np.testing.assert_array_equal(images[k], preprocess_depth(expected[None])[0])
        assert (expected != ds["depth_mm"][sample]).mean() > 0.01
    # Read again (the next model of a report), each image is aligned once; the
    # first samples alone (`head`) are aligned too; another image is new work.
    calls = []
    aligner = test.images.align
    real = aligner._align
    monkeypatch.setattr(aligner, "_align", lambda *a: calls.append(1) or real(*a))
    np.testing.assert_array_equal(test.images.read(np.arange(len(test.index))), images)
    np.testing.assert_array_equal(test.head(2).images.read(np.arange(2)), images[:2])
    assert not calls
    sample = test.index[:1]
    nearer = ds["depth_mm"][sample] - np.uint16(5)
    assert not np.array_equal(aligner(nearer, sample), aligner(ds["depth_mm"][sample], sample))
    assert len(calls) == 1
    # Full, it keeps the images it has: read in the same order again, those are not
    # aligned again, and the rest are.
    from hangnet.models.reproject import ViewAligner

    first = test.index[:3]
    small = ViewAligner(ds.attrs["config"], poses, 0.003, keep_bytes=2 * images[0].size * 2)
    monkeypatch.setattr(small, "_align", lambda *a: calls.append(1) or real(*a))
    once = small(ds["depth_mm"][first], first)
    del calls[:]
    np.testing.assert_array_equal(small(ds["depth_mm"][first], first), once)
    assert len(calls) == 1


@pytest.mark.parametrize(
    "yaml, message",
    [
        ("randomise:\n  camera_shift_m: [0.05, -0.05]\n",
         "randomise: camera_shift_m: its min 0.05 is above its max -0.05"),
        ("randomise:\n  camera_turn_deg: [3, 1]\n",
         "randomise: camera_turn_deg: its min 3.0 is above its max 1.0"),
        ("protocol:\n  start: flat\nrandomise:\n  stretch_compliance_scale: [2, 0.5]\n",
         "randomise: stretch_compliance_scale: its min 2.0 is above its max 0.5"),
        ("protocol:\n  start: flat\nrandomise:\n  bend_compliance_scale: [0, 2]\n",
         "randomise.bend_compliance_scale"),
        ("protocol:\n  start: flat\nrandomise:\n  friction_scale: [1.5, 1]\n",
         "randomise: friction_scale: its min 1.5 is above its max 1.0"),
        ("randomise:\n  bend_compliance_scale: [0.5, 2]\n",
         "material scales need protocol.start: flat"),
        ("randomise:\n  friction_scale: [0.5, 2]\n",
         "material scales need protocol.start: flat"),
        ("protocol:\n  start: flat\nrandomise:\n  garment_aspect_scale: [2, 0.5]\n",
         "randomise: garment_aspect_scale: its min 2.0 is above its max 0.5"),
        ("randomise:\n  garment_size_scale: [0.6, 1.5]\n",
         "garment scales need protocol.start: flat"),
        ("garment:\n  kind: mesh\n  mesh_path: shirt.obj\nprotocol:\n  start: flat\n"
         "randomise:\n  garment_size_scale: [0.6, 1.5]\n",
         "garment scales resize towels and sewn garments, not a mesh file"),
        ("material:\n  self_collision_m: 0.01\nprotocol:\n  start: flat\n"
         "randomise:\n  garment_size_scale: [0.3, 1.0]\n",
         "garment scales shrink the cloth to 0.3 of its size"),
    ],
)  # fmt: skip
def test_a_range_with_min_above_max_is_a_one_line_error(tmp_path, capsys, yaml, message):
    config = tmp_path / "bad.yaml"
    config.write_text(yaml)
    code, _, err = run_cli(["generate", "--config", config, "--n", "2", "--out",
                            tmp_path / "x.zarr"], capsys)  # fmt: skip
    assert code != 0 and message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "x.zarr").exists()


def test_blender_refuses_a_moving_camera():
    from hangnet.errors import HangnetError
    from hangnet.sim.engine import make_engine

    cfg = hangnet.preset("tiny").model_copy(update={"randomise": MOVED}).with_engine("blender")
    with pytest.raises(HangnetError, match="moves the camera in hangnet's own engine only"):
        make_engine(cfg)


def with_physics(cfg, scales, size):
    """cfg with its stretch and shear compliances times scales[0], bending times
    scales[1], friction times scales[2] and thickness times scales[3], and its
    towel `size` (width, height) with the mass of that area."""
    from hangnet.sim.garment import garment_mass_kg

    g, m = cfg.garment, cfg.material
    garment = g.model_copy(update={"width_m": size[0], "height_m": size[1],
                                   "mass_kg": garment_mass_kg(g, *size)})  # fmt: skip
    material = m.model_copy(update={
        "stretch_compliance": m.stretch_compliance * scales[0],
        "shear_compliance": m.shear_compliance * scales[0],
        "bend_compliance": m.bend_compliance * scales[1],
        "friction": m.friction * scales[2],
        "thickness_m": m.thickness_m * scales[3],
    })  # fmt: skip
    return cfg.model_copy(update={"material": material, "garment": garment})


def test_a_trial_of_its_own_size_and_material_is_the_trial_of_a_config_with_them():
    """Each lane of the kernels takes its trial's rest lengths, masses, compliances,
    friction and thickness: bit for bit what a config with that towel and
    material gives, in a batch of other sizes and materials. The pins are
    those of the unrandomised config, and re-drops use the trial's own."""
    from hangnet.sim.replicas import replicate_outcomes

    cfg = hangnet.preset("paper")
    soft = cfg.model_copy(update={"randomise": SOFT})
    seeds = sample_seeds(0, np.arange(6))
    sim = Simulator(soft)
    varied = sim.run(seeds)
    scales = sample_material_scales(soft, seeds)
    sizes = garment_sizes(cfg.garment, sample_garment_scales(soft, seeds))
    np.testing.assert_array_equal(varied.garment_size_m, sizes.astype(np.float32))
    areas = sizes.prod(1) / 0.4787**2
    assert 0.6**2 <= areas.min() and areas.max() <= 1.5**2 and len(set(areas)) == 6
    np.testing.assert_array_equal(varied.compliance_scale, scales[:, :2].astype(np.float32))
    np.testing.assert_array_equal(varied.friction, np.float32(0.4 * scales[:, 2]))
    np.testing.assert_array_equal(varied.thickness_m, np.float32(0.004 * scales[:, 3]))
    assert 0.25 <= scales.min() and scales.max() <= 3.0 and len(set(scales[:, 2])) == 6
    for k in (1, 4):
        alone = Simulator(with_physics(cfg, scales[k], sizes[k])).run(seeds[k : k + 1])
        for name in ("com", "depth_mm", "verts_release", "pin_xyz", "floor"):
            assert np.array_equal(getattr(alone, name)[0], getattr(varied, name)[k]), name
    plain = Simulator(cfg).run(seeds)
    np.testing.assert_array_equal(plain.pin_xyz, varied.pin_xyz)
    assert (np.abs(plain.com - varied.com).max((1, 2)) > 1e-3).all()
    np.testing.assert_array_equal(plain.compliance_scale, np.ones((6, 2), np.float32))
    np.testing.assert_array_equal(plain.friction, np.full(6, 0.4, np.float32))
    np.testing.assert_array_equal(plain.thickness_m, np.full(6, 0.004, np.float32))
    np.testing.assert_array_equal(plain.garment_size_m, np.full((6, 2), 0.4787, np.float32))
    # A copy without noise, of the trial's own material, is the trial again.
    again = replicate_outcomes(sim, varied.released, seeds, 1, 0.0,
                               physics=sim.physics(scales, sizes))  # fmt: skip
    ok = varied.status == 1
    np.testing.assert_array_equal(again.floor[ok], varied.floor[ok])


def test_the_dataset_stores_each_trials_material(tmp_path, capsys):
    path, config = tmp_path / "soft.zarr", tmp_path / "soft.yaml"
    soft = hangnet.preset("paper").model_copy(update={"randomise": SOFT})
    soft.save(config)
    code, _, err = run_cli(["generate", "--config", config, "--n", "4", "--out", path], capsys)
    assert code == 0, err
    ds = Dataset(path)
    expected = sample_material_scales(soft, ds["seed"][:])
    np.testing.assert_array_equal(ds.compliance_scales(), expected[:, :2].astype(np.float32))
    np.testing.assert_array_equal(ds.frictions(), np.float32(0.4 * expected[:, 2]))
    np.testing.assert_array_equal(ds.thicknesses(), np.float32(0.004 * expected[:, 3]))
    sizes = garment_sizes(soft.garment, sample_garment_scales(soft, ds["seed"][:]))
    np.testing.assert_array_equal(ds.garment_sizes(), sizes.astype(np.float32))
    assert ("material per trial x stretch [0.3, 3.0], x bend [0.3, 3.0], "
            "x friction [0.25, 2.5], x thickness [0.5, 1.5]; "
            "resized per trial x size [0.6, 1.5], x aspect [0.5, 2.0]") in ds.info()  # fmt: skip
    from hangnet.eval.robustness import condition_label

    label = condition_label(ds, "ideal")
    assert label == ("soft: towel, compliance x0.3-3, friction x0.25-2.5, thickness x0.5-1.5, "
                     "size x0.6-1.5, aspect x0.5-2, ideal")  # fmt: skip


def test_the_other_engines_refuse_per_trial_materials():
    from hangnet.errors import HangnetError
    from hangnet.sim.engine import make_engine

    soft = hangnet.preset("paper").model_copy(update={"randomise": SOFT})
    with pytest.raises(HangnetError, match="vary the trials in hangnet's own engine only"):
        make_engine(soft.with_engine("blender"))
    with pytest.raises(HangnetError, match="run in the fused CPU solver only"):
        Simulator(soft, backend="torch")
