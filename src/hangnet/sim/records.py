"""What a trial leaves behind: the record of a batch of trials, its status codes and its label.

numpy only, so that reading a dataset (`hangnet info`, `show`, `view`,
`split`) never imports the simulator's torch and Numba.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

# paper, 3.2: P(floor) above this predicts floor, for a model and for the re-drops alike.
DECISION_THRESHOLD = 0.5

# A sample's status: not yet written, simulated, or failed (diverged or never static).
STATUS_EMPTY, STATUS_OK, STATUS_FAILED = 0, 1, 2


@dataclass
class TrialBatch:
    """Everything the dataset stores for a batch of trials, as numpy arrays."""

    depth_mm: np.ndarray  # uint16 [B, H, W]
    com: np.ndarray  # float32 [B, T, 3]
    floor: np.ndarray  # uint8 [B]
    pin_vertex: np.ndarray  # int32 [B]
    pin_xyz: np.ndarray  # float32 [B, 3]
    pin_yaw_deg: np.ndarray  # float32 [B], the garment's turn about the vertical
    seed: np.ndarray  # uint64 [B]
    status: np.ndarray  # uint8 [B]
    settle_s: np.ndarray  # float32 [B]
    verts_release: np.ndarray  # float16 [B, V, 3]
    verts_final: np.ndarray  # float16 [B, V, 3]
    # float32 [B, 4, 4]: the camera that took each image (world from camera);
    # None: the config's camera for every trial (an engine that cannot move it).
    camera_pose: np.ndarray | None = None
    # float32 [B, 2]: each trial's factors on the stretch (and shear) and bend
    # compliances (`randomise`); None: ones, the config's material.
    compliance_scale: np.ndarray | None = None
    # float32 [B]: each trial's friction coefficient against the scene;
    # None: the config's material's.
    friction: np.ndarray | None = None
    # float32 [B]: each trial's contact thickness against the scene, m;
    # None: the config's material's.
    thickness_m: np.ndarray | None = None
    # float32 [B, 2]: each trial's garment width and height, m; None: the config's.
    garment_size_m: np.ndarray | None = None
    # uint16 [B, H, W]: what each trial's camera saw before the garment and the
    # robot came into view, its room included (config `room`); None: no room.
    background_mm: np.ndarray | None = None

    def head(self, n: int) -> TrialBatch:
        """The first n trials, stored fields only (extras such as `frames` are not kept)."""
        return self.rows(0, n)

    def rows(self, start: int, stop: int) -> TrialBatch:
        """Trials start..stop, stored fields only."""
        return TrialBatch(
            **{f.name: _rows(getattr(self, f.name), slice(start, stop)) for f in fields(self)}
        )

    @staticmethod
    def concat(parts: list[TrialBatch]) -> TrialBatch:
        """The trials of `parts`, in order, stored fields only."""
        names = [f.name for f in fields(TrialBatch)]
        values = {k: [getattr(p, k) for p in parts] for k in names}
        return TrialBatch(**{k: None if any(v is None for v in vs) else np.concatenate(vs)
                             for k, vs in values.items()})  # fmt: skip


def _rows(values: np.ndarray | None, rows: slice):
    return None if values is None else values[rows]


def label_floor(com: np.ndarray, status: np.ndarray, threshold_m: float) -> np.ndarray:
    """The paper's label (eq. 2): 1 where the final CoM is below the threshold.

    Failed trials carry no label (0), and are excluded by their status.
    """
    floor = (com[:, -1, 2] < threshold_m).astype(np.uint8)
    floor[status != STATUS_OK] = 0
    return floor
