"""The published setup (`published` preset): its hanger of boxes, its camera, its
sampling and its flat start, against the geometry and the physics."""

import numpy as np
import pytest
import torch

import hangnet
from hangnet.config import config_from_dict
from hangnet.config.scene import Box
from hangnet.config.trials import ProtocolConfig
from hangnet.errors import HangnetError
from hangnet.sim.backend import BACKENDS
from hangnet.sim.camera import Camera
from hangnet.sim.garment import build_garment
from hangnet.sim.sampling import sample_pins, sample_seeds
from hangnet.sim.solver import ClothState, Solver
from hangnet.sim.trial import Simulator
from hangnet.sim.world import World, box_distance, inscribed_capsule

PUBLISHED = hangnet.preset("paper")
TOP_BAR = PUBLISHED.scene.primitives[1]  # x in [-0.02, 0], y in [-0.54, 0.50], z in [0.98, 1]


def test_the_preset_holds_the_published_scene_and_cloth():
    assert TOP_BAR.center == pytest.approx((-0.01, -0.02, 0.99))
    assert TOP_BAR.half_extents == pytest.approx((0.01, 0.52, 0.01))
    boxes = [p for p in PUBLISHED.scene.primitives if isinstance(p, Box)]
    assert len(boxes) == 7  # the bar, two posts, four rails
    garment = build_garment(PUBLISHED.garment, PUBLISHED.material)
    assert garment.n_vertices == 144
    side = garment.rest_positions.amax(0) - garment.rest_positions.amin(0)
    assert side[:2].tolist() == pytest.approx([0.4787, 0.4787], abs=1e-6)


def test_an_inscribed_capsule_stays_inside_its_box():
    box = Box(center=(0.2, -0.1, 0.5), half_extents=(0.3, 0.02, 0.05), yaw_deg=35.0)
    cap = inscribed_capsule(box)
    assert cap.radius == pytest.approx(0.02)
    for end in (cap.start, cap.end):
        sd, _ = box_distance(torch.tensor(end, dtype=torch.float64)[:, None], box)
        assert sd.item() <= -cap.radius + 1e-9  # the capsule's end sphere is inside
    # It runs along the box's long side, turned by the yaw.
    axis = np.subtract(cap.end, cap.start)
    angle = np.degrees(np.arctan2(axis[1], axis[0]))
    assert angle == pytest.approx(35.0)
    assert np.linalg.norm(axis) == pytest.approx(2 * (0.3 - 0.02))
    assert inscribed_capsule(Box(center=(0, 0, 0), half_extents=(0.1, 0.08, 0.05))) is None


def test_the_crosscheck_marks_the_bar_end_where_the_box_ends():
    from hangnet.eval.crosscheck import _bar_end

    # The bar's box runs over y in [-0.54, 0.50]: its far end is 0.54 m out.
    assert _bar_end(World.from_config(PUBLISHED.scene)) == pytest.approx(0.54)


def flat_sheet_over(garment, x, z):
    positions = garment.rest_positions + torch.tensor([x, 0.0, z])
    return ClothState.from_positions(positions[None].contiguous())


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_box_bar_cannot_slip_between_vertices(backend):
    """A flat sheet dropped with the 2 cm bar midway between two columns of
    vertices 4.35 cm apart stays on the bar; with vertex contacts alone (no
    inscribed capsule for the edges) it falls through."""
    garment = build_garment(PUBLISHED.garment, PUBLISHED.material)
    x_between = TOP_BAR.center[0]  # 12 columns: the middle two lie half an edge either side
    assert np.abs(garment.rest_positions[:, 0].numpy()).min() == pytest.approx(0.4787 / 22)

    def drop(world):
        solver = Solver(garment, world, PUBLISHED.material, 1 / 24, 48, backend=backend)
        state = flat_sheet_over(garment, x_between, 1.03)
        for _ in range(24):
            solver.step_frame(state)
        return state.com()[0, 2].item()

    world = World.from_config(PUBLISHED.scene)
    assert len(world.capsules) == 7
    assert 0.8 < drop(world) < 1.0
    boxes_only = World(world.planes, (), world.boxes, world.gravity)
    assert drop(boxes_only) < 0.6


def test_the_camera_sees_the_bar_where_the_geometry_puts_it():
    """The ray through the pixel of a point on the bar's front face hits that face
    within a pixel's footprint of the point."""
    camera = Camera.from_config(PUBLISHED.camera)
    assert (camera.width, camera.height) == (320, 240)
    assert camera.fx == pytest.approx(160 / np.tan(np.radians(29.0)))
    depth = camera.scene_depth(World.from_config(PUBLISHED.scene))
    rays = camera.pixel_rays().reshape(240, 320, 3)
    origin = torch.tensor(camera.world_from_camera[:3, 3])
    for y in (-0.3, 0.0, 0.3):
        target = torch.tensor([[[0.0, y, 0.99]]], dtype=torch.float64)
        u, v, _ = camera.project(target)
        col, row = int(u.item()), int(v.item())
        hit = origin + depth[row, col].double() * rays[row, col]
        sd, _ = box_distance(hit[:, None], TOP_BAR)
        assert abs(sd.item()) < 1e-4, f"the ray at y={y} does not end on the bar"
        assert torch.dist(hit, target[0, 0]).item() < 0.01


def test_pins_fill_their_box_uniformly():
    n = 4000
    vertex, xyz, yaw = sample_pins(PUBLISHED, sample_seeds(0, np.arange(n)), 144)
    low, high = np.array(PUBLISHED.sampling.pin_min), np.array(PUBLISHED.sampling.pin_max)
    assert (xyz >= low).all() and (xyz <= high).all()
    side = high - low
    assert np.abs(xyz.mean(0) - (low + high) / 2) == pytest.approx(
        0, abs=4 * side.max() / np.sqrt(12 * n)
    )
    assert xyz.std(0) == pytest.approx(side / np.sqrt(12), rel=0.05)
    # Each quarter of the box along y holds a quarter of the pins (uniform, not normal).
    quarters = np.histogram(xyz[:, 1], bins=4, range=(low[1], high[1]))[0] / n
    assert quarters == pytest.approx([0.25] * 4, abs=0.03)
    counts = np.bincount(vertex, minlength=144)
    assert counts.min() > 0 and counts.max() < 3 * n / 144
    assert (yaw == 0).all()


def test_a_flat_start_held_for_the_hold_time_is_static_and_hangs_from_its_pin():
    sim = Simulator(PUBLISHED)
    vertex, xyz, yaw = sample_pins(PUBLISHED, sample_seeds(5, np.arange(8)), 144)
    settled = sim.settle(vertex, xyz, yaw)
    released = settled.positions
    assert settled.settled.all() and settled.settle_s == pytest.approx(np.full(8, 200 / 24))
    rows = np.arange(8)
    assert released[rows, vertex].numpy() == pytest.approx(xyz, abs=1e-6)
    com = released.double().mean(1).numpy()
    assert (com[:, 2] < xyz[:, 2] - 0.1).all()  # hanging from the pin, not lying flat
    # Static: held one frame more, no vertex moves faster than 2 cm/s.
    state = ClothState.from_positions(released)
    pin = sim.held_solver.pin(torch.as_tensor(vertex), torch.tensor(xyz, dtype=torch.float32))
    speed = sim.held_solver.step_frame(state, pin, PUBLISHED.protocol.pinned_damping_per_s)
    assert speed.max().item() < 0.02


def test_a_flat_start_needs_no_rest_shapes():
    assert Simulator(PUBLISHED).rest is None


def test_a_timed_release_shorter_than_a_frame_is_refused():
    with pytest.raises(ValueError, match="shorter than one frame"):
        ProtocolConfig(release="timed", hold_s=0.01)
    with pytest.raises(HangnetError, match="protocol.hold_s"):
        config_from_dict({"protocol": {"release": "timed", "hold_s": -1.0}})


def test_configs_written_before_the_flat_start_read_as_lowered_and_static():
    old = hangnet.preset("paper-text").to_dict()
    for key in ("start", "release", "hold_s"):
        del old["protocol"][key]
    cfg = config_from_dict(old)
    assert (cfg.protocol.start, cfg.protocol.release) == ("lowered", "static")
    assert cfg == hangnet.preset("paper-text")
