"""Planners: for garments held by known vertices, where to let go so that they hang.

Every planner answers the same question through `choose(vertex, seeds)`:
given the held vertex of each trial (or -1 where the planner may choose the
grasp too), a release point, the grasp it chose, its own P(hang) where it
has one, and what the decision cost (images taken, seconds of compute).

- `random`: the dataset's own distribution (the paper's protocol, a baseline).
- `centre`: over the bar's middle at the sampling mean's height.
- `state`: the best of the region's grid under the state model.
- `image`: the closed loop a robot runs: the state model's top M candidates,
  visited in turn, settled and photographed. The garment is let go on sight
  as soon as a view's P(hang) reaches `stop_at` (the state photographed is
  the state released); if none does, or with `stop_at` None, the best
  view's point is revisited and let go. It lives in plan/image_planner.py,
  beside `ImageSearch`, the same loop for a robot.
- `simulate`: the oracle: K simulated drops at each of the top candidates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hangnet.errors import HangnetError
from hangnet.plan.region import GRID, ReleaseRegion, candidate_points, reachable

if TYPE_CHECKING:
    from hangnet.config import Config

PLANNERS = ("random", "centre", "state", "image", "simulate")
# Grasp choice scores every vertex on a coarser grid (over the bar's centre line,
# 5 cm steps), takes the best vertex's point nearest the region's middle along
# the bar among those as good as its best, then refines it on the full grid nearby.
GRASP_GRID = (1, 21, 17)
# P(hang) this close to a grasp's best counts as as good: a saturated state model
# ranks no finer (StatePlanner.grasp_window).
GRASP_TOLERANCE = 0.01


@dataclass
class Choice:
    """One decision per trial."""

    vertex: np.ndarray  # int64 [N] the grasped vertex
    xyz: np.ndarray  # float64 [N, 3] where to let go
    p_hang: np.ndarray  # float32 [N] the planner's own estimate (NaN: none)
    images: np.ndarray  # int64 [N] depth images taken to decide
    seconds: np.ndarray  # float64 [N] compute per decision (simulation not counted)
    # float64 [N, 3]: where the garment already is when it is let go on sight (the
    # visit's own placement noise included); NaN: the closed loop places it at xyz
    # with the trial's placement noise.
    released_at: np.ndarray | None = None


def best_release(
    state, vertex: int, candidates: np.ndarray
) -> tuple[np.ndarray, float, np.ndarray]:
    """The candidate [3] with the highest P(hang) for a garment held by `vertex`,
    that P(hang), and P(hang) at every candidate [K]."""
    p_floor = state.predict(np.full(len(candidates), vertex), candidates)["p_floor"]
    k = int(np.argmin(p_floor))
    return candidates[k].copy(), float(1 - p_floor[k]), 1 - p_floor


def best_grasp(state, n_vertices: int, candidates: np.ndarray) -> tuple[int, np.ndarray, float]:
    """The (vertex, release point) pair with the highest P(hang) over all vertices.

    The state model gives a vertex and its mirror images the same P(hang) at
    mirrored points, so where the candidates are mirror-symmetric too, one
    vertex per mirror orbit is enough (about a quarter of a square towel's).
    """
    best = (-1, candidates[0], -1.0)
    for v in grasp_representatives(state, n_vertices, candidates):
        xyz, p, _ = best_release(state, int(v), candidates)
        if p > best[2]:
            best = (int(v), xyz, p)
    return best


def grasp_representatives(state, n_vertices: int, candidates: np.ndarray) -> np.ndarray:
    """One vertex per mirror orbit if every mirror maps the candidates onto themselves,
    else every vertex."""
    mirrors = state.net.mirrors() if hasattr(state, "net") else {}
    rounded = {tuple(p) for p in np.round(candidates, 9)}
    for sx, sy in mirrors:
        image = np.round(candidates * np.array([sx, sy, 1.0]), 9)
        if any(tuple(p) not in rounded for p in image):
            return np.arange(n_vertices)
    orbit_min = np.arange(n_vertices)
    for perm in mirrors.values():
        orbit_min = np.minimum(orbit_min, perm[:n_vertices])
    return np.unique(orbit_min)


class Planner:
    """Shared plumbing: the config, the region's candidates and the timing."""

    name = "planner"

    def __init__(self, cfg: Config, region: ReleaseRegion | None = None):
        self.cfg = cfg
        self.region = region or ReleaseRegion.default(cfg)
        self._grid = {}

    @property
    def garment(self):
        """The setup's garment, built once (its rest pose is centred on the origin)."""
        if not hasattr(self, "_garment"):
            from hangnet.sim.garment import build_garment

            self._garment = build_garment(self.cfg.garment, self.cfg.material)
        return self._garment

    def candidates(self, shape=GRID) -> np.ndarray:
        if shape not in self._grid:
            self._grid[shape] = candidate_points(self.cfg, self.region, shape)
        return self._grid[shape]

    def choose(self, vertex: np.ndarray, seeds: np.ndarray) -> Choice:
        out = []
        for v, seed in zip(np.asarray(vertex), np.asarray(seeds)):
            t0 = time.perf_counter()
            g, xyz, p, images = self.decide(int(v), int(seed))
            out.append((g, xyz, p, images, time.perf_counter() - t0))
        return to_choice(out)

    def decide(self, vertex: int, seed: int) -> tuple[int, np.ndarray, float, int]:
        """(grasp, release point, P(hang) or NaN, images) for one trial; vertex -1: choose."""
        raise NotImplementedError


class RandomPlanner(Planner):
    """The paper's protocol: a vertex and a point drawn as the dataset draws them."""

    name = "random"

    def decide(self, vertex, seed):
        from hangnet.sim.sampling import sample_pins

        drawn, xyz, _ = sample_pins(self.cfg, np.array([seed]), self.garment.n_vertices)
        return (int(drawn[0]) if vertex < 0 else vertex), xyz[0], float("nan"), 0


class CentrePlanner(Planner):
    """Over the bar's middle (the region's centre across and along it) at the
    sampling mean's height; choosing the grasp, it takes the garment's centre."""

    name = "centre"

    def decide(self, vertex, seed):
        point = np.array(
            [np.mean(self.region.x), np.mean(self.region.y), self.cfg.sampling.location_mean()[2]]
        )
        if vertex < 0:  # the vertex nearest the flat garment's centre
            vertex = int(self.garment.rest_positions.norm(dim=1).argmin())
        return vertex, point, float("nan"), 0


class StatePlanner(Planner):
    """The region's grid point with the highest P(hang) under the state model."""

    name = "state"

    def __init__(self, cfg, state, region=None):
        super().__init__(cfg, region)
        self.state = state
        self._grasp = None

    def decide(self, vertex, seed):
        if vertex < 0:  # the same for every trial: the setup is fixed
            g, window = self.grasp_window()
            xyz, p, _ = best_release(self.state, g, window)
            return g, xyz, p, 0
        xyz, p, _ = best_release(self.state, vertex, self.candidates())
        return vertex, xyz, p, 0

    def grasp_window(self) -> tuple[int, np.ndarray]:
        """The chosen grasp and the full grid's points [K, 3] around its coarse release
        point (+- two coarse steps), where its release is refined.

        For a good grasp the state model's P(hang) saturates near 1 over much
        of the bar, and its ranking there says little: its top points for the
        centre vertex lie near the box's ends, where the garment's width
        reaches past the bar's end and hangs less often than over its middle
        (docs/planner.md). So among coarse points within GRASP_TOLERANCE of the
        best, the one nearest the region's middle along the bar is taken, and
        the window around it, not the whole grid, is where the release is sought.
        """
        if self._grasp is None:
            coarse = self.candidates(GRASP_GRID)
            g, _, _ = best_grasp(self.state, self.state.n_vertices, coarse)
            _, p_best, p = best_release(self.state, g, coarse)
            off_middle = np.abs(coarse[:, 1] - np.mean(self.region.y))
            off_middle[p < p_best - GRASP_TOLERANCE] = np.inf
            point = coarse[np.lexsort((-p, off_middle))[0]]  # nearest the middle, then best
            # Only the window's points are tested for reach: the whole grid's test
            # would be most of the decision's compute.
            fine = self.region.grid(GRID)
            window = fine[np.all(np.abs(fine - point) <= self._coarse_step() * 2 + 1e-9, axis=1)]
            window = window[reachable(self.cfg, window)]
            self._grasp = (g, window if len(window) else self.candidates())
        return self._grasp

    def _coarse_step(self) -> np.ndarray:
        spans = np.array([hi - lo for lo, hi in (self.region.x, self.region.y, self.region.z)])
        return spans / np.maximum(np.array(GRASP_GRID) - 1, 1)


def top_candidates(state, vertex: int, candidates: np.ndarray, m: int) -> np.ndarray:
    """The m candidates [m, 3] with the highest P(hang), best first."""
    _, _, p_hang = best_release(state, vertex, candidates)
    return candidates[np.argsort(-p_hang, kind="stable")[:m]]


def check_task(model, tasks: tuple[str, ...], user: str) -> None:
    """A one-line error unless `model` was trained for one of `tasks`."""
    task = model.meta.get("task")
    if task not in tasks:
        raise HangnetError(
            f"{user} needs a model of task {' or '.join(tasks)}; "
            f"{model.directory} is a {task} model"
        )


def check_count(name: str, value: int) -> int:
    if value < 1:
        raise HangnetError(f"{name} must be at least 1 (got {value})")
    return value


class SimulatingPlanner(Planner):
    """A planner that visits candidates in the simulator: the state model's top M."""

    def __init__(self, cfg, sim, state, m: int, region=None):
        super().__init__(cfg, region)
        self.sim, self.state, self.m = sim, state, check_count("M", m)
        self._grasp_choice = StatePlanner(cfg, state, region) if state is not None else None

    def shortlist(self, vertex: int) -> tuple[int, np.ndarray]:
        """(grasp, its M candidates): the state model's best, or a spread of the grid.

        A chosen grasp's candidates are the best of the state planner's window
        around its choice, that choice first.
        """
        if vertex < 0:
            if self._grasp_choice is None:
                raise HangnetError(f"planner {self.name} needs a state model to choose the grasp")
            vertex, grid = self._grasp_choice.grasp_window()
        else:
            grid = self.candidates()
        if self.state is None:
            pick = np.linspace(0, len(grid) - 1, min(self.m, len(grid))).round().astype(int)
            return vertex, grid[pick]
        return vertex, top_candidates(self.state, vertex, grid, self.m)


class SimulatePlanner(SimulatingPlanner):
    """The oracle: K simulated drops at each of M candidates, each with its own
    placement noise; the candidate that hung most often wins."""

    name = "simulate"

    def __init__(self, cfg, sim, state=None, m: int = 16, k: int = 4, noise_m=0.005, region=None):
        super().__init__(cfg, sim, state, m, region)
        self.k, self.noise_m = check_count("K", k), noise_m

    def choose(self, vertex, seeds):
        from hangnet.plan.execute import hanged, simulate_releases

        lists = [self.shortlist(int(v)) for v in np.asarray(vertex)]
        grasps, points = [], []
        for (g, shortlist), seed in zip(lists, np.asarray(seeds)):
            rng = np.random.default_rng([int(seed), ORACLE_STREAM])
            noise = rng.standard_normal((len(shortlist), self.k, 3)) * self.noise_m
            points.append((shortlist[:, None] + noise).reshape(-1, 3))
            grasps.append(np.full(len(points[-1]), g))
        floor, status = simulate_releases(self.sim, np.concatenate(grasps), np.concatenate(points))
        out, at = [], 0
        for g, shortlist in lists:
            n = len(shortlist) * self.k
            hung = hanged(floor[at : at + n], status[at : at + n]).reshape(-1, self.k)
            rate = hung.mean(1)
            best = int(np.argmax(rate))  # ties: the state model's better candidate
            out.append((g, shortlist[best], float(rate[best]), 0, 0.0))
            at += n
        return to_choice(out)


ORACLE_STREAM = 0x6F72_636C


def to_choice(rows) -> Choice:
    g, xyz, p, images, secs = zip(*rows) if rows else ((),) * 5
    return Choice(
        np.array(g, np.int64), np.array(xyz, np.float64).reshape(-1, 3),
        np.array(p, np.float32), np.array(images, np.int64), np.array(secs, np.float64),
    )  # fmt: skip
