"""How trials are drawn and run: the pin's sampling, the solver, the protocol, the
grouping into shards and the per-trial randomisation."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, PositiveFloat, PositiveInt, model_validator

from hangnet.config.base import NonNeg, Strict, Vec3, check_ranges
from hangnet.config.robot import RobotRanges

# --- trial sampling -----------------------------------------------------------


class SamplingConfig(Strict):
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


class SolverConfig(Strict):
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


class ProtocolConfig(Strict):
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


class GenerationConfig(Strict):
    """How samples are grouped: part of the config because it fixes the results."""

    batch_size: PositiveInt = 256
    chunk_size: Annotated[int, Field(ge=1, le=64)] = 64

    @model_validator(mode="after")
    def _aligned(self) -> GenerationConfig:
        if self.batch_size % self.chunk_size:
            raise ValueError("generation.batch_size must be a multiple of chunk_size")
        return self


# randomise's factors on the material, in the order of a trial's draws (`sampling`).
MATERIAL_SCALES = (
    "stretch_compliance_scale",
    "bend_compliance_scale",
    "friction_scale",
    "thickness_scale",
)
# And on the garment's size, drawn in a stream of their own.
GARMENT_SCALES = ("garment_size_scale", "garment_aspect_scale")


class RandomiseConfig(Strict):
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
    # The robot's approach, roll and sizes (config/robot.py); None: the robot's own.
    robot: RobotRanges | None = None

    @model_validator(mode="after")
    def _ordered(self) -> RandomiseConfig:
        ranges = ("camera_shift_m", "camera_turn_deg")
        check_ranges(self, (*ranges, *MATERIAL_SCALES, *GARMENT_SCALES))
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
