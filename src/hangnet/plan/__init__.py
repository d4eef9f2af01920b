"""The release planner: where a robot should let go of a held garment so that it hangs.

`plan_release` and `plan_grasp` are the calls for robot code; `closed_loop.run_plan` evaluates
planners by simulating their choices (`hangnet plan`). See docs/planner.md.
"""

from __future__ import annotations

import numpy as np

from hangnet.errors import HangnetError


def plan_release(model, grasp_vertex: int, candidates=None) -> tuple[np.ndarray, float]:
    """Where to let go of a garment held by `grasp_vertex`: (xyz [3] metres, P(hang)).

    `model` is a state model (`hangnet.load_model("pretrained/paper-state")`)
    or its directory. `candidates` [K, 3] are the release points to choose
    from; by default the reachable grid of the setup's release region
    (`plan.region.ReleaseRegion.default`).

    >>> import hangnet
    >>> xyz, p_hang = hangnet.plan_release("pretrained/paper-state", grasp_vertex=65)
    >>> bool(p_hang > 0.5)
    True
    """
    from hangnet.plan.planners import best_release

    state = state_model(model, "plan_release")
    if not 0 <= int(grasp_vertex) < state.n_vertices:
        raise HangnetError(
            f"grasp vertex {grasp_vertex} is not a vertex of the garment "
            f"(0..{state.n_vertices - 1})"
        )
    if candidates is None:
        candidates = default_candidates(state)
    candidates = np.atleast_2d(np.asarray(candidates, np.float64))
    if candidates.size == 0 or candidates.shape[1] != 3:
        raise HangnetError(
            f"candidates must be [K, 3] release points, K > 0 (got {candidates.shape})"
        )
    xyz, p_hang, _ = best_release(state, int(grasp_vertex), candidates)
    return xyz, p_hang


def plan_grasp(model) -> tuple[int, np.ndarray, float]:
    """Where to pick a flat garment up and where to let go of it: (grasp vertex,
    xyz [3] metres, P(hang)), as `hangnet plan --grasp choose` decides.

    The grasp is the vertex whose best release the state model rates highest;
    its release point is the one nearest the region's middle along the bar
    among those rated as good (docs/planner.md, "Grasp and release"). The
    decision is the same for every garment of the setup: make it once.

    >>> import hangnet
    >>> vertex, xyz, p_hang = hangnet.plan_grasp("pretrained/paper-state")
    >>> vertex, [round(float(c), 3) for c in xyz], bool(p_hang > 0.99)
    (78, [-0.01, 0.08, 1.425], True)
    """
    from hangnet.plan.planners import StatePlanner

    state = state_model(model, "plan_grasp")
    vertex, xyz, p_hang, _ = StatePlanner(model_config(state), state).decide(-1, 0)
    return vertex, xyz, p_hang


def state_model(model, user: str):
    """A state model from itself or its directory; a one-line error for another task."""
    from hangnet.models.files import load_model
    from hangnet.plan.planners import check_task

    state = load_model(model) if not hasattr(model, "predict") else model
    check_task(state, ("state",), user)
    return state


def default_candidates(model) -> np.ndarray:
    """The reachable grid [K, 3] of the default release region of a model's setup.

    Kept on the model after the first call: testing each point's way down
    through the scene takes a few hundred milliseconds, ten times the
    state model's own work for a decision.
    """
    from hangnet.plan.region import ReleaseRegion, candidate_points

    grid = getattr(model, "_default_candidates", None)
    if grid is None:
        cfg = model_config(model)
        grid = candidate_points(cfg, ReleaseRegion.default(cfg))
        grid.flags.writeable = False  # shared by every later call
        model._default_candidates = grid
    return grid


def model_config(model):
    """The config (`hangnet.config.Config`) of the dataset a model was trained on."""
    from hangnet.config import Config

    return Config.model_validate(model.meta["dataset"]["config"])
