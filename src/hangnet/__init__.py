"""hangnet: will a garment dropped onto a hanger hang? Simulation, data and models."""

__version__ = "0.1.0"
__all__ = ["load_model", "plan_release"]


def __getattr__(name: str):
    # Lazy, so that `import hangnet` stays light (no torch until a model is loaded).
    if name == "load_model":
        from hangnet.models.files import load_model

        return load_model
    if name == "plan_release":
        from hangnet.plan import plan_release

        return plan_release
    raise AttributeError(f"module 'hangnet' has no attribute {name!r}")
