"""The `hangnet` command line: a thin layer over the library (`hangnet.api`).

Every command turns a HangnetError into one line on stderr and exit code 1.
The commands live by pipeline stage, each module adding its own to `app`.
"""

from __future__ import annotations

import sys

import typer

from hangnet.cli import dataset, labelling, learning, planning  # noqa: F401 (each adds commands)
from hangnet.cli.app import app, named_config
from hangnet.errors import HangnetError

__all__ = ["app", "main", "named_config"]


def main() -> None:
    try:
        app()
    except HangnetError as exc:
        typer.echo(f"hangnet: error: {exc}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        typer.echo("hangnet: interrupted; rerun the same command to resume", err=True)
        sys.exit(130)
