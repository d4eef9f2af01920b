"""What a trial simulates and sees: the scene, the garment and its material, the camera."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, PositiveFloat, PositiveInt, model_validator

from hangnet.config.base import NonNeg, Strict, Vec3

# --- scene -----------------------------------------------------------------


class Capsule(Strict):
    """A segment from `start` to `end` swept by a sphere of `radius` (bars, posts)."""

    kind: Literal["capsule"] = "capsule"
    start: Vec3
    end: Vec3
    radius: PositiveFloat


class Box(Strict):
    """A box with `half_extents` about `center`, turned by `yaw_deg` about +Z."""

    kind: Literal["box"] = "box"
    center: Vec3
    half_extents: tuple[PositiveFloat, PositiveFloat, PositiveFloat]
    yaw_deg: float = 0.0


class Plane(Strict):
    """An infinite plane through `point`; solid on the side opposite `normal`."""

    kind: Literal["plane"] = "plane"
    point: Vec3 = (0.0, 0.0, 0.0)
    normal: Vec3 = (0.0, 0.0, 1.0)

    @model_validator(mode="after")
    def _normal_nonzero(self) -> Plane:
        if math.hypot(*self.normal) < 1e-9:
            raise ValueError("plane normal must be non-zero")
        return self


Primitive = Annotated[Capsule | Box | Plane, Field(discriminator="kind")]


def paper_hanger() -> list[Primitive]:
    """Floor at z=0 and a 1 m x 1 m hanger: a 1 cm bar at z=1 m along Y, on two posts.

    The bar runs along Y so that the paper's pin spread (sigma 0.01 m in X,
    0.4 m in Y) lies along the bar, "centered around the hanger, and close to
    it" (paper, section 2): garments are held within centimetres of the bar's
    vertical plane, anywhere along its length and beyond its ends. With the
    wide spread across the bar instead, only about 4 % of garments hang (see
    docs/simulator.md). The paper-text camera at (1.5, 0, 1.2) faces the hanger.
    """
    return [
        Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0)),
        Capsule(start=(0.0, -0.5, 1.0), end=(0.0, 0.5, 1.0), radius=0.01),
        Capsule(start=(0.0, -0.5, 0.0), end=(0.0, -0.5, 1.0), radius=0.015),
        Capsule(start=(0.0, 0.5, 0.0), end=(0.0, 0.5, 1.0), radius=0.015),
    ]


class SceneConfig(Strict):
    primitives: list[Primitive] = Field(default_factory=paper_hanger)
    gravity: Vec3 = (0.0, 0.0, -9.81)


# --- garment and material ---------------------------------------------------


class GarmentConfig(Strict):
    """A square towel by default; `kind: mesh` loads any OBJ/PLY triangle mesh;
    `tshirt` and `shorts` are two layers sewn from a flat outline (sim/sewing.py),
    `width_m` across the body (the waist) and `height_m` long, with edges about
    `edge_m` long. Sewn garments need `material.self_collision_m` to keep their
    layers apart."""

    kind: Literal["towel", "mesh", "tshirt", "shorts"] = "towel"
    width_m: PositiveFloat = 0.5
    height_m: PositiveFloat = 0.5
    resolution: tuple[PositiveInt, PositiveInt] = (21, 21)
    edge_m: Annotated[float, Field(ge=0.01)] = 0.05
    mesh_path: str | None = None
    mesh_scale: PositiveFloat = 1.0
    mass_kg: PositiveFloat = 0.15

    @model_validator(mode="after")
    def _check(self) -> GarmentConfig:
        if self.kind == "towel" and min(self.resolution) < 2:
            raise ValueError("towel resolution must be at least 2 x 2 vertices")
        if self.kind == "mesh" and not self.mesh_path:
            raise ValueError("garment.kind 'mesh' needs garment.mesh_path")
        return self


class MaterialConfig(Strict):
    """Cotton-like cloth. Compliances are XPBD's alpha = 1/stiffness, in m/N.

    Stretch is stiff (1e4 N/m per edge), shear softer, bending very soft: a
    towel folds under its own weight but barely stretches.
    """

    stretch_compliance: NonNeg = 1e-4
    shear_compliance: NonNeg = 1e-3
    bend_compliance: NonNeg = 2e-1
    thickness_m: PositiveFloat = 0.004
    # Self-collision: the least distance kept between a vertex and the garment's
    # other triangles, m; 0 turns it off. Two layers (a sewn garment, a fold)
    # need it; a single sheet hanging from a bar barely touches itself, and the
    # paper-text and paper presets leave it off. The fused (CPU) solver only.
    self_collision_m: NonNeg = 0.0
    # Coulomb coefficient against the bar and floor: cotton on a smooth metal
    # tube (about 0.2-0.5). With it the paper-text preset hangs 22 % of 1,000
    # garments (the paper: about 27 %); on 256 of them 0.3 hangs 16 %, 0.4 27 %
    # and 0.5 29 % (docs/decisions.md, "96 substeps per frame").
    friction: NonNeg = 0.4
    # Internal damping (1/s): decays deformation velocities, never rigid motion,
    # so free fall and free rotation are untouched.
    damping_per_s: NonNeg = 1.0


Angle = Annotated[float, Field(gt=0, lt=180)]


class CameraConfig(Strict):
    """A pinhole depth camera with square pixels (OpenCV axes: x right, y down).

    It looks at `look_at` or along `forward` (give one), with `up` showing up
    in the image, and has a vertical or a horizontal field of view (give one).
    """

    width: PositiveInt = 240
    height: PositiveInt = 240
    position: Vec3 = (1.5, 0.0, 1.2)
    look_at: Vec3 | None = (0.0, 0.0, 1.0)
    forward: Vec3 | None = None  # the viewing direction, in place of look_at
    up: Vec3 = (0.0, 0.0, 1.0)
    vfov_deg: Angle | None = 60.0
    hfov_deg: Angle | None = None  # in place of vfov_deg
    max_range_m: PositiveFloat = 2.0

    @model_validator(mode="before")
    @classmethod
    def _alternatives(cls, data):
        # `forward` alone replaces the default look_at, and `hfov_deg` the default vfov_deg.
        if isinstance(data, dict):
            data = dict(data)
            if data.get("forward") is not None and "look_at" not in data:
                data["look_at"] = None
            if data.get("hfov_deg") is not None and "vfov_deg" not in data:
                data["vfov_deg"] = None
        return data

    @model_validator(mode="after")
    def _one_of_each(self) -> CameraConfig:
        if (self.look_at is None) == (self.forward is None):
            raise ValueError("give look_at or forward, not both (nor neither)")
        if (self.vfov_deg is None) == (self.hfov_deg is None):
            raise ValueError("give vfov_deg or hfov_deg, not both (nor neither)")
        view = self.direction()
        if math.hypot(*view) < 1e-9:
            raise ValueError("the viewing direction is zero (look_at at the position?)")
        cross = (view[1] * self.up[2] - view[2] * self.up[1],
                 view[2] * self.up[0] - view[0] * self.up[2],
                 view[0] * self.up[1] - view[1] * self.up[0])  # fmt: skip
        if math.hypot(*cross) < 1e-9 * math.hypot(*view) * max(math.hypot(*self.up), 1e-12):
            raise ValueError("up is parallel to the viewing direction")
        return self

    def direction(self) -> Vec3:
        """The viewing direction (not normalised)."""
        if self.forward is not None:
            return tuple(self.forward)
        return tuple(t - p for t, p in zip(self.look_at, self.position))

    def focal_px(self) -> float:
        """The focal length in pixels, the same along both axes."""
        if self.hfov_deg is not None:
            return 0.5 * self.width / math.tan(math.radians(self.hfov_deg) / 2)
        return 0.5 * self.height / math.tan(math.radians(self.vfov_deg) / 2)
