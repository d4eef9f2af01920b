"""Where a command writes: one rule for every `--out` (docs/cli.md, 'Outputs').

A command writes into a place that is free (absent, or an empty folder), or
into its own earlier work, which it resumes or rewrites. Anything else (a
file, a dataset, another kind's model or report, a folder of unrelated files)
is refused with one line that names what is there, unless the caller passes
`force`: then it is removed first, and the command says so.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from hangnet.errors import HangnetError

# The file that marks each kind of output folder hangnet writes.
MARKERS = {
    "zarr.json": "a dataset",
    "model.json": "a model",
    "checkpoint.pt": "an unfinished model",
    "report.md": "a report",
    "robustness.md": "a robustness report",
    "plan_run.json": "a plan run",
}


def say(message: str) -> None:
    """A line about the command's output, on stderr beside the progress bars."""
    print(f"hangnet: {message}", file=sys.stderr, flush=True)


def what_is_there(path: Path) -> str | None:
    """What `path` holds, as a message names it; None where the place is free."""
    if path.is_symlink() and not path.exists():
        return "a broken link"
    if not path.exists():
        return None
    if not path.is_dir():
        return "a file"
    entries = sorted(p.name for p in path.iterdir())
    if not entries:
        return None
    for marker, kind in MARKERS.items():
        if marker in entries:
            return kind
    shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
    return f"a folder of {len(entries)} other files ({shown})"


def claim_folder(
    path: str | Path,
    is_own: Callable[[Path], bool],
    force: bool = False,
    progress: bool = True,
) -> bool:
    """Make `path` the command's output folder, without creating it.

    True where it holds the command's own earlier work (`is_own(path)`), which
    the caller resumes or rewrites; False where it is free, or was replaced
    with `force`. Anything else is a HangnetError naming what is there.
    """
    path = Path(path)
    writable_parent(path)
    there = what_is_there(path)
    if there is None:
        return False
    if there != "a file" and there != "a broken link" and is_own(path):
        return True
    if not force:
        raise HangnetError(
            f"{path} holds {there}: choose another --out, or pass --force to replace it"
        )
    remove(path)
    if progress:
        say(f"replacing {there} at {path} (--force)")
    return False


def claim_report(out: str | Path, marker: str, force: bool, progress: bool) -> None:
    """A report's folder: free, or holding the same kind of report (its `marker`
    file), which is rewritten."""
    if claim_folder(out, lambda path: (path / marker).is_file(), force, progress) and progress:
        say(f"rewriting the report in {out}")


def claim_file(path: str | Path, force: bool = False, progress: bool = True) -> None:
    """Make `path` the command's output file: free, or an existing file replaced with
    `force`. A folder there is refused even with `force`."""
    path = Path(path)
    writable_parent(path)
    if path.is_dir():
        raise HangnetError(f"{path} is a folder: give a file name for the output")
    if path.exists() or path.is_symlink():
        if not force:
            raise HangnetError(f"{path} exists: choose another name, or pass --force to replace it")
        if progress:
            say(f"replacing {path} (--force)")


# What matplotlib writes, by the file name's ending.
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".webp", ".tif", ".tiff", ".eps")


def claim_figure(path: str | Path) -> None:
    """A figure's file: a known image ending, not a folder; an older figure there is
    replaced (a figure is redrawn from its data at any time)."""
    path = Path(path)
    if path.suffix.lower() not in FIGURE_SUFFIXES:
        raise HangnetError(
            f"{path}: unknown image type {path.suffix or '(none)'}; "
            f"end the name in one of {', '.join(FIGURE_SUFFIXES)}"
        )
    writable_parent(path)
    if path.is_dir():
        raise HangnetError(f"{path} is a folder: give a file name for the figure")


def writable_parent(path: str | Path) -> None:
    """A clear error where the output's folder cannot be made or written."""
    parent = Path(path).absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise HangnetError(f"cannot write {path}: {parent} is a file, not a folder")
    try:  # a real write: access() says yes to root even where the file system says no
        tempfile.TemporaryFile(dir=parent).close()
    except OSError:
        raise HangnetError(f"cannot write {path}: {parent} is not writable") from None


def remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()
