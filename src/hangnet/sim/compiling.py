"""torch.compile for kernels whose batch or candidate count changes every call."""

from __future__ import annotations

from collections.abc import Callable

import torch


def compile_dynamic(fn: Callable, size_of: Callable[..., int]) -> Callable:
    """`fn` compiled once for every size, with calls of size 0 or 1 run eagerly.

    dynamic=True makes the sizes symbolic, but torch still specialises sizes 0
    and 1, and each specialisation is a recompile; past the recompile limit it
    falls back to eager for good. `size_of(*args)` names the varying size.
    """
    compiled = torch.compile(fn, dynamic=True)

    def call(*args):
        return compiled(*args) if size_of(*args) >= 2 else fn(*args)

    return call
