"""The `hangnet` command line: a thin layer over the library (`hangnet.api`).

One rule for every command: whatever goes wrong reaches the user as one
line on stderr and a non-zero exit (docs/cli.md, 'Errors'). A HangnetError
says what is wrong and how to fix it; an error hangnet did not foresee says
its kind and asks for `hangnet --debug ...`, which shows the traceback.
The commands live by pipeline stage, each module adding its own to `app`.
"""

from __future__ import annotations

import functools
import sys

import typer

from hangnet.cli import dataset, labelling, learning, planning  # noqa: F401 (each adds commands)
from hangnet.cli.app import RESUMABLE, app, debugging, named_config
from hangnet.errors import HangnetError

__all__ = ["app", "main", "named_config"]


class Interrupted(Exception):
    """Ctrl-C inside a command, carried past typer (which would turn it into exit 130)."""


def main() -> None:
    try:
        code = _command().main(standalone_mode=False)
    except (typer.Abort, KeyboardInterrupt):  # before a command ran: nothing to resume
        _stop(130, "interrupted")
    except typer.TyperException as exc:  # usage: a wrong option or argument (click's own)
        _stop(getattr(exc, "exit_code", 2), _usage(exc))
    except Interrupted:
        name = _command_name()
        again = "; rerun the same command to resume" if name in RESUMABLE else ""
        _stop(130, f"interrupted{again}")
    except HangnetError as exc:
        _stop(1, f"error: {exc}")
    except Exception as exc:  # noqa: BLE001 - the one place where nothing may escape
        if debugging():
            raise
        _stop(1, _unforeseen(exc))
    if code == 130:  # typer's own word for a Ctrl-C while it read the command line
        _stop(130, "interrupted")
    sys.exit(code if isinstance(code, int) else 0)


def _command():
    """The click command of `app`, each subcommand's Ctrl-C carried past typer."""
    command = typer.main.get_command(app)
    for sub in [command, *getattr(command, "commands", {}).values()]:
        sub.callback = _carry_interrupts(sub.callback)
        # A switch takes no value: --help shows none ("<bool>" reads as one).
        for param in [*sub.params, sub.get_help_option(typer.Context(sub))]:
            if getattr(param, "is_flag", False):
                param.metavar = ""
    return command


def _carry_interrupts(callback):
    @functools.wraps(callback)
    def run(*args, **kwargs):
        try:
            return callback(*args, **kwargs)
        except KeyboardInterrupt:
            raise Interrupted from None

    return run


def _usage(exc: Exception) -> str:
    """click's usage error as one line, with where to read the usage."""
    ctx = getattr(exc, "ctx", None)
    where = ctx.command_path if ctx is not None else "hangnet"
    message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    return f"error: {message} (see `{where} --help`)"


def _unforeseen(exc: Exception) -> str:
    """One line for an error no check caught: its kind, its words, and where to go on."""
    if isinstance(exc, OSError) and exc.strerror:
        where = f"{exc.filename}: " if exc.filename else ""
        return f"error: {where}{exc.strerror}"
    words = str(exc).strip().splitlines()
    text = f"{type(exc).__name__}: {words[0]}" if words else type(exc).__name__
    return (
        f"error: unexpected {text} (rerun with `hangnet --debug {_command_name()} ...` "
        "for the traceback, and report it)"
    )


def _command_name() -> str:
    names = [a for a in sys.argv[1:] if not a.startswith("-")]
    return names[0] if names else ""


def _stop(code: int, message: str) -> None:
    typer.echo(f"hangnet: {message}", err=True)
    sys.stdout.flush()
    sys.exit(code)
