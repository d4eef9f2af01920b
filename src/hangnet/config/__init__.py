"""The generation config: the whole setup (`Config`), its checks across sections, and
its files.

Everything that decides what a dataset contains is typed and validated here,
so that `Config` alone (plus a seed) reproduces a dataset. Its sections live in
`config/scene.py` (scene, garment, material, camera) and `config/trials.py`
(sampling, solver, protocol, generation, randomise) and `config/robot.py`
(the robot and the room the camera sees); the named setups in
`hangnet/presets.py`. `Config()`'s field defaults are the `paper-text` preset,
which follows the text of section 4.1.1; the `paper` preset, the default
everywhere, is the setup of the paper's published code, which made its tables.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import (
    Field,
    PositiveFloat,
    PositiveInt,
    ValidationError,
    model_validator,
)

from hangnet.config.base import NonNeg, Strict, Vec3
from hangnet.config.robot import RobotConfig, RoomConfig
from hangnet.config.scene import (
    CameraConfig,
    GarmentConfig,
    MaterialConfig,
    Plane,
    SceneConfig,
)
from hangnet.config.trials import (
    GenerationConfig,
    ProtocolConfig,
    RandomiseConfig,
    SamplingConfig,
    SolverConfig,
)
from hangnet.errors import HangnetError
from hangnet.outputs import claim_file


class BlenderConfig(Strict):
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


ENGINES = ("hangnet", "blender")  # hangnet's own solver, Blender's cloth


class EngineConfig(Strict):
    """Which simulator runs the trials: hangnet's batched XPBD or Blender's cloth."""

    name: Literal[ENGINES] = "hangnet"
    # The engine's version, filled in by the generator (Blender's version for blender).
    version: str | None = None
    blender: BlenderConfig = BlenderConfig()


class Config(Strict):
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
    # Drawn into the depth image only (config/robot.py); None: neither is there.
    robot: RobotConfig | None = None
    room: RoomConfig | None = None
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

    @model_validator(mode="after")
    def _robot_for_its_ranges(self) -> Config:
        if self.randomise.robot is not None and self.robot is None:
            raise ValueError("randomise.robot varies a robot: give the robot section too")
        if (self.robot or self.room) and self.engine.name != "hangnet":
            raise ValueError(
                "the robot and the room are drawn by hangnet's engine only: "
                "remove the robot and room sections, or use engine.name: hangnet"
            )
        return self

    def with_seed(self, seed: int) -> Config:
        """A copy with another dataset seed (checked: model_copy does not validate)."""
        return self.model_copy(update={"seed": check_seed(seed)})

    def with_engine(self, name: str) -> Config:
        """A copy run by another engine: "hangnet" (its own solver) or "blender"."""
        if name not in ENGINES:
            raise HangnetError(f"unknown --engine {name!r}: use {' or '.join(ENGINES)}")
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
        """The config as plain data; sections that are off (None) are left out, so that
        a config without them is written, stamped and hashed as it was before they existed."""
        data = json.loads(self.model_dump_json())
        for *parents, key in OPTIONAL_SECTIONS:
            section = data
            for name in parents:
                section = section[name]
            if section.get(key, 0) is None:
                del section[key]
        return data

    def save(self, path: str | Path, force: bool = False) -> None:
        """Write the config to a .yaml (or .yml) or .toml file; an existing file is
        refused, unless `force` replaces it."""
        path = Path(path)
        if path.suffix not in (".yaml", ".yml", ".toml"):
            raise HangnetError(f"{path}: give a config file name ending in .yaml or .toml")
        claim_file(path, force)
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


# Sections a config may leave off (None), by their path.
OPTIONAL_SECTIONS = (("robot",), ("room",), ("randomise", "robot"))

BLENDER_BATCH = 64  # trials per shard under Blender, unless --batch says otherwise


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
