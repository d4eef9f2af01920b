"""The generation config: scene, garment, material, sampling, camera, solver.

Everything that decides what a dataset contains lives here, typed and
validated, so that `Config` alone (plus a seed) reproduces a dataset. The
`paper` preset is the default: the setup of the paper's published code,
which made its tables (`published`). `Config()`'s field defaults are the
`paper-text` preset, which follows the text of section 4.1.1 instead.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PositiveFloat,
    PositiveInt,
    ValidationError,
    model_validator,
)

from hangnet.errors import HangnetError

Vec3 = tuple[float, float, float]
NonNeg = Annotated[float, Field(ge=0)]


class _Strict(BaseModel):
    # Unknown keys are errors: a typo must not silently fall back to a default.
    model_config = ConfigDict(extra="forbid", frozen=True)


# --- scene -----------------------------------------------------------------


class Capsule(_Strict):
    """A segment from `start` to `end` swept by a sphere of `radius` (bars, posts)."""

    kind: Literal["capsule"] = "capsule"
    start: Vec3
    end: Vec3
    radius: PositiveFloat


class Box(_Strict):
    """A box with `half_extents` about `center`, turned by `yaw_deg` about +Z."""

    kind: Literal["box"] = "box"
    center: Vec3
    half_extents: tuple[PositiveFloat, PositiveFloat, PositiveFloat]
    yaw_deg: float = 0.0


class Plane(_Strict):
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


class SceneConfig(_Strict):
    primitives: list[Primitive] = Field(default_factory=paper_hanger)
    gravity: Vec3 = (0.0, 0.0, -9.81)


# --- garment and material ---------------------------------------------------


class GarmentConfig(_Strict):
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


class MaterialConfig(_Strict):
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


# --- trial sampling -----------------------------------------------------------


class SamplingConfig(_Strict):
    """Where the garment is held: a random vertex at a random point, drawn from
    N(pin_mean, pin_std) ("normal", the paper's text) or uniformly in the box
    [pin_min, pin_max] ("uniform", the paper's published code)."""

    distribution: Literal["normal", "uniform"] = "normal"
    pin_mean: Vec3 = (0.0, 0.0, 1.5)
    pin_std: tuple[NonNeg, NonNeg, NonNeg] = (0.01, 0.4, 0.2)
    pin_min: Vec3 | None = None  # uniform only: the box's low corner, metres
    pin_max: Vec3 | None = None  # uniform only: its high corner
    # The garment is brought down vertically in a pinch grip, which cannot pass
    # through the bar: a pin location whose way down from above comes closer
    # than this to any primitive is drawn again (from the trial's own
    # generator, so other trials are unchanged). The paper's spread puts about
    # 1 % of pins under or in the bar; from there the held vertex would be
    # dragged through it, stretching edges by up to 30 % (docs/simulator.md).
    # 0 keeps the plain normal distribution.
    pin_clearance_m: NonNeg = 0.02
    pin_vertices: Literal["all"] | list[Annotated[int, Field(ge=0)]] = "all"
    # The garment's turn about the vertical, uniform in [-range/2, range/2].
    # The paper keeps one orientation (0); 360 makes every orientation equally
    # likely, as for a garment picked up from a table.
    yaw_range_deg: Annotated[float, Field(ge=0, le=360)] = 0.0

    @model_validator(mode="after")
    def _box(self) -> SamplingConfig:
        box = (self.pin_min, self.pin_max)
        if self.distribution == "normal":
            if box != (None, None):
                raise ValueError("pin_min and pin_max apply to distribution: uniform only")
            return self
        if None in box:
            raise ValueError("distribution: uniform needs pin_min and pin_max (the box's corners)")
        for axis, lo, hi in zip("xyz", *box):
            if lo > hi:
                raise ValueError(f"pin_min.{axis} = {lo} is above pin_max.{axis} = {hi}")
        return self

    def location_mean(self) -> tuple[float, float, float]:
        """The pin location's mean, metres: pin_mean, or the box's centre."""
        if self.distribution == "normal":
            return tuple(self.pin_mean)
        return tuple((lo + hi) / 2 for lo, hi in zip(self.pin_min, self.pin_max))

    def location_std(self) -> tuple[float, float, float]:
        """The pin location's standard deviation per axis (a box of side a: a / sqrt 12)."""
        if self.distribution == "normal":
            return tuple(self.pin_std)
        return tuple((hi - lo) / math.sqrt(12) for lo, hi in zip(self.pin_min, self.pin_max))


Angle = Annotated[float, Field(gt=0, lt=180)]


class CameraConfig(_Strict):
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


class SolverConfig(_Strict):
    """Small-steps XPBD: one constraint pass per substep, many substeps.

    96 substeps per frame (dt = 0.43 ms) in both phases. A held garment
    carries its whole weight through the few edges at the pin; a dropped one
    hits the floor at about 4 m/s, and with fewer substeps quads that a fast
    vertex crosses at impact lock inverted (+41 % stretch) and the hang rate
    is not converged in dt (docs/decisions.md, "96 substeps per frame").
    """

    substeps_per_frame: PositiveInt = 96
    held_substeps_per_frame: PositiveInt = 96
    # A trial whose vertices move faster than this has exploded.
    max_speed_m_s: PositiveFloat = 30.0


class ProtocolConfig(_Strict):
    """The paper's trial (section 2): hang, settle, photograph, release, track."""

    frame_dt_s: PositiveFloat = 1.0 / 24.0
    n_frames: Annotated[int, Field(ge=2)] = 51
    floor_threshold_m: float = 0.81
    settle_max_s: PositiveFloat = 8.0
    settle_speed_m_s: PositiveFloat = 0.01
    # While the pin is held, velocities relative to the pin decay at this rate
    # (1/s), like strong air drag, so the garment reaches a static state quickly.
    pinned_damping_per_s: NonNeg = 4.0
    # The held garment is lowered into its pin location from above at this speed.
    lower_speed_m_s: PositiveFloat = 0.5
    # How the garment reaches its pin. "lowered": from above, in its
    # free-hanging shape, as a robot's gripper brings it. "flat": laid out
    # flat and horizontal with the pin vertex at the pin location, held from
    # frame 0 and left to swing down (the paper's published script). A flat
    # start is simulated from flat to the release, with no rest-shape shortcut.
    start: Literal["lowered", "flat"] = "lowered"
    # When the pin lets go. "static": once the garment's speed is under
    # settle_speed_m_s (a trial still moving after settle_max_s fails).
    # "timed": after hold_s of holding, static or not (the script: frame 200
    # at 24 fps); only a trial that diverges fails.
    release: Literal["static", "timed"] = "static"
    hold_s: PositiveFloat = 200 / 24

    @model_validator(mode="after")
    def _hold_frames(self) -> ProtocolConfig:
        if self.release == "timed" and self.hold_frames() < 1:
            raise ValueError(f"hold_s = {self.hold_s} is shorter than one frame")
        return self

    def hold_frames(self) -> int:
        """Frames of holding before a timed release."""
        return round(self.hold_s / self.frame_dt_s)


class GenerationConfig(_Strict):
    """How samples are grouped: part of the config because it fixes the results."""

    batch_size: PositiveInt = 256
    chunk_size: Annotated[int, Field(ge=1, le=64)] = 64

    @model_validator(mode="after")
    def _aligned(self) -> GenerationConfig:
        if self.batch_size % self.chunk_size:
            raise ValueError("generation.batch_size must be a multiple of chunk_size")
        return self


class BlenderConfig(_Strict):
    """Blender cloth settings for `engine.name: blender` (docs/blender.md has the mapping).

    Blender's cloth is a mass-spring model whose parameters are not SI units,
    so they are set here rather than derived from `material`. Measured facts
    (bpy 5.0.1) behind the defaults:
    - Its cloth runs on a slower internal clock: at 24 fps and time_scale 1 a
      free fall has 0.576 g. time_scale = sqrt(1000) / fps restores g.
    - Air drag decays velocities at about air_damping * 0.3 kg / vertex_mass
      per second, so the physical 0.34 g per vertex freezes the cloth in air.
      The default 0.3 kg per vertex keeps drag at air_damping per second.
    """

    quality: PositiveInt = 5  # solver steps per frame
    vertex_mass_kg: PositiveFloat = 0.3
    tension_stiffness: PositiveFloat = 15.0
    compression_stiffness: PositiveFloat = 15.0
    shear_stiffness: PositiveFloat = 15.0
    bending_stiffness: NonNeg = 0.5
    # Spring damping, Blender's "cotton" preset.
    tension_damping: NonNeg = 5.0
    shear_damping: NonNeg = 5.0
    bending_damping: NonNeg = 0.5
    # Air drag while the pin is held (like protocol.pinned_damping_per_s) and after release.
    held_air_damping: NonNeg = 4.0
    air_damping: NonNeg = 0.0
    # The hanger's collision friction (Blender's 0-80 scale, not a Coulomb coefficient).
    obstacle_friction: NonNeg = 5.0
    collision_quality: PositiveInt = 2
    # Contact distance (m) of the cloth (None: material.thickness_m; Blender's
    # default is 0.015) and the hanger's and floor's outer thickness. Below
    # 0.02 (Blender's default) for the latter, cloth sinks up to 28 cm into
    # the floor, and a sheet falling flat from 1 m goes through it.
    collision_distance_m: PositiveFloat | None = None
    obstacle_thickness_m: PositiveFloat = 0.02
    # Self collision from the release on. Without it, Blender's cloth dropped
    # over the bar winds itself around it (CoM at the bar's height) instead of
    # hanging down both sides; with it on while held, the sheet hanging in
    # free space jitters and never becomes static. hangnet's solver needs none.
    self_collision: bool = True
    # Any other ClothSettings attribute of bpy, by name (e.g. {"vel_damping": 0.9}),
    # set after the ones above. A name this Blender lacks stops the run, naming it.
    cloth_settings: dict[str, float | bool | str] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _not_driven(self) -> BlenderConfig:
        owned = {"air_damping", "pin_stiffness", "vertex_group_mass", "mass", "time_scale"}
        taken = sorted(owned & set(self.cloth_settings))
        if taken:
            raise ValueError(
                f"cloth_settings cannot set {', '.join(taken)}: the trial sets it "
                "(use held_air_damping, air_damping, vertex_mass_kg or time_scale)"
            )
        return self

    time_scale: PositiveFloat | None = None  # None: sqrt(1000) / fps


class EngineConfig(_Strict):
    """Which simulator runs the trials: hangnet's batched XPBD or Blender's cloth."""

    name: Literal["hangnet", "blender"] = "hangnet"
    # The engine's version, filled in by the generator (Blender's version for blender).
    version: str | None = None
    blender: BlenderConfig = BlenderConfig()


# randomise's factors on the material, in the order of a trial's draws (`sampling`).
MATERIAL_SCALES = (
    "stretch_compliance_scale",
    "bend_compliance_scale",
    "friction_scale",
    "thickness_scale",
)
# And on the garment's size, drawn in a stream of their own.
GARMENT_SCALES = ("garment_size_scale", "garment_aspect_scale")


class RandomiseConfig(_Strict):
    """Domain randomisation: what changes from trial to trial beyond the pin.

    Each range is (min, max), drawn uniformly and independently per trial from
    the trial's own seed (so a trial's draw is the same in any batch, and
    leaves its pin and yaw as they are), and stored per trial. (0, 0) is off.
    """

    # Added to each world axis of the camera's position, metres.
    camera_shift_m: tuple[float, float] = (0.0, 0.0)
    # The camera turned about its own axes, degrees: each of pitch (about x,
    # right), yaw (about y, down) and roll (about z, forward).
    camera_turn_deg: tuple[float, float] = (0.0, 0.0)
    # Factors on the material's compliances (its softness): one on stretch and
    # shear, one on bending. (1, 1) is off. Flat starts on the CPU only.
    stretch_compliance_scale: tuple[PositiveFloat, PositiveFloat] = (1.0, 1.0)
    bend_compliance_scale: tuple[PositiveFloat, PositiveFloat] = (1.0, 1.0)
    # A factor on the material's friction against the scene (the hanger and
    # the floor). (1, 1) is off. Flat starts on the CPU only.
    friction_scale: tuple[PositiveFloat, PositiveFloat] = (1.0, 1.0)
    # A factor on the material's contact thickness against the scene (how far
    # the cloth keeps from the hanger and the floor). (1, 1) is off. Flat
    # starts on the CPU only.
    thickness_scale: tuple[PositiveFloat, PositiveFloat] = (1.0, 1.0)
    # Factors on the garment's size: `garment_size_scale` on both its sides,
    # `garment_aspect_scale` on its width over its height (the width times its
    # square root, the height over it). The mass follows the area. (1, 1) is
    # off. Towels and sewn garments (stretched, not cut again), flat starts,
    # on the CPU only.
    garment_size_scale: tuple[PositiveFloat, PositiveFloat] = (1.0, 1.0)
    garment_aspect_scale: tuple[PositiveFloat, PositiveFloat] = (1.0, 1.0)

    @model_validator(mode="after")
    def _ordered(self) -> RandomiseConfig:
        ranges = ("camera_shift_m", "camera_turn_deg")
        for name in (*ranges, *MATERIAL_SCALES, *GARMENT_SCALES):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: its min {lo} is above its max {hi}")
        return self

    @property
    def moves_camera(self) -> bool:
        return self.camera_shift_m != (0.0, 0.0) or self.camera_turn_deg != (0.0, 0.0)

    @property
    def varies_material(self) -> bool:
        return any(getattr(self, name) != (1.0, 1.0) for name in MATERIAL_SCALES)

    @property
    def varies_garment(self) -> bool:
        return any(getattr(self, name) != (1.0, 1.0) for name in GARMENT_SCALES)

    @property
    def varies_physics(self) -> bool:
        """Whether trials have their own physics: their own material or garment size."""
        return self.varies_material or self.varies_garment


class Config(_Strict):
    """A whole setup: scene, garment, material, sampling, camera, solver,
    protocol and generation (docs/config.md has every key). A config and a
    seed reproduce a dataset bit for bit. Copies are made with `model_copy`,
    `with_seed`, `with_engine` and `with_batch`.

    >>> cfg = Config()  # the field defaults: the paper-text preset
    >>> wide = cfg.model_copy(update={"garment": GarmentConfig(width_m=0.6)})
    >>> wide.garment.width_m, cfg.garment.width_m
    (0.6, 0.5)
    """

    engine: EngineConfig = EngineConfig()
    scene: SceneConfig = SceneConfig()
    garment: GarmentConfig = GarmentConfig()
    material: MaterialConfig = MaterialConfig()
    sampling: SamplingConfig = SamplingConfig()
    camera: CameraConfig = CameraConfig()
    solver: SolverConfig = SolverConfig()
    protocol: ProtocolConfig = ProtocolConfig()
    generation: GenerationConfig = GenerationConfig()
    randomise: RandomiseConfig = RandomiseConfig()
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0

    @model_validator(mode="after")
    def _pins_above_planes(self) -> Config:
        # Five sigma below the mean (a uniform box: its lowest corner) must
        # still be on the open side of every plane.
        s = self.sampling
        for plane in (p for p in self.scene.primitives if isinstance(p, Plane)):
            n = _unit(plane.normal)
            height = sum((m - q) * c for m, q, c in zip(s.location_mean(), plane.point, n))
            if s.distribution == "uniform":
                half = [(hi - lo) / 2 for lo, hi in zip(s.pin_min, s.pin_max)]
                corner = sum(h * abs(c) for h, c in zip(half, n))
                if height - corner <= 0.0:
                    raise ValueError(
                        f"sampling puts pins under a plane (the box's centre {height:.3f} m "
                        f"above it, its lowest corner {height - corner:.3f} m): raise the box"
                    )
                continue
            spread = math.sqrt(sum((sd * c) ** 2 for sd, c in zip(s.pin_std, n)))
            if height - 5.0 * spread <= 0.0:
                raise ValueError(
                    f"sampling puts pins under a plane (mean {height:.3f} m above it, "
                    f"5 sigma = {5 * spread:.3f} m): raise pin_mean or lower pin_std"
                )
        return self

    @model_validator(mode="after")
    def _material_varies_from_flat(self) -> Config:
        # A lowered start hangs each garment in its rest shape, computed once
        # per pin vertex for the config's material: one material only.
        if self.randomise.varies_material and self.protocol.start != "flat":
            raise ValueError(
                "randomise's material scales need protocol.start: flat "
                "(a lowered start reuses rest shapes of the config's one material)"
            )
        return self

    @model_validator(mode="after")
    def _sizes_of_towels_and_sewn_garments(self) -> Config:
        if not self.randomise.varies_garment:
            return self
        if self.garment.kind == "mesh":
            raise ValueError(
                "randomise's garment scales resize towels and sewn garments, not a mesh "
                "file: scale it with garment.mesh_scale, or set the scales to [1, 1]"
            )
        if self.protocol.start != "flat":
            raise ValueError(
                "randomise's garment scales need protocol.start: flat "
                "(a lowered start reuses rest shapes of the config's one garment)"
            )
        return self

    def with_seed(self, seed: int) -> Config:
        """A copy with another dataset seed (checked: model_copy does not validate)."""
        return self.model_copy(update={"seed": check_seed(seed)})

    def with_engine(self, name: str) -> Config:
        """A copy run by another engine: "hangnet" (its own solver) or "blender"."""
        if name not in ("hangnet", "blender"):
            raise HangnetError(f"unknown --engine {name!r}: use hangnet or blender")
        engine = self.engine.model_copy(update={"name": name})
        return self.model_copy(update={"engine": engine})

    def with_batch(self, batch: int | None) -> Config:
        """A copy whose shards hold `batch` trials; None keeps the config's own,
        except under Blender, which runs trial by trial: its shards of 64 finish
        (and resume) sooner.

        A batch smaller than a chunk becomes the chunk, so that each shard still
        owns whole chunks and has one writer.
        """
        if batch is None:
            if self.engine.name != "blender":
                return self
            batch = BLENDER_BATCH
        chunk = self.generation.chunk_size
        chunk = min(chunk, batch) if batch > 0 else chunk
        if batch <= 0 or batch % chunk:
            raise HangnetError(f"--batch must be a positive multiple of the chunk size {chunk}")
        generation = GenerationConfig(batch_size=batch, chunk_size=chunk)
        return self.model_copy(update={"generation": generation})

    def to_dict(self) -> dict:
        return json.loads(self.model_dump_json())

    def save(self, path: str | Path) -> None:
        path = Path(path)
        data = self.to_dict()
        if path.suffix == ".toml":
            import tomli_w

            path.write_text(tomli_w.dumps(_drop_none(data)))
        else:
            path.write_text(yaml.safe_dump(data, sort_keys=False))


def check_seed(seed: int) -> int:
    """A seed for numpy's SeedSequence and the dataset's attributes: 0..2**63-1."""
    if not 0 <= seed < 2**63:
        raise HangnetError(f"--seed must lie in 0..2**63-1 (got {seed})")
    return seed


def _unit(v: Vec3) -> Vec3:
    norm = math.hypot(*v)
    return (v[0] / norm, v[1] / norm, v[2] / norm)


def _drop_none(data):
    # TOML has no null; a missing key reads back as the default (None).
    if isinstance(data, dict):
        return {k: _drop_none(v) for k, v in data.items() if v is not None}
    if isinstance(data, list):
        return [_drop_none(v) for v in data]
    return data


BLENDER_BATCH = 64  # trials per shard under Blender, unless --batch says otherwise


def tiny() -> Config:
    """A 7 x 7 towel in the paper's scene, with coarse time steps and a 3 s
    settle cap: seconds per dataset instead of minutes. For trying the
    pipeline, the examples and the tests; its physics is not converged
    (use "paper" or "paper-text" for results)."""
    return Config(
        garment=GarmentConfig(width_m=0.3, height_m=0.3, resolution=(7, 7), mass_kg=0.05),
        solver=SolverConfig(substeps_per_frame=12, held_substeps_per_frame=24),
        protocol=ProtocolConfig(settle_max_s=3.0),
        generation=GenerationConfig(batch_size=8, chunk_size=8),
    )


def _box(low: Vec3, high: Vec3) -> Box:
    """An axis-aligned box from its low and high corners."""
    center = tuple((lo + hi) / 2 for lo, hi in zip(low, high))
    return Box(center=center, half_extents=tuple((hi - lo) / 2 for lo, hi in zip(low, high)))


def published_hanger() -> list[Primitive]:
    """The published scene.blend's hanger (roboticslab-uc3m/textiles-hanging): a frame
    of 2 x 2 cm square sections, its top bar along Y at z 0.98-1.00 m on two posts,
    standing on a rectangle of rails 2 cm high, over a floor at z = 0."""
    return [
        Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0)),
        _box((-0.02, -0.54, 0.98), (0.0, 0.50, 1.00)),  # the top bar
        _box((-0.02, -0.54, 0.02), (0.0, -0.52, 0.98)),  # the posts
        _box((-0.02, 0.48, 0.02), (0.0, 0.50, 0.98)),
        _box((-0.27, -0.54, 0.0), (0.25, -0.52, 0.02)),  # the base's rails
        _box((-0.27, 0.48, 0.0), (0.25, 0.50, 0.02)),
        _box((-0.27, -0.52, 0.0), (-0.25, 0.48, 0.02)),
        _box((0.23, -0.52, 0.0), (0.25, 0.48, 0.02)),
    ]


def published() -> Config:
    """The setup of the paper's published code, which made its tables: the box
    hanger, a 12 x 12 cloth of side 0.4787 m laid flat with a uniformly drawn pin
    vertex at a point uniform in a box above the bar, swinging down from the pin
    and released after 8.33 s, seen by the oblique 320 x 240 camera
    (docs/simulator.md, "The published setup"). Its materials are physical
    values, not Blender's."""
    return Config(
        scene=SceneConfig(primitives=published_hanger()),
        garment=GarmentConfig(
            width_m=0.4787, height_m=0.4787, resolution=(12, 12), mass_kg=0.6 * 0.4787**2
        ),
        sampling=SamplingConfig(
            distribution="uniform",
            pin_min=(-0.01, -0.40, 1.3),
            pin_max=(0.01, 0.40, 1.7),
            pin_clearance_m=0.0,
        ),
        camera=CameraConfig(
            width=320,
            height=240,
            position=(0.8636, 1.0357, 0.8729),
            forward=(-0.7080, -0.6710, 0.2203),
            up=(0.1562, 0.1554, 0.9754),
            hfov_deg=58.0,
        ),
        protocol=ProtocolConfig(
            start="flat", release="timed", hold_s=200 / 24, pinned_damping_per_s=1.0
        ),
    )


def sewn(kind: str) -> Config:
    """The `paper` setup with a sewn garment in place of the towel: a T-shirt
    (body 0.4 x 0.5 m, sleeves beyond) or shorts (0.4 m waist, 0.5 m long),
    0.15 kg, edges about 5 cm, its two layers kept 5 mm apart by self-collision."""
    base = published()
    return base.model_copy(
        update={
            "garment": GarmentConfig(
                kind=kind, width_m=0.4, height_m=0.5, edge_m=0.05, mass_kg=0.15
            ),
            "material": base.material.model_copy(update={"self_collision_m": 0.005}),
            # A sewn trial costs about 70 towel trials: smaller shards keep
            # both workers busy to the end and the progress bar moving.
            "generation": GenerationConfig(batch_size=64),
        }
    )


def camera_randomised() -> Config:
    """The `paper` setup seen by a camera off its calibrated pose: each trial's
    camera shifted by up to 5 cm along each axis and turned by up to 3 degrees
    about each of its axes."""
    return published().model_copy(
        update={
            "randomise": RandomiseConfig(camera_shift_m=(-0.05, 0.05), camera_turn_deg=(-3.0, 3.0))
        }  # fmt: skip
    )


def randomised() -> Config:
    """`paper-camera` with each trial's material and towel too: its stretch, shear
    and bending compliances and its friction each times a factor from 0.5 to 2
    (friction 0.2 to 0.8), its towel's side from 0.3 to 0.7 m and its width
    over its height from 2/3 to 3/2."""
    cfg = camera_randomised()
    scales = {name: (0.5, 2.0) for name in MATERIAL_SCALES[:3]}
    side = cfg.garment.width_m  # the published towel is square
    scales["garment_size_scale"] = (0.3 / side, 0.7 / side)
    scales["garment_aspect_scale"] = (2.0 / 3.0, 1.5)
    return cfg.model_copy(update={"randomise": cfg.randomise.model_copy(update=scales)})


# "paper", the default, is what the paper's numbers came from; "paper-text" is
# the paper's text read with guesses where it is silent (Config()'s defaults).
PRESETS: dict[str, Config] = {
    "paper": published(),
    "paper-text": Config(),
    "tiny": tiny(),
    "tshirt": sewn("tshirt"),
    "shorts": sewn("shorts"),
    "paper-camera": camera_randomised(),
    "paper-random": randomised(),
}


def preset(name: str) -> Config:
    """A named config: "paper" (the default everywhere: the setup of the paper's
    published code), "paper-text" (the paper's text, `Config()`), "tiny" (a
    quick try), "tshirt" and "shorts" (the paper's setup with a sewn garment),
    "paper-camera" (the paper's setup, its camera moved a little in every trial)
    or "paper-random" (its camera, material and towel size drawn in every trial).

    >>> preset("paper").garment.resolution, preset("paper").protocol.start
    ((12, 12), 'flat')
    >>> preset("paper-text").garment.resolution
    (21, 21)
    """
    if name not in PRESETS:
        raise HangnetError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


def config_from_dict(data: dict, source: str = "config") -> Config:
    """Validate a plain dict, turning pydantic's report into one readable line."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise HangnetError(f"{source}: {describe_validation_error(exc)}") from None


def describe_validation_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-after"))
    what = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        what = "unknown key (check the spelling against `hangnet config`)"
    got = (
        f" (got {err['input']!r})" if "input" in err and not isinstance(err["input"], dict) else ""
    )
    more = f"; {len(exc.errors()) - 1} more problem(s)" if len(exc.errors()) > 1 else ""
    return f"{where + ': ' if where else ''}{what}{got}{more}"


def load_config(path: str | Path) -> Config:
    """Read a YAML or TOML config; keys left out take `Config()`'s defaults (the
    paper-text preset's: `hangnet config --preset paper` writes a whole file to edit).

    >>> _ = Path("towel.yaml").write_text("garment:\\n  width_m: 0.45\\n")
    >>> load_config("towel.yaml").garment.width_m
    0.45
    """
    path = Path(path)
    if not path.is_file():
        raise HangnetError(f"config file {path} does not exist")
    try:
        text = path.read_text()
        if path.suffix == ".toml":
            import tomllib

            data = tomllib.loads(text)
        else:
            data = yaml.safe_load(text) or {}
    except Exception as exc:  # noqa: BLE001 - any parse failure is a user error
        raise HangnetError(
            f"config file {path} could not be parsed: {exc}".splitlines()[0]
        ) from None
    if not isinstance(data, dict):
        raise HangnetError(f"config file {path} must hold a mapping of sections")
    return config_from_dict(data, source=str(path))
