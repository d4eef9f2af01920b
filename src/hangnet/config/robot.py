"""What else the depth camera sees: the robot holding the garment, and the room behind.

Both are drawn into the depth image only. The physics does not see them: the
gripper holds one vertex, as the pin always has, and lets go of it at the
release; the room stands behind the hanger (docs/robustness.md says how far).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, PositiveFloat, model_validator

from hangnet.config.base import NonNeg, Strict, check_ranges
from hangnet.config.scene import Primitive

Size3 = tuple[PositiveFloat, PositiveFloat, PositiveFloat]
APPROACHES = ("above", "side", "behind")
Approach = Literal["above", "side", "behind"]


class ParallelGripper(Strict):
    """Two fingers on a palm: the held vertex lies between the fingertips.

    Sizes are (across the jaws, across the fingers, along the approach), metres.
    """

    kind: Literal["parallel"] = "parallel"
    palm_m: Size3 = (0.09, 0.05, 0.06)
    finger_m: Size3 = (0.012, 0.022, 0.05)
    # Between the fingers' inner faces: the cloth they hold.
    opening_m: NonNeg = 0.006


class MeshGripper(Strict):
    """The user's own gripper, an OBJ or STL triangle mesh, in its own frame: the
    held point at the origin, +Z along the approach from the held point towards
    the wrist, +X across the jaws. `scale` turns its units into metres (0.001 for
    millimetres)."""

    kind: Literal["mesh"] = "mesh"
    path: str
    scale: PositiveFloat = 1.0


Gripper = Annotated[ParallelGripper | MeshGripper, Field(discriminator="kind")]


class RobotConfig(Strict):
    """The gripper at the held vertex, and the forearm behind it.

    `approach`: where the arm comes from, seen from the hanger: `above` (the
    forearm rises vertically from the wrist), `side` (it runs along the bar) or
    `behind` (it runs horizontally away from the camera). `wrist_roll_deg` turns
    the gripper about the approach axis. A forearm of length 0 is none.
    """

    gripper: Gripper = ParallelGripper()
    approach: Approach = "above"
    forearm_length_m: NonNeg = 0.30
    forearm_thickness_m: PositiveFloat = 0.08
    wrist_roll_deg: float = 0.0


Scale = tuple[PositiveFloat, PositiveFloat]


class RobotRanges(Strict):
    """`randomise.robot`: each trial's robot, drawn from its own seed about the
    robot section's. `approaches`: drawn uniformly among these (none: the robot's
    one). The approach axis tilted by up to `approach_tilt_deg` towards any side;
    the wrist's roll plus `wrist_roll_deg`; factors on the whole gripper and on
    the forearm's length and thickness. (0, 0) and (1, 1) are off."""

    approaches: tuple[Approach, ...] = ()
    approach_tilt_deg: tuple[NonNeg, NonNeg] = (0.0, 0.0)
    wrist_roll_deg: tuple[float, float] = (0.0, 0.0)
    gripper_scale: Scale = (1.0, 1.0)
    forearm_length_scale: tuple[NonNeg, NonNeg] = (1.0, 1.0)
    forearm_thickness_scale: Scale = (1.0, 1.0)

    @model_validator(mode="after")
    def _ordered(self) -> RobotRanges:
        names = ("approach_tilt_deg", "wrist_roll_deg", "gripper_scale",
                 "forearm_length_scale", "forearm_thickness_scale")  # fmt: skip
        check_ranges(self, names, "randomise.robot.")
        return self


class RoomConfig(Strict):
    """What stands behind the hanger within the sensor's range, drawn only.

    `primitives` stand in every trial. The rest is drawn per trial from the
    trial's own seed: a wall with probability `wall_probability`, its plane
    `wall_distance_m` behind the bar along the camera's horizontal view, its
    normal turned by `wall_angle_deg` about +Z from facing the camera; a table
    with probability `table_probability`; and `boxes` boxes, each side
    `box_size_m`, their bottoms `box_lift_m` above the floor (on shelves the
    camera does not see). Tables and boxes stand `clutter_distance_m` behind
    the bar, spread `clutter_spread_m` across the view.
    """

    primitives: list[Primitive] = []
    wall_probability: Annotated[float, Field(ge=0, le=1)] = 0.0
    wall_distance_m: tuple[PositiveFloat, PositiveFloat] = (0.3, 0.7)
    wall_angle_deg: tuple[float, float] = (-30.0, 30.0)
    table_probability: Annotated[float, Field(ge=0, le=1)] = 0.0
    boxes: tuple[Annotated[int, Field(ge=0)], Annotated[int, Field(ge=0)]] = (0, 0)
    box_size_m: tuple[PositiveFloat, PositiveFloat] = (0.1, 0.4)
    box_lift_m: tuple[NonNeg, NonNeg] = (0.0, 1.5)
    clutter_distance_m: tuple[PositiveFloat, PositiveFloat] = (0.3, 0.7)
    clutter_spread_m: PositiveFloat = 0.8

    @model_validator(mode="after")
    def _ordered(self) -> RoomConfig:
        names = ("wall_distance_m", "wall_angle_deg", "boxes", "box_size_m", "box_lift_m",
                 "clutter_distance_m")  # fmt: skip
        check_ranges(self, names, "room.")
        return self
