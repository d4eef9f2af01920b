"""A trial's random draws: its seed, its pin vertex, its pin location and its yaw.

Sample i's randomness depends only on (dataset seed, i), so a dataset is the
same whatever its batches or workers, and a pin location is drawn again only
while the gripper's vertical way down to it passes too close to the scene.
"""

from __future__ import annotations

import numpy as np
import torch

from hangnet.config import Config
from hangnet.config.trials import GARMENT_SCALES, MATERIAL_SCALES
from hangnet.errors import HangnetError
from hangnet.sim.world import World


def sample_seeds(seed: int, indices: np.ndarray) -> np.ndarray:
    """Per-sample seeds: sample i's randomness depends only on (seed, i)."""
    return np.array(
        [
            np.random.SeedSequence(seed, spawn_key=(int(i),)).generate_state(1, np.uint64)[0]
            for i in indices
        ],
        dtype=np.uint64,
    )


def sample_pins(cfg: Config, seeds: np.ndarray, n_vertices: int):
    """Pin vertex, pin location and garment yaw (degrees) for each per-sample seed.

    Each sample draws from its own generator, in this order: the vertex, the
    location (again while its way down from above passes within
    `pin_clearance_m` of a primitive), the yaw. So a redrawn location changes
    that sample only.
    """
    allowed = (
        np.arange(n_vertices)
        if cfg.sampling.pin_vertices == "all"
        else np.array(cfg.sampling.pin_vertices)
    )
    if allowed.max() >= n_vertices:
        raise HangnetError(
            f"sampling.pin_vertices names vertex {allowed.max()}, but the garment has {n_vertices}"
        )
    rngs = [np.random.default_rng(int(s)) for s in seeds]
    vertex = np.array([allowed[rng.integers(len(allowed))] for rng in rngs], dtype=np.int64)
    xyz = pin_locations(cfg, rngs)
    half = cfg.sampling.yaw_range_deg / 2
    yaw = np.array([rng.uniform(-half, half) for rng in rngs], dtype=np.float64)
    return vertex, xyz, yaw


# The camera's draws come from a stream of their own, so that randomising the
# camera leaves every trial's pin, vertex and yaw as they were.
CAMERA_STREAM = 0xCA3E8A


def sample_camera_offsets(cfg: Config, seeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each trial's camera shift [B, 3] (metres, world axes) and turn [B, 3] (degrees:
    pitch, yaw, roll about the camera's own axes), uniform in `randomise`'s ranges."""
    r = cfg.randomise
    shift, turn = np.zeros((len(seeds), 3)), np.zeros((len(seeds), 3))
    for k, seed in enumerate(seeds):
        rng = np.random.default_rng([int(seed), CAMERA_STREAM])
        shift[k] = rng.uniform(*r.camera_shift_m, 3)
        turn[k] = rng.uniform(*r.camera_turn_deg, 3)
    return shift, turn


# And the material's, for the same reason.
MATERIAL_STREAM = 0x3A7E61


def sample_material_scales(cfg: Config, seeds: np.ndarray) -> np.ndarray:
    """Each trial's factors [B, 4] on its material: on the stretch (and shear)
    compliances, on the bend compliance, on the friction and on the contact
    thickness, uniform in `randomise`'s ranges; ones where they are off.

    Drawn in that order, so adding a later factor left the earlier draws as
    they were."""
    return _uniform_factors(cfg, seeds, MATERIAL_SCALES, MATERIAL_STREAM)


# And the garment's size, so that a config that varies it keeps every other draw.
GARMENT_STREAM = 0x51E7A5


def sample_garment_scales(cfg: Config, seeds: np.ndarray) -> np.ndarray:
    """Each trial's factors [B, 2] on its garment's size and aspect, uniform in
    `randomise`'s ranges; ones where they are off."""
    return _uniform_factors(cfg, seeds, GARMENT_SCALES, GARMENT_STREAM)


def _uniform_factors(cfg: Config, seeds: np.ndarray, names, stream: int) -> np.ndarray:
    """Each trial's factors [B, len(names)] from `randomise`'s ranges `names`, drawn
    in that order from the trial's seed on `stream`; ones where all are off."""
    r = cfg.randomise
    scales = np.ones((len(seeds), len(names)))
    if all(getattr(r, name) == (1.0, 1.0) for name in names):
        return scales
    for k, seed in enumerate(seeds):
        rng = np.random.default_rng([int(seed), stream])
        scales[k] = [rng.uniform(*getattr(r, name)) for name in names]
    return scales


MAX_PIN_DRAWS = 100
PATH_STEP_M = 0.005  # spacing of the points tested along a gripper's way down


def draw_location(s, rng: np.random.Generator) -> np.ndarray:
    """One pin location from the sampling config `s`: normal or uniform in its box."""
    if s.distribution == "uniform":
        return rng.uniform(s.pin_min, s.pin_max)
    return rng.normal(s.pin_mean, s.pin_std)


def pin_locations(cfg: Config, rngs: list[np.random.Generator]) -> np.ndarray:
    """One location per generator from the sampling distribution, reachable from above.

    The garment is brought down vertically in a pinch grip (sim/trial.py),
    so the grip's whole way down, not just its end, must keep
    `pin_clearance_m` from every primitive: a pin just under the bar would
    drag the held vertex through it. A location that fails is drawn again.
    """
    s = cfg.sampling
    xyz = np.array([draw_location(s, rng) for rng in rngs], dtype=np.float64)
    if s.pin_clearance_m == 0 or not len(rngs):
        return xyz
    world = World.from_config(cfg.scene)
    for _ in range(MAX_PIN_DRAWS):
        close = np.flatnonzero(path_clearance(world, xyz) < s.pin_clearance_m)
        if not len(close):
            return xyz
        for k in close:
            xyz[k] = draw_location(s, rngs[k])
    raise HangnetError(
        f"{len(close)} pin locations stayed within sampling.pin_clearance_m = "
        f"{s.pin_clearance_m} m of the scene after {MAX_PIN_DRAWS} draws: move "
        "the sampling distribution away from the hanger, or lower pin_clearance_m"
    )


def path_clearance(world: World, xyz: np.ndarray) -> np.ndarray:
    """Distance [K] from the scene of the vertical path from above down to each pin [K, 3].

    Sampled every PATH_STEP_M from the pin up to the top of the scene, so it
    is exact to within half a step. Above the top the distance only grows.
    """
    rise = max(world.top() - xyz[:, 2].min(), 0.0)
    heights = np.arange(0.0, rise + 2 * PATH_STEP_M, PATH_STEP_M)
    points = xyz[:, None, :] + heights[None, :, None] * np.array([0.0, 0.0, 1.0])  # [K, H, 3]
    sd, _ = world.signed_distance(torch.as_tensor(points.transpose(2, 0, 1)))
    return sd.numpy().min(1)
