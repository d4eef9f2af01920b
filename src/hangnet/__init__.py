"""hangnet: will a garment dropped onto a hanger hang? Simulation, data and models."""

__version__ = "0.1.0"
