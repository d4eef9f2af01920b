"""A labelling session: one labeller's pass over a fixed subset, written to its labels file.

The file's format and its replay are in labels_file.py. A session appends one
row per answer (or `withdrawn` row per undo), flushed and fsynced before it
returns, holds an exclusive lock on the file so that no second session
interleaves positions, and skips any request id already in the file.
"""

from __future__ import annotations

import csv
import io
import os
import threading
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from hangnet.data.dataset import Dataset
from hangnet.errors import HangnetError
from hangnet.label.labels_file import (
    ANSWERS,
    REQUEST_ID,
    WITHDRAWN,
    LabelsFile,
    Row,
    SessionKey,
    pick_subset,
    read_labels,
)


def _fsync_dir(path: Path) -> None:
    """Make a new file's directory entry durable too (POSIX; a no-op elsewhere)."""
    if os.name != "posix":
        return
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _lock(handle) -> None:
    """One session per labels file: a second server would interleave positions."""
    try:
        import fcntl
    except ImportError:  # Windows: no advisory locks; the request ids still dedupe
        return
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        raise HangnetError(
            f"{handle.name} is in use by another hangnet label session: stop that one first"
        ) from None


class LabelSession:
    """One labeller's pass over a fixed subset, backed by the labels file."""

    def __init__(self, path: str | Path, key: SessionKey, subset: np.ndarray, labeller: str):
        self.path = Path(path)
        self.key = key
        self.subset = subset
        self.labeller = " ".join(labeller.split()) or "anonymous"  # one line per row
        self.notice = ""
        self._mutex = threading.Lock()
        if not self.path.exists() or self.path.stat().st_size == 0:
            self._create()
        self._handle = open(self.path, "r+", encoding="utf-8", newline="")  # noqa: SIM115
        try:
            _lock(self._handle)
            parsed = self._load()
        except BaseException:
            self._handle.close()
            raise
        self._answers = list(parsed.answers)
        self._requests = parsed.requests
        self._handle.seek(0, os.SEEK_END)

    def _create(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "w", encoding="utf-8", newline="") as handle:
            handle.write(self.key.header())
            handle.flush()
            os.fsync(handle.fileno())
        _fsync_dir(self.path)

    def _load(self) -> LabelsFile:
        head = read_labels(self.path)  # header first: a mismatch beats a subset error
        why = head.key.mismatch(self.key)
        if why:
            raise HangnetError(f"refusing labels file {self.path}: {why}")
        parsed = read_labels(self.path, self.subset)
        if parsed.partial_tail:
            # The process died inside a write, before it replied: that answer was
            # never acknowledged, so dropping the fragment loses nothing shown as saved.
            self._handle.truncate(self.path.stat().st_size - parsed.partial_tail)
            self._handle.flush()
            os.fsync(self._handle.fileno())
            self.notice = f"dropped an unfinished last line ({parsed.partial_tail} bytes)"
        return parsed

    def close(self) -> None:
        self._handle.close()

    @property
    def position(self) -> int:
        """The first position without a standing answer."""
        return len(self._answers)

    @property
    def done(self) -> bool:
        return self.position >= self.key.n

    def state(self) -> dict:
        """What the page may know: progress only, never the sample, its truth or pin."""
        with self._mutex:
            return {"position": self.position, "n": self.key.n, "done": self.done}

    def answer(self, position: int, answer: str, request: str) -> dict:
        """Record `answer` for `position`; a repeat or a stale page changes nothing."""
        if answer not in ANSWERS:
            raise ValueError(f"answer must be one of {ANSWERS}")
        self._check_request(request)
        with self._mutex:
            if request not in self._requests and position == self.position and not self.done:
                row = self._append(position, int(self.subset[position]), answer, request)
                self._answers.append(row)
            return {"position": self.position, "n": self.key.n, "done": self.done}

    def undo(self, position: int, request: str) -> dict:
        """Withdraw the answer at `position` if it is the last one; else a no-op."""
        self._check_request(request)
        with self._mutex:
            if request not in self._requests and self._answers and position == self.position - 1:
                last = self._answers[-1]
                self._append(position, last.index, WITHDRAWN, request)
                self._answers.pop()
            return {"position": self.position, "n": self.key.n, "done": self.done}

    def sample_at(self, position: int) -> int:
        """The dataset index shown at `position` (for the server, never for the page)."""
        if not 0 <= position < self.key.n:
            raise IndexError(position)
        return int(self.subset[position])

    @staticmethod
    def _check_request(request: str) -> None:
        if not REQUEST_ID.match(request or ""):
            raise ValueError("request id must be 1-64 letters, digits, '-' or '_'")

    def _append(self, position: int, index: int, answer: str, request: str) -> Row:
        time = datetime.now(UTC).isoformat(timespec="seconds")
        buffer = io.StringIO()
        csv.writer(buffer, lineterminator="\n").writerow(
            [position, index, answer, self.labeller, time, request]
        )
        self._handle.write(buffer.getvalue())
        self._handle.flush()
        os.fsync(self._handle.fileno())
        self._requests.add(request)
        return Row(0, position, index, answer, self.labeller, time, request)


def open_session(
    dataset: str | Path, labels: str | Path, n: int, split: str, seed: int, labeller: str
) -> tuple[Dataset, LabelSession]:
    """The dataset and its session, refusing a labels file made for anything else."""
    ds = Dataset(dataset)
    subset = pick_subset(ds, split, n, seed)
    key = SessionKey.for_dataset(ds, split, seed, n)
    return ds, LabelSession(labels, key, subset, labeller)
