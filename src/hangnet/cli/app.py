"""The `hangnet` command's app and what several of its commands share."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

from hangnet.errors import HangnetError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False)

# The commands that a rerun resumes where an interrupt left them.
RESUMABLE = {"generate", "resim", "train", "plan", "plan-views"}
_DEBUG = {"on": bool(os.environ.get("HANGNET_DEBUG"))}


def debugging() -> bool:
    """Whether `hangnet --debug` (or HANGNET_DEBUG=1) asks for tracebacks."""
    return _DEBUG["on"]


def _print_version(value: bool) -> None:
    if value:
        from hangnet.version import __version__

        typer.echo(f"hangnet {__version__}")
        raise typer.Exit()


@app.callback()
def hangnet(
    version: bool = typer.Option(
        False, "--version", callback=_print_version, is_eager=True, help="Print the version"
    ),
    debug: bool = typer.Option(
        False, "--debug", help="Show the traceback of an unexpected error (or HANGNET_DEBUG=1)"
    ),
) -> None:
    """Will this garment hang? Simulate drops onto a hanger, train and run models that
    answer from one depth image, and plan where a robot lets go (docs/cli.md)."""
    _DEBUG["on"] = _DEBUG["on"] or debug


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


# The presets' names, written out so that `--help` needs no config import
# (tests/test_bad_input.py holds them to presets.PRESETS).
PRESET_NAMES = ("paper", "paper-text", "tiny", "tshirt", "shorts", "paper-camera",
                "paper-random", "paper-robot")  # fmt: skip
PRESET_HELP = f"Named config: {', '.join(PRESET_NAMES)} (default: paper)"

# Every command that writes a folder or file: replace what is there (src/hangnet/outputs.py).
FORCE = typer.Option(False, "--force", help="Replace what --out holds (default: refuse)")

# Shared by evaluate and robustness: both read each sample's stored camera pose.
ALIGN_CAMERA = typer.Option(
    False, "--align-camera", help="Align each image from its camera's pose to the calibrated one"
)
