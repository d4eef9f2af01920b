"""Run the `hangnet` CLI in-process, the way the console script does (errors included)."""

import sys

from hangnet.cli import main


def run_cli(args, capsys):
    """`hangnet ARGS`; returns (exit code, stdout, stderr)."""
    sys.argv = ["hangnet", *map(str, args)]
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err
