"""The `hangnet` console script: the command line, with Ctrl-C caught from the start.

The script's own import of the CLI (typer and the commands, about 0.1 s) is
where an early Ctrl-C lands; here it ends in one line, as it does later on.
"""

import sys


def main() -> None:
    try:
        from hangnet.cli import main as run
    except KeyboardInterrupt:
        print("hangnet: interrupted", file=sys.stderr)
        sys.exit(130)
    run()
