"""How often a drawn-only robot would touch its cloth: the case for not simulating it.

    .venv/bin/python benchmarks/robot_contact.py [--preset paper-robot] [--trials 512]

The robot is drawn into the picture, not simulated (config/robot.py). This
runs the preset's trials and counts, for each, the garment's vertices at the
photograph that lie inside the gripper's fingers and palm or inside the
forearm: where a simulated robot would have pushed the cloth. It prints the
share of trials with any such vertex, per approach, and the share of all
vertices; not a timing.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from hangnet.config.robot import ParallelGripper
from hangnet.presets import preset
from hangnet.sim.robot import draw_robots, gripper_frame
from hangnet.sim.sampling import sample_seeds
from hangnet.sim.trial import Simulator

# The held vertex itself, and its neighbours within this distance, sit in the
# fingers by construction: that is the grip, not a collision.
GRIP_M = 0.02


def inside(local: np.ndarray, g: ParallelGripper, scale: float, length: float, radius: float):
    """Which points [V, 3] in the gripper's frame lie in a finger, the palm or the forearm."""
    (px, py, pz), (fx, fy, fz) = np.array(g.palm_m) * scale, np.array(g.finger_m) * scale
    gap = g.opening_m * scale / 2
    x, y, z = local.T
    finger = (np.abs(x) >= gap) & (np.abs(x) <= gap + fx) & (np.abs(y) <= fy / 2)
    finger &= (z >= 0) & (z <= fz)
    palm = (np.abs(x) <= px / 2) & (np.abs(y) <= py / 2) & (z >= fz) & (z <= fz + pz)
    arm = (np.hypot(x, y) <= radius) & (z >= fz + pz) & (z <= fz + pz + length)
    return finger | palm | arm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper-robot")
    parser.add_argument("--trials", type=int, default=512)
    args = parser.parse_args()
    cfg = preset(args.preset).with_batch(256)
    sim = Simulator(cfg)
    touched, total, vertices, hit_vertices = Counter(), Counter(), 0, 0
    for start in range(0, args.trials, 256):
        seeds = sample_seeds(1, np.arange(start, min(start + 256, args.trials)))
        batch = sim.run(seeds)
        for k, draw in enumerate(draw_robots(cfg, seeds)):
            verts = batch.released[k].numpy().astype(np.float64)
            held = verts[batch.pin_vertex[k]]
            local = (verts - held) @ gripper_frame(draw, sim.camera.world_from_camera)
            away = np.linalg.norm(verts - held, axis=1) > GRIP_M
            hit = inside(local, cfg.robot.gripper, draw.gripper_scale, draw.forearm_length_m,
                         draw.forearm_thickness_m / 2) & away  # fmt: skip
            total[draw.approach] += 1
            touched[draw.approach] += bool(hit.any())
            vertices, hit_vertices = vertices + int(away.sum()), hit_vertices + int(hit.sum())
    for approach in sorted(total):
        share = touched[approach] / total[approach]
        print(f"{approach:>7}: {touched[approach]} of {total[approach]} trials touch ({share:.1%})")
    print(f"all: {sum(touched.values())} of {sum(total.values())} trials "
          f"({sum(touched.values()) / sum(total.values()):.1%}); "
          f"{hit_vertices / vertices:.2%} of the vertices")  # fmt: skip


if __name__ == "__main__":
    main()
