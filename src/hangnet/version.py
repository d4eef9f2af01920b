"""The package's version, at the ground floor so that any module may stamp it."""

__version__ = "0.1.0"
