"""The named setups (`preset(name)`): the paper's published code, the paper's text,
a quick try, sewn garments, and the paper's setup with its camera, material and
towel drawn per trial. Each is a `Config` (hangnet/config), built here once.
"""

from __future__ import annotations

from hangnet.config import Config
from hangnet.config.base import Vec3
from hangnet.config.robot import APPROACHES, RobotConfig, RobotRanges, RoomConfig
from hangnet.config.scene import (
    Box,
    CameraConfig,
    GarmentConfig,
    Plane,
    Primitive,
    SceneConfig,
)
from hangnet.config.trials import (
    MATERIAL_SCALES,
    GenerationConfig,
    ProtocolConfig,
    RandomiseConfig,
    SamplingConfig,
    SolverConfig,
)
from hangnet.errors import HangnetError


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


def robot_room() -> Config:
    """The `paper` setup as a robot's camera sees it: a parallel gripper and its
    forearm at the held vertex, from above, the side or behind, tilted up to 20
    degrees, rolled up to 90 either way, the gripper 0.8 to 1.25 times its size,
    the forearm 0.5 to 1.5 times its length and 0.7 to 1.4 times its thickness;
    behind the hanger a wall in half the trials, a table in a third, and up to
    three boxes on the floor. Drawn only: every trial's physics is `paper`'s."""
    ranges = RobotRanges(approaches=APPROACHES, approach_tilt_deg=(0.0, 20.0),
                         wrist_roll_deg=(-90.0, 90.0), gripper_scale=(0.8, 1.25),
                         forearm_length_scale=(0.5, 1.5),
                         forearm_thickness_scale=(0.7, 1.4))  # fmt: skip
    room = RoomConfig(wall_probability=0.5, table_probability=1 / 3, boxes=(0, 3))
    cfg = published()
    return cfg.model_copy(
        update={
            "robot": RobotConfig(),
            "room": room,
            "randomise": cfg.randomise.model_copy(update={"robot": ranges}),
        }  # fmt: skip
    )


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
    "paper-robot": robot_room(),
}


def preset(name: str) -> Config:
    """A named config: "paper" (the default everywhere: the setup of the paper's
    published code), "paper-text" (the paper's text, `Config()`), "tiny" (a
    quick try), "tshirt" and "shorts" (the paper's setup with a sewn garment),
    "paper-camera" (the paper's setup, its camera moved a little in every trial)
    "paper-random" (its camera, material and towel size drawn in every trial)
    or "paper-robot" (its robot's gripper and arm, and a room, in every picture).

    >>> preset("paper").garment.resolution, preset("paper").protocol.start
    ((12, 12), 'flat')
    >>> preset("paper-text").garment.resolution
    (21, 21)
    """
    if name not in PRESETS:
        raise HangnetError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    return PRESETS[name]
