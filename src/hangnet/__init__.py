"""hangnet: will a garment dropped onto a hanger hang? Simulation, data and models.

The public API (docs/api.md) is `hangnet.api`, whose names are attributes of
the package, imported on first use: `hangnet.generate(...)`, `hangnet.train(...)`.
"""

from hangnet.api import __all__  # hangnet.api itself imports only the stdlib
from hangnet.version import __version__ as __version__


def __getattr__(name: str):
    # Lazy, so that `import hangnet` stays light (no torch until a model or the
    # simulator is used).
    if name in __all__:
        from hangnet import api

        return getattr(api, name)
    raise AttributeError(f"module 'hangnet' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *__all__])
