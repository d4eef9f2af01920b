"""Depth sensor models: what a real camera would have returned for a clean z-buffer.

The stored `depth_mm` stays the exact render; a sensor model is applied on
reading, seeded by (seed, epoch, sample), so the same sample gets the same
noise in one epoch and fresh noise in the next. Each model is a chain of
named effects, in this order:

1. lateral noise: each pixel reads the depth of a neighbour displaced by
   N(0, lateral_px^2) pixels per axis (rounded to the nearest pixel);
2. axial noise: z + N(0, sigma_z(z)^2), sigma_z from the model's formula;
3. disparity quantisation (structured light): the disparity f b / z is
   rounded to a multiple of `disparity_step_px`, then turned back into depth;
4. holes: pixels at a depth discontinuity (a 4-neighbour more than
   `edge_jump_m` away) are dropped with probability `edge_hole_rate`, and
   pixels seen at more than `grazing_deg` from the surface normal with
   `grazing_hole_rate`; flying pixels: a discontinuity's pixel becomes, with
   probability `flying_rate`, a uniform mix of its depth and the far side's;
5. dropout: any remaining pixel is lost with probability `dropout`.

Depth is millimetres, 0 for no return, as in the dataset.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from hangnet.errors import HangnetError


@dataclass(frozen=True)
class SensorModel:
    """A depth sensor's noise. sigma_z(z) = axial_m + axial_quad * (z - axial_z0_m)^2
    + axial_per_m * max(z - axial_z0_m, 0), metres."""

    name: str
    lateral_px: float = 0.0
    axial_m: float = 0.0
    axial_quad: float = 0.0  # 1/m: the quadratic term's coefficient
    axial_per_m: float = 0.0  # the linear term's slope, m per m
    axial_z0_m: float = 0.0
    disparity_step_px: float = 0.0  # 0: no quantisation
    focal_px: float = 0.0  # the projector-camera pair's focal length, for the disparity
    baseline_m: float = 0.0
    edge_jump_m: float = 0.05
    edge_hole_rate: float = 0.0
    grazing_deg: float = 90.0
    grazing_hole_rate: float = 0.0
    flying_rate: float = 0.0
    dropout: float = 0.0

    def check(self) -> SensorModel:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "name" and not value >= 0:  # also refuses NaN
                raise HangnetError(f"sensor {self.name}: {f.name} must be 0 or more (got {value})")
        for rate in ("edge_hole_rate", "grazing_hole_rate", "flying_rate", "dropout"):
            if getattr(self, rate) > 1:
                raise HangnetError(f"sensor {self.name}: {rate} is a probability, at most 1")
        if self.disparity_step_px and not (self.focal_px and self.baseline_m):
            raise HangnetError(f"sensor {self.name}: disparity quantisation needs focal_px "
                               "and baseline_m")  # fmt: skip
        return self

    def sigma_z(self, z_m: np.ndarray) -> np.ndarray:
        """The axial noise's standard deviation at depth z (metres)."""
        dz = z_m - self.axial_z0_m
        return self.axial_m + self.axial_quad * dz**2 + self.axial_per_m * np.maximum(dz, 0.0)

    def apply(self, depth_mm: np.ndarray, camera: dict, rng: np.random.Generator) -> np.ndarray:
        """One image [H, W] uint16 mm through the sensor; `camera` is the dataset's."""
        z = depth_mm.astype(np.float64) / 1000.0
        valid = depth_mm > 0
        if self.lateral_px:
            z, valid = lateral_shift(z, valid, self.lateral_px, rng)
        if self.axial_m or self.axial_quad or self.axial_per_m:
            z = np.where(valid, z + rng.normal(size=z.shape) * self.sigma_z(z), 0.0)
        if self.disparity_step_px:
            fb = self.focal_px * self.baseline_m
            disparity = fb / np.where(valid, z, np.inf)
            step = self.disparity_step_px
            quantised = np.round(disparity / step) * step
            valid &= quantised > 0
            z = np.where(valid, fb / np.where(valid, quantised, 1.0), 0.0)
        lost = self.holes(z, valid, camera, rng)
        if self.dropout:
            lost |= rng.random(z.shape) < self.dropout
        valid &= ~lost & (z > 0)
        return np.where(valid, np.clip(np.round(z * 1000.0), 1, 65535), 0).astype(np.uint16)

    def holes(self, z, valid, camera: dict, rng) -> np.ndarray:
        """Pixels lost at discontinuities and grazing angles; flying pixels written into z."""
        lost = np.zeros(z.shape, bool)
        if self.edge_hole_rate or self.flying_rate:
            far, jump = discontinuity(z, valid, self.edge_jump_m)
            if self.flying_rate:
                fly = jump & (rng.random(z.shape) < self.flying_rate)
                mix = rng.random(z.shape)
                z[fly] = z[fly] + mix[fly] * (far[fly] - z[fly])
            lost |= jump & (rng.random(z.shape) < self.edge_hole_rate)
        if self.grazing_hole_rate and self.grazing_deg < 90:
            angle = view_angle_deg(z, valid, camera)
            lost |= (angle > self.grazing_deg) & (rng.random(z.shape) < self.grazing_hole_rate)
        return lost

    def to_dict(self) -> dict:
        return asdict(self)


def lateral_shift(z, valid, sigma_px: float, rng):
    """Each pixel takes the value of a neighbour displaced by N(0, sigma^2) px, rounded."""
    h, w = z.shape
    rows = np.clip(np.arange(h)[:, None] + np.round(rng.normal(0, sigma_px, (h, w))), 0, h - 1)
    cols = np.clip(np.arange(w)[None, :] + np.round(rng.normal(0, sigma_px, (h, w))), 0, w - 1)
    rows, cols = rows.astype(np.intp), cols.astype(np.intp)
    return z[rows, cols], valid[rows, cols]


def discontinuity(z, valid, jump_m: float):
    """(far side's depth, mask) of valid pixels with a 4-neighbour farther than jump_m,
    or with no return: the garment's silhouette and its folds' edges."""
    far = np.zeros_like(z)
    mask = np.zeros(z.shape, bool)
    padded = np.pad(np.where(valid, z, np.inf), 1, mode="edge")  # the border is no edge
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        other = padded[1 + dr : 1 + dr + z.shape[0], 1 + dc : 1 + dc + z.shape[1]]
        step = valid & (other - z > jump_m)
        finite = np.where(np.isfinite(other), other, z + jump_m)
        far = np.where(step & ~mask, finite, far)
        mask |= step
    return far, mask


def view_angle_deg(z, valid, camera: dict) -> np.ndarray:
    """The angle between each pixel's ray and the surface normal from its neighbours, degrees."""
    h, w = z.shape
    v, u = np.mgrid[0:h, 0:w] + 0.5
    rays = np.stack([(u - camera["cx"]) / camera["fx"], (v - camera["cy"]) / camera["fy"],
                     np.ones((h, w))])  # fmt: skip
    points = rays * z
    du = np.gradient(points, axis=2)
    dv = np.gradient(points, axis=1)
    normal = np.cross(du, dv, axis=0)
    cos = np.abs((normal * rays).sum(0)) / (
        np.linalg.norm(normal, axis=0) * np.linalg.norm(rays, axis=0) + 1e-12
    )
    angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))
    return np.where(valid, angle, 0.0)


# Kinect v1 (structured light). Axial: Nguyen, Izadi and Lovell, "Modeling
# Kinect sensor noise for improved 3D reconstruction and tracking", 3DIMPVT
# 2012: sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 m, lateral about 0.8 px.
# Disparity in 1/8 px steps with f = 580 px and a 7.5 cm baseline
# (Khoshelham and Elberink, Sensors 2012).
KINECT_V1 = SensorModel("kinect-v1", lateral_px=0.8, axial_m=0.0012, axial_quad=0.0019,
                        axial_z0_m=0.4, disparity_step_px=1 / 8, focal_px=580.0,
                        baseline_m=0.075, edge_hole_rate=0.5, grazing_deg=75.0,
                        grazing_hole_rate=0.5, dropout=0.002)  # fmt: skip
# Azure-Kinect-like time of flight: 0.5 mm plus 1 mm per metre beyond 0.5 m
# (Tolgyessy et al., "Evaluation of the Azure Kinect", Sensors 2021, order
# of magnitude), a lateral shift of 0.25 px, and flying pixels at edges.
TOF = SensorModel("tof", lateral_px=0.25, axial_m=0.0005, axial_per_m=0.001, axial_z0_m=0.5,
                  edge_hole_rate=0.2, grazing_deg=80.0, grazing_hole_rate=0.3,
                  flying_rate=0.3, dropout=0.001)  # fmt: skip
SENSORS = {"ideal": SensorModel("ideal"), "kinect-v1": KINECT_V1, "tof": TOF}


def sensor(name: str, **overrides) -> SensorModel:
    """The named sensor model, with parameters overridden; unknown names and
    negative parameters are one-line errors.

    >>> round(float(sensor("kinect-v1").sigma_z(1.4)), 6)  # metres, at 1.4 m
    0.0031
    """
    if name not in SENSORS:
        raise HangnetError(f"unknown sensor {name!r}: use one of {', '.join(SENSORS)}")
    known = {f.name for f in fields(SensorModel)} - {"name"}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise HangnetError(f"sensor {name}: unknown parameter {unknown[0]!r}")
    return replace(SENSORS[name], **overrides).check()


def sensor_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The generator of sample `index`'s noise in `epoch`: its own, whatever the batch."""
    return np.random.default_rng([int(seed), int(epoch), int(index)])


def apply_sensor(model: SensorModel, depth_mm: np.ndarray, indices, camera: dict,
                 seed: int = 0, epoch: int = 0) -> np.ndarray:  # fmt: skip
    """Images [N, H, W] uint16 mm of samples `indices` [N] through `model`."""
    if model.name == "ideal" and model == SENSORS["ideal"]:
        return depth_mm
    out = np.empty_like(depth_mm)
    for k, i in enumerate(indices):
        out[k] = model.apply(depth_mm[k], camera, sensor_rng(seed, epoch, i))
    return out


# How far a sensor's noise may carry the empty scene towards the camera before
# a model's garment mask (HANGres) takes it for cloth: this many of its axial
# sigmas, and this many of its lateral sigmas across the scene's edges.
MARGIN_SIGMAS = 5.0


def garment_margin(model: SensorModel, camera: dict) -> tuple[float, int]:
    """(depth margin, mm; scene window, odd px) for finding the garment as the pixels
    nearer than the empty scene in images through `model`.

    The depth margin covers the axial noise and the disparity step at the
    camera's far limit (`max_range_m`, where both are largest); the window covers
    the lateral shift, so that the bar's edge read a few pixels off its place is
    not cloth. Exact images need neither: 3 mm and 1 pixel.
    """
    far = float(camera.get("max_range_m", 2.0))
    margin_m = MARGIN_SIGMAS * float(model.sigma_z(np.float64(far)))
    if model.disparity_step_px:
        margin_m += far**2 * model.disparity_step_px / (model.focal_px * model.baseline_m)
    reach_px = int(np.ceil(MARGIN_SIGMAS * model.lateral_px - 0.5))  # shifts round to pixels
    return max(3.0, round(1000.0 * margin_m, 1)), 2 * max(reach_px, 0) + 1
