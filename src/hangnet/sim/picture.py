"""What the camera sees beside the garment and the hanger: the robot and the room.

`Picture` draws, for one trial's camera, the depth of its gripper and forearm
(sim/robot.py) and of its room (sim/room.py), both float32 metres [H, W] with
inf where they are not. The trial takes the nearest of these, the garment and
the scene; the room and the scene alone are the trial's background: the
empty scene a real camera would capture once, before the garment and robot
come into view.
"""

from __future__ import annotations

import numpy as np
import torch

from hangnet.config import Config
from hangnet.sim import raycast
from hangnet.sim.camera import Camera
from hangnet.sim.robot import RobotDraw, draw_robots, robot_mesh
from hangnet.sim.room import drawn_room, fixed_room


class Picture:
    """The robot and the room of a config, drawn per trial. Both are placed by the
    config's camera (`nominal`: the room behind the hanger as it sees it, the arm
    beside it), so that a trial's camera, moved under `randomise`, sees them move."""

    def __init__(self, cfg: Config, nominal: Camera):
        self.cfg = cfg
        self.pose = nominal.world_from_camera
        self.fixed = fixed_room(cfg) if cfg.room is not None else None

    @property
    def draws(self) -> bool:
        return self.cfg.robot is not None or self.cfg.room is not None

    def robots(self, seeds: np.ndarray) -> list[RobotDraw] | None:
        return draw_robots(self.cfg, seeds) if self.cfg.robot is not None else None

    def robot_depth(self, camera: Camera, draw: RobotDraw, held: np.ndarray) -> torch.Tensor:
        """The gripper and forearm holding the point `held` [3], as `camera` sees them."""
        verts, tris = robot_mesh(self.cfg.robot, draw, held, self.pose)
        points = torch.from_numpy(verts[None].astype(np.float32))
        return camera.garment_depth(points, torch.from_numpy(tris))[0]

    def room_depth(self, camera: Camera, seed: int, garment: np.ndarray) -> torch.Tensor:
        """The trial's room, placed behind its held garment's vertices `garment` [V, 3]."""
        drawn = drawn_room(self.cfg, seed, garment, self.pose)
        rows = [np.concatenate([a, b]) for a, b in zip(self.fixed, drawn)]
        return torch.from_numpy(raycast.scene_depth(camera, rows)).float()

    def depth_mm(self, camera: Camera, scene: torch.Tensor, garment: torch.Tensor,
                 triangles: torch.Tensor, seed: int, held: np.ndarray,
                 robot: RobotDraw | None) -> tuple[np.ndarray, np.ndarray | None]:  # fmt: skip
        """One trial's depth image [1, H, W] mm, its garment [1, V, 3] over the `scene`'s
        depth with its room behind and its robot (None: the config has none) holding it;
        and its background [1, H, W] mm, the scene and the room alone (None: no room)."""
        background = None
        if self.cfg.room is not None:
            room = self.room_depth(camera, seed, garment[0].cpu().numpy())
            scene = torch.minimum(scene.to(garment.device), room.to(garment.device))
            background = camera.to_mm(scene[None])
        nearest = torch.minimum(camera.garment_depth(garment, triangles)[0],
                                scene.to(garment.device))  # fmt: skip
        if robot is not None:
            nearest = torch.minimum(nearest, self.robot_depth(camera, robot, held))
        return camera.to_mm(nearest[None]), background
