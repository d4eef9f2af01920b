"""The engines' common interface, and the one place that decides how a simulation runs.

Two engines run trials: hangnet's own solver (`sim.trial.Simulator`) and
Blender's cloth (`sim.blender.BlenderSimulator`). Both implement `Engine`, so
the generator and the cross-check take either from `make_engine`, which picks
it from the config's `engine.name`.

This is the simulator's front door: nothing in `sim/` imports it. Which
solver code runs within hangnet's engine is `sim/backend.py`'s rule.

This module imports neither torch nor Numba: the engines are imported only
when `make_engine` makes one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import TYPE_CHECKING, Protocol

import numpy as np

from hangnet.config import ENGINES
from hangnet.errors import HangnetError

if TYPE_CHECKING:
    from hangnet.config import Config
    from hangnet.sim.records import TrialBatch


class Engine(Protocol):
    """What the generator and the cross-check ask of an engine."""

    cfg: Config

    @property
    def trials_are_independent(self) -> bool:
        """Whether a trial's arrays are its own, bit for bit, whatever batch it runs in."""
        ...

    def run(
        self,
        seeds: np.ndarray,
        record_frames: bool = False,
        timings: dict | None = None,
        on_done: Callable[[int], object] | None = None,
    ) -> TrialBatch:
        """One trial per seed, from the pins `sim.sampling.sample_pins` draws for it.

        With `record_frames`, the batch also carries every frame's vertices
        (`batch.frames`, [T, B, V, 3]). `timings` accumulates seconds per
        phase; `on_done(k)` is called as k more trials finish.
        """
        ...

    def run_batches(
        self,
        batches: Iterable[tuple[object, np.ndarray]],
        record_frames: bool = False,
        timings: dict | None = None,
    ) -> Iterator[tuple[object, TrialBatch]]:
        """`run` over (key, seeds) batches, taken lazily; yields (key, TrialBatch)
        as each batch is done, in any order."""
        ...


def make_engine(
    cfg: Config,
    device: str = "cpu",
    compile: bool = False,
    *,
    rest_shapes=None,
    backend: str = "auto",
    workers: int = 1,
) -> Engine:
    """The engine `cfg.engine.name` names, for `cfg`.

    hangnet's engine runs on `device` with the solver `backend`
    (`resolve_backend`), from the given `sim.rest.RestShapes` (computed here
    when None); `compile` applies torch.compile to the torch backend. Blender
    runs on the CPU in `workers` processes at once; it takes no device,
    backend or rest shapes.
    """
    name = cfg.engine.name
    if name == "hangnet":
        from hangnet.sim.trial import Simulator

        return Simulator(cfg, device, compile, rest_shapes=rest_shapes, backend=backend)
    if name == "blender":
        from hangnet.sim.blender import BlenderSimulator

        if cfg.randomise.moves_camera:
            raise HangnetError(
                "randomise.camera_* moves the camera in hangnet's own engine only: "
                "use --engine hangnet, or set both ranges to [0, 0]"
            )
        if cfg.randomise.varies_physics:
            raise HangnetError(
                "randomise's garment and material scales vary the trials in hangnet's own "
                "engine only: use --engine hangnet, or set them to [1, 1]"
            )
        return BlenderSimulator(cfg, workers=workers)
    raise HangnetError(f"unknown engine {name!r}: use {' or '.join(ENGINES)}")
