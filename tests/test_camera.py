"""The camera: its pose, exact depth against ray casting, both z-buffers alike, preprocessing."""

import math

import numpy as np
import torch

from hangnet.config.scene import CameraConfig, Plane, SceneConfig
from hangnet.sim.camera import Camera
from hangnet.sim.world import World


def test_default_camera_looks_along_the_bar_from_1_5_m():
    cam = Camera.from_config(CameraConfig())
    assert (cam.width, cam.height) == (240, 240)
    assert cam.fy == 120 / math.tan(math.radians(30))
    forward = cam.world_from_camera[:3, 2]
    expected = np.array([-1.5, 0.0, -0.2]) / np.hypot(1.5, 0.2)
    np.testing.assert_allclose(forward, expected, atol=1e-12)


def test_a_wall_facing_the_camera_reads_its_distance_in_every_pixel():
    cam = Camera.from_config(CameraConfig(position=(1.5, 0, 1), look_at=(0, 0, 1)))
    wall = World.from_config(SceneConfig(primitives=[Plane(point=(0.25, 0, 0), normal=(1, 0, 0))]))
    depth = cam.scene_depth(wall)
    np.testing.assert_allclose(depth.numpy(), 1.25, rtol=1e-6)


def test_garment_depth_is_exact_along_the_optical_axis():
    """A square facing the camera at 1.2 m: 1200 mm inside, no return outside."""
    cam = Camera.from_config(CameraConfig(position=(1.5, 0, 1), look_at=(0, 0, 1)))
    verts = torch.tensor([[[0.3, -0.2, 0.8], [0.3, 0.2, 0.8], [0.3, 0.2, 1.2], [0.3, -0.2, 1.2]]])
    tris = torch.tensor([[0, 1, 2], [0, 2, 3]])
    empty = torch.full((cam.height, cam.width), math.inf)
    mm = cam.depth_mm(verts, tris, empty)[0]
    # The square spans +-0.2 m at 1.2 m: +-0.2 / 1.2 * fx pixels about the centre.
    half = 0.2 / 1.2 * cam.fx
    u = np.arange(cam.width) + 0.5 - cam.cx
    inside = np.abs(u) < half - 1
    outside = np.abs(u) > half + 1
    assert (mm[np.ix_(inside, inside)] == 1200).all()
    assert (mm[np.ix_(outside, outside)] == 0).all()
    assert mm.dtype == np.uint16


def test_depth_of_a_tilted_triangle_matches_ray_casting():
    """Perspective-correct interpolation: z-buffer depth equals the ray-plane hit."""
    cam = Camera.from_config(CameraConfig())
    verts = torch.tensor([[[0.2, -0.5, 0.6], [-0.3, 0.5, 0.9], [0.1, 0.1, 1.6]]])
    tris = torch.tensor([[0, 1, 2]])
    depth = cam.garment_depth(verts, tris)[0].reshape(-1)
    rays = cam.pixel_rays().float()
    origin = torch.tensor(cam.world_from_camera[:3, 3], dtype=torch.float32)
    a, b, c = verts[0]
    normal = torch.linalg.cross(b - a, c - a)
    t = ((a - origin) @ normal) / (rays @ normal)
    hit = torch.isfinite(depth)
    assert hit.sum() > 500
    np.testing.assert_allclose(depth[hit].numpy(), t[hit].numpy(), rtol=1e-4)


def test_preprocessing_maps_missing_and_far_to_one_and_metres_to_halves():
    from hangnet.data.preprocess import preprocess_depth

    mm = np.array([[0, 1000, 2000, 2500, 500]], dtype=np.uint16)
    np.testing.assert_allclose(preprocess_depth(mm), [[1.0, 0.5, 1.0, 1.0, 0.25]])
    assert preprocess_depth(mm).dtype == np.float32


def test_the_kernel_z_buffer_equals_torchs_pixel_for_pixel():
    """Crumpled towels in view, some partly behind the camera: the same depth, bit for bit."""
    from hangnet.config import Config
    from hangnet.sim.garment import build_garment

    cfg = Config()
    garment = build_garment(cfg.garment, cfg.material)
    cam = Camera.from_config(cfg.camera)
    rng = np.random.default_rng(0)
    n = 12
    verts = garment.rest_positions[None].repeat(n, 1, 1)
    verts = verts + torch.tensor(rng.normal(0, 0.05, verts.shape), dtype=torch.float32)
    centre = rng.normal([0.3, 0.0, 1.0], [0.5, 0.4, 0.3], (n, 1, 3))
    centre[-1, 0, 0] = 1.5  # straddles the camera's position: triangles behind it are left out
    verts = verts + torch.tensor(centre, dtype=torch.float32)
    fast = cam.garment_depth(verts, garment.triangles)
    slow = cam._garment_depth_torch(*cam.project(verts), garment.triangles)
    assert torch.equal(fast, slow)
    assert torch.isfinite(fast).float().mean() > 0.02
