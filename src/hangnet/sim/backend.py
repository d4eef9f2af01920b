"""Which code runs a simulation: the device check and the solver backend.

Within hangnet's engine:
- `check_device`: the device exists;
- `resolve_backend`: the solver's backend, "fused" (the Numba kernels of
  sim/kernels.py) or "torch";
- `uses_kernels`: whether the helper sweeps (the camera's z-buffer, the
  first-contact sweep) run as Numba kernels.

The bottom of `sim/`: it imports neither torch (but inside `check_device`)
nor any other module of the simulator, so that every module may ask it.
"""

from __future__ import annotations

from hangnet.errors import HangnetError

BACKENDS = ("fused", "torch")


def check_device(device: str) -> None:
    """A one-line error for a device other than cpu and cuda, or a CUDA device that
    this machine does not have."""
    if device not in ("cpu", "cuda"):
        raise HangnetError(f"--device must be cpu or cuda (got {device!r})")
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise HangnetError("--device cuda: no CUDA device is available here; use --device cpu")


def resolve_backend(backend: str, device: str) -> str:
    """The solver code that runs: "auto" is "fused" on the CPU and "torch" elsewhere.

    "fused": the Numba kernels of sim/kernels.py, a whole frame per call (on
    the CPU 5-6x faster than compiled torch, end to end). "torch": tensor
    operations, the readable reference and the GPU path. They agree to float
    rounding.
    """
    if backend == "auto":
        return "fused" if device == "cpu" else "torch"
    if backend not in BACKENDS:
        raise ValueError(f"unknown solver backend {backend!r}: use auto, fused or torch")
    if backend == "fused" and device != "cpu":
        raise ValueError("the fused solver runs on the CPU only: use backend torch on a GPU")
    return backend


def uses_kernels(device_type: str) -> bool:
    """Whether tensors on `device_type` go through the Numba kernels for the camera's
    z-buffer and the first-contact sweep, whatever the solver's backend.

    On the CPU they do: the kernels run the torch code's arithmetic 10x or
    more faster, without its temporaries. Elsewhere the torch code runs.
    """
    return device_type == "cpu"
