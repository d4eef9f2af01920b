"""The image planner: `ImageSearch`, the loop a robot runs with its camera (visit
candidates, photograph, let go on sight or return to the best), and `ImagePlanner`,
which runs that loop in the simulator with a robot's placement noise."""

from __future__ import annotations

import time

import numpy as np

from hangnet.errors import HangnetError
from hangnet.plan.planners import SimulatingPlanner, check_task, to_choice

# By default the image planner lets go on sight once a view's P(hang) reaches 0.85:
# it hangs as many random grasps as going back to the best of all M views, or
# more, with about half the views, and with the grasp chosen it lets go at the
# first (docs/planner.md). None: it sees all M and goes back to the best.
STOP_AT = 0.85


def check_stop_at(stop_at: float | None) -> float | None:
    """None (never let go on sight) or a P(hang) in (0, 1]."""
    if stop_at is not None and not 0 < stop_at <= 1:
        raise HangnetError(f"stop-at must be a P(hang) in (0, 1], or off (got {stop_at})")
    return stop_at


class ImageSearch:
    """The image planner's loop, for a robot: visit candidates, photograph, and let go
    on sight once the image model's P(hang) reaches `stop_at`, else return to the best.

    A held garment never comes back to the same state: a robot that returns to
    a candidate lets go of another swing of it, and misses the point by its
    placement error again. The view it has now is the one it can trust.

    >>> search = ImageSearch(image_model, candidates, stop_at=0.85)  # doctest: +SKIP
    >>> while (xyz := search.next()) is not None:         # doctest: +SKIP
    ...     robot.move_held_garment_to(xyz); robot.wait_until_still()
    ...     search.observe(camera.depth_mm())
    >>> if not search.stopped:                            # doctest: +SKIP
    ...     robot.move_held_garment_to(search.best()[0])  # back to the best seen
    >>> robot.release()                                   # doctest: +SKIP
    """

    def __init__(self, image_model, candidates: np.ndarray, stop_at: float | None = STOP_AT):
        check_task(image_model, ("classification", "multi"), "the image planner")
        self.model = image_model
        self.candidates = np.atleast_2d(np.asarray(candidates, np.float64))
        self.stop_at = check_stop_at(stop_at)
        self.p_hang: list[float] = []

    @property
    def stopped(self) -> bool:
        """Whether the last view reached `stop_at`: let go now, where the garment is."""
        return bool(self.p_hang) and self.stop_at is not None and self.p_hang[-1] >= self.stop_at

    def next(self) -> np.ndarray | None:
        """Where to move the held garment next, or None when it is time to let go."""
        k = len(self.p_hang)
        return None if self.stopped or k >= len(self.candidates) else self.candidates[k]

    def observe(self, depth_mm: np.ndarray) -> float:
        """P(hang) from the depth image [H, W] (uint16 mm) taken at the current candidate."""
        if self.next() is None:
            raise HangnetError("the search is over (stopped, or every candidate seen): call best()")
        p = float(1 - self.model.predict_mm(depth_mm)["p_floor"][0])
        self.p_hang.append(p)
        return p

    def reject(self) -> None:
        """The current candidate cannot be let go (the garment never got still)."""
        self.p_hang[-1] = -1.0

    def best(self) -> tuple[np.ndarray, float]:
        """Where to let go and its P(hang): the current view if it stopped the search,
        else the best candidate seen."""
        if not self.p_hang:
            raise HangnetError("no candidate observed yet: call observe() first")
        k = len(self.p_hang) - 1 if self.stopped else int(np.argmax(self.p_hang))
        return self.candidates[k], self.p_hang[k]


class ImagePlanner(SimulatingPlanner):
    """Visit the state model's top M candidates in turn, each with its own placement
    noise, and photograph the garment settled there; let go on sight once the image
    model's P(hang) reaches `stop_at`, else (or with `stop_at` None) go back to the
    best seen."""

    name = "image"

    def __init__(self, cfg, sim, image_model, state=None, m: int = 16, region=None,
                 stop_at: float | None = STOP_AT, noise_m: float = 0.005):  # fmt: skip
        super().__init__(cfg, sim, state, m, region)
        self.image_model, self.stop_at = image_model, check_stop_at(stop_at)
        self.noise_m = noise_m

    def choose(self, vertex, seeds):
        from hangnet.plan.execute import photograph, settle_at

        out, released_at = [], []
        for v, seed in zip(np.asarray(vertex), np.asarray(seeds)):
            t0 = time.perf_counter()
            g, shortlist = self.shortlist(int(v))
            search = ImageSearch(self.image_model, shortlist, self.stop_at)
            secs = time.perf_counter() - t0
            # Every visit is simulated up front (simulation is the robot's real time,
            # not counted); the search sees them in order and may stop early.
            visits = shortlist + self.visit_noise(int(seed), len(shortlist))
            settled = settle_at(self.sim, np.full(len(shortlist), g), visits)
            images = photograph(self.sim, settled.positions, np.full(len(shortlist), g),
                                np.full(len(shortlist), seed))  # fmt: skip
            t0 = time.perf_counter()
            for image, ok in zip(images, settled.settled):
                search.observe(image)
                if not ok:  # a garment that never got still cannot be released there
                    search.reject()
                if search.next() is None:
                    break
            xyz, p = search.best()
            seen = len(search.p_hang)
            released_at.append(visits[seen - 1] if search.stopped else np.full(3, np.nan))
            out.append((g, xyz, p, seen, secs + time.perf_counter() - t0))
        choice = to_choice(out)
        choice.released_at = np.array(released_at, np.float64).reshape(-1, 3)
        return choice

    def visit_noise(self, seed: int, m: int) -> np.ndarray:
        return visit_noise(seed, m, self.noise_m)


def visit_noise(seed: int, m: int, sigma_m: float) -> np.ndarray:
    """Offsets [m, 3] of a trial's visits: a robot misses every point it aims at."""
    rng = np.random.default_rng([seed, VISIT_STREAM])
    return rng.standard_normal((m, 3)) * sigma_m


VISIT_STREAM = 0x7669_7369
