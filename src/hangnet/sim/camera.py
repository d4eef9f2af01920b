"""A pinhole depth camera: exact nearest-surface depth of the garment and the scene.

Depth is measured along the optical axis, in metres, the way a depth sensor
reports it. The static scene is ray cast once per camera; the garment is
rasterised with a z-buffer on every call, batched over trials. Both are exact:
rays through pixel centres meet the true surfaces (the garment's triangles are
planar, so interpolating 1/depth with screen-space barycentrics is exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from hangnet.config.scene import CameraConfig
from hangnet.sim import raster
from hangnet.sim.backend import uses_kernels
from hangnet.sim.world import World


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: np.ndarray  # [4, 4]; camera axes x right, y down, z forward
    max_range_m: float

    @staticmethod
    def from_config(cfg: CameraConfig) -> Camera:
        fy = cfg.focal_px()
        eye, forward, up = (
            np.asarray(v, dtype=np.float64) for v in (cfg.position, cfg.direction(), cfg.up)
        )
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-9:
            raise ValueError("camera.up is parallel to the viewing direction")
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        pose = np.eye(4)
        pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
        return Camera(
            cfg.width, cfg.height, fy, fy, cfg.width / 2, cfg.height / 2, pose, cfg.max_range_m
        )

    def attrs(self) -> dict:
        """The dataset's `camera` attribute (see docs/dataset.md)."""
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "world_from_camera": self.world_from_camera.tolist(),
            "depth_unit": "mm",
            "max_range_m": self.max_range_m,
        }

    def moved(self, shift_m, turn_deg) -> Camera:
        """This camera shifted by `shift_m` [3] (world axes, metres) and turned by
        `turn_deg` [3]: pitch about its x (right), then yaw about its y (down), then
        roll about its z (forward), each about the camera's own axes."""
        pitch, yaw, roll = np.radians(np.asarray(turn_deg, np.float64))
        c, s = np.cos([pitch, yaw, roll]), np.sin([pitch, yaw, roll])
        rx = np.array([[1, 0, 0], [0, c[0], -s[0]], [0, s[0], c[0]]])
        ry = np.array([[c[1], 0, s[1]], [0, 1, 0], [-s[1], 0, c[1]]])
        rz = np.array([[c[2], -s[2], 0], [s[2], c[2], 0], [0, 0, 1]])
        pose = self.world_from_camera.copy()
        pose[:3, :3] = pose[:3, :3] @ rx @ ry @ rz
        pose[:3, 3] += np.asarray(shift_m, np.float64)
        return replace(self, world_from_camera=pose)

    # --- static scene --------------------------------------------------------

    def pixel_rays(self) -> torch.Tensor:
        """World directions [H*W, 3] through pixel centres, scaled to unit camera depth."""
        v, u = np.meshgrid(np.arange(self.height) + 0.5, np.arange(self.width) + 0.5, indexing="ij")
        cam = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], -1)
        return torch.tensor(cam.reshape(-1, 3) @ self.world_from_camera[:3, :3].T)

    def scene_depth(self, world: World) -> torch.Tensor:
        """Depth [H, W] of the static primitives, inf where a ray meets nothing.

        Rays have unit depth along the optical axis, so the hit parameter is the depth.
        """
        origin = torch.tensor(self.world_from_camera[:3, 3])
        t = world.ray_cast(origin, self.pixel_rays())
        return t.reshape(self.height, self.width).float()

    def scene_depth_kernel(self, scene_arrays) -> torch.Tensor:
        """`scene_depth` by the Numba ray caster (sim/raycast.py), 150x faster: for a
        camera that moves in every trial. `scene_arrays` is `raycast.scene_arrays(world)`."""
        from hangnet.sim import raycast

        return torch.from_numpy(raycast.scene_depth(self, scene_arrays)).float()

    # --- garment -------------------------------------------------------------

    def project(self, points: torch.Tensor):
        """Pixel coordinates u, v and depth z of world points [B, V, 3]."""
        pose = torch.tensor(self.world_from_camera, dtype=points.dtype, device=points.device)
        cam = (points - pose[:3, 3]) @ pose[:3, :3]
        z = cam[..., 2]
        safe = z.clamp_min(1e-6)
        return self.fx * cam[..., 0] / safe + self.cx, self.fy * cam[..., 1] / safe + self.cy, z

    def garment_depth(self, points: torch.Tensor, triangles: torch.Tensor) -> torch.Tensor:
        """Z-buffer depth [B, H, W] of triangle meshes with vertices [B, V, 3]; inf = empty."""
        u, v, z = self.project(points)
        if uses_kernels(points.device.type):  # the same z-buffer as a kernel, 10x faster
            zbuf = raster.rasterise(
                *(np.ascontiguousarray(a.numpy(), dtype=np.float32) for a in (u, v, z)),
                np.ascontiguousarray(triangles.numpy(), dtype=np.int64),
                self.height,
                self.width,
            )
            return torch.from_numpy(zbuf).reshape(-1, self.height, self.width)
        return self._garment_depth_torch(u, v, z, triangles)

    def _garment_depth_torch(self, u, v, z, triangles) -> torch.Tensor:
        """garment_depth on any device, in chunks of triangles over pixel windows."""
        tri_u, tri_v, tri_z = u[:, triangles], v[:, triangles], z[:, triangles]  # [B, F, 3]
        # Triangles behind or at the camera cannot be seen by a forward camera.
        visible = (tri_z > 1e-3).all(-1)
        lo_u = (tri_u.amin(-1) - 0.5).ceil().clamp(0, self.width)
        lo_v = (tri_v.amin(-1) - 0.5).ceil().clamp(0, self.height)
        hi_u = (tri_u.amax(-1) - 0.5).floor().clamp(-1, self.width - 1)
        hi_v = (tri_v.amax(-1) - 0.5).floor().clamp(-1, self.height - 1)
        span = int(max((hi_u - lo_u).max().item(), (hi_v - lo_v).max().item(), 0)) + 1
        zbuf = torch.full((u.shape[0], self.height * self.width + 1), math.inf, device=u.device)
        # Rasterise in chunks of triangles so the pixel window stays small in memory.
        step = max(1, 2_000_000 // (u.shape[0] * span * span))
        offsets = torch.arange(span, device=u.device, dtype=u.dtype)
        for f0 in range(0, triangles.shape[0], step):
            sl = slice(f0, f0 + step)
            self._rasterise(
                zbuf, tri_u[:, sl], tri_v[:, sl], tri_z[:, sl], lo_u[:, sl], lo_v[:, sl],
                hi_u[:, sl], hi_v[:, sl], visible[:, sl], offsets,
            )  # fmt: skip
        return zbuf[:, :-1].reshape(-1, self.height, self.width)

    def _rasterise(self, zbuf, tu, tv, tz, lo_u, lo_v, hi_u, hi_v, visible, offsets):
        # Pixel centres of each triangle's window: [B, F, S, S].
        pu = lo_u[..., None, None] + offsets[None, :] + 0.5
        pv = lo_v[..., None, None] + offsets[:, None] + 0.5
        inside_window = (pu - 0.5 <= hi_u[..., None, None]) & (pv - 0.5 <= hi_v[..., None, None])
        u0, u1, u2 = (tu[..., k, None, None] for k in range(3))
        v0, v1, v2 = (tv[..., k, None, None] for k in range(3))
        area = (u1 - u0) * (v2 - v0) - (u2 - u0) * (v1 - v0)
        b0 = ((u1 - pu) * (v2 - pv) - (u2 - pu) * (v1 - pv)) / area
        b1 = ((u2 - pu) * (v0 - pv) - (u0 - pu) * (v2 - pv)) / area
        b2 = 1.0 - b0 - b1
        inv_z = (
            b0 / tz[..., 0, None, None] + b1 / tz[..., 1, None, None] + b2 / tz[..., 2, None, None]
        )
        covered = (b0 >= 0) & (b1 >= 0) & (b2 >= 0) & inside_window & (area.abs() > 1e-12)
        covered &= visible[..., None, None] & (inv_z > 0)
        depth = torch.where(covered, 1.0 / inv_z, math.inf)
        pixel = (pv - 0.5).long() * self.width + (pu - 0.5).long()
        pixel = torch.where(covered, pixel, self.height * self.width)  # spare slot
        zbuf.scatter_reduce_(1, pixel.flatten(1), depth.flatten(1), reduce="amin")

    def depth_mm(self, points: torch.Tensor, triangles: torch.Tensor, scene: torch.Tensor):
        """uint16 depth images [B, H, W] in mm; 0 = no return within max range."""
        depth = torch.minimum(self.garment_depth(points, triangles), scene.to(points.device))
        return self.to_mm(depth)

    def to_mm(self, depth: torch.Tensor) -> np.ndarray:
        """Metres -> what the sensor writes: uint16 mm, 0 beyond the range (or no hit)."""
        mm = torch.round(depth * 1000.0)
        mm = torch.where(depth <= self.max_range_m, mm, 0.0)
        return mm.to(torch.int32).cpu().numpy().astype(np.uint16)
