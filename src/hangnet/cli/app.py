"""The `hangnet` command's app and what several of its commands share."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from hangnet.errors import HangnetError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False)


def named_config(preset: str | None, config: Path | None):
    """The config that --preset or --config names (default: the paper preset)."""
    from hangnet import api

    if preset and config:
        raise HangnetError("give --preset or --config, not both")
    return api.load_config(config) if config else api.preset(preset or "paper")


def echo_now(message: str) -> None:
    """Print and flush at once: a server's URL must reach a pipe before it blocks."""
    typer.echo(message)
    sys.stdout.flush()


# Shared by evaluate and robustness: both read each sample's stored camera pose.
ALIGN_CAMERA = typer.Option(
    False, "--align-camera", help="Align each image from its camera's pose to the calibrated one"
)
