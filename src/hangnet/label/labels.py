"""The labels file: an append-only CSV that survives kills, reloads and double clicks.

Layout (docs/label.md)::

    # hangnet labels, format 1
    # dataset: data/paper.zarr
    # dataset_id: 5c0f3e9a1b2d4c6e
    # split: test
    # split_seed: 0
    # seed: 0
    # n: 200
    position,index,answer,labeller,time,request
    0,812,floor,alice,2026-12-13T21:30:01+00:00,3f9c...

Every answer is one appended row, flushed and fsynced before the server
replies, so an answer the page has seen acknowledged is on disk. The file is
never rewritten: Undo appends a `withdrawn` row for the last position. The
current answers are what replaying the rows in order leaves, and the session
resumes at the first position without one. Each row carries the id of the
request that made it, and a request id already in the file is not applied
again: a double click, a retried request or a second tab records one answer.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import re
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from hangnet.data.dataset import Dataset
from hangnet.data.split import split_indices
from hangnet.errors import HangnetError

FORMAT_LINE = "# hangnet labels, format 1"
KEY_FIELDS = ("dataset", "dataset_id", "split", "split_seed", "seed", "n")
COLUMNS = ("position", "index", "answer", "labeller", "time", "request")
ANSWERS = ("hang", "floor")
WITHDRAWN = "withdrawn"
REQUEST_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def dataset_id(ds: Dataset) -> str:
    """A short fingerprint of a dataset: its generation config and size.

    The config regenerates the dataset bit for bit, so it identifies the data
    wherever the directory has been moved or copied.
    """
    blob = json.dumps({"config": ds.attrs["config"], "n": len(ds)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def pick_subset(ds: Dataset, split: str, n: int, seed: int) -> np.ndarray:
    """The session's samples, in showing order: a seeded random subset of one split."""
    members = split_indices(ds, split)
    if n < 1:
        raise HangnetError(f"--n must be at least 1 (got {n})")
    if n > len(members):
        raise HangnetError(
            f"--n {n} is larger than the {split} split of {ds.path} ({len(members)} samples)"
        )
    return np.random.default_rng(seed).permutation(members)[:n]


@dataclass(frozen=True)
class SessionKey:
    """What a labels file belongs to; another key means another subset or order."""

    dataset: str
    dataset_id: str
    split: str
    split_seed: int
    seed: int
    n: int

    @staticmethod
    def for_dataset(ds: Dataset, split: str, seed: int, n: int) -> SessionKey:
        split_seed = int(ds.attrs.get("split_seed", -1))
        return SessionKey(str(ds.path), dataset_id(ds), split, split_seed, int(seed), int(n))

    def header(self) -> str:
        lines = [FORMAT_LINE] + [f"# {name}: {getattr(self, name)}" for name in KEY_FIELDS]
        return "\n".join(lines) + "\n" + ",".join(COLUMNS) + "\n"

    def mismatch(self, wanted: SessionKey) -> str | None:
        """Why a file made for `self` cannot serve a session for `wanted`, or None."""
        if self.dataset_id != wanted.dataset_id:
            return (
                f"it belongs to another dataset ({self.dataset}, id {self.dataset_id}), "
                f"not {wanted.dataset} (id {wanted.dataset_id})"
            )
        if self.split_seed != wanted.split_seed:
            return (
                f"it was made on the split with seed {self.split_seed}, and {wanted.dataset} "
                f"is now split with seed {wanted.split_seed}"
            )
        for name, flag in (("split", "--split"), ("seed", "--seed"), ("n", "--n")):
            mine, theirs = getattr(self, name), getattr(wanted, name)
            if mine != theirs:
                return f"it was made with {flag} {mine}, not {flag} {theirs}"
        return None


@dataclass(frozen=True)
class Row:
    line: int
    position: int
    index: int
    answer: str
    labeller: str
    time: str
    request: str


@dataclass(frozen=True)
class LabelsFile:
    """A parsed labels file: its key, its rows, and the answers left after replay."""

    path: Path
    key: SessionKey
    rows: list[Row]
    answers: list[Row]  # answers[p] is the standing answer for position p
    partial_tail: int  # bytes of an interrupted last write (no newline), ignored

    @property
    def requests(self) -> set[str]:
        return {row.request for row in self.rows}


def _parse_header(path: Path, lines: list[str]) -> SessionKey:
    if not lines or lines[0] != FORMAT_LINE:
        raise HangnetError(f"{path} line 1: not a hangnet labels file (expected {FORMAT_LINE!r})")
    values = {}
    for number, text in enumerate(lines[1 : 1 + len(KEY_FIELDS)], start=2):
        name, sep, value = text.removeprefix("# ").partition(": ")
        if not text.startswith("# ") or not sep or name not in KEY_FIELDS:
            raise HangnetError(f"{path} line {number}: expected '# <key>: <value>', got {text!r}")
        values[name] = value
    missing = [name for name in KEY_FIELDS if name not in values]
    if missing:
        raise HangnetError(f"{path}: header lacks {', '.join(missing)}")
    try:
        ints = {name: int(values[name]) for name in ("split_seed", "seed", "n")}
    except ValueError:
        raise HangnetError(f"{path}: header split_seed, seed and n must be integers") from None
    return SessionKey(values["dataset"], values["dataset_id"], values["split"], **ints)


def _parse_row(path: Path, number: int, fields: list[str]) -> Row:
    where = f"{path} line {number}"
    if len(fields) != len(COLUMNS):
        raise HangnetError(f"{where}: expected {len(COLUMNS)} fields, found {len(fields)}")
    position, index, answer, labeller, time, request = fields
    if not (position.isdigit() and index.isdigit()):
        raise HangnetError(f"{where}: position and index must be non-negative integers")
    if answer not in (*ANSWERS, WITHDRAWN):
        raise HangnetError(f"{where}: unknown answer {answer!r} (hang, floor or withdrawn)")
    if not REQUEST_ID.match(request):
        raise HangnetError(f"{where}: bad request id {request!r}")
    return Row(number, int(position), int(index), answer, labeller, time, request)


def _replay(path: Path, rows: list[Row], subset: np.ndarray | None, n: int) -> list[Row]:
    """The standing answers: each answer takes the next position, `withdrawn` pops the last."""
    standing: list[Row] = []
    for row in rows:
        where = f"{path} line {row.line}"
        if row.answer == WITHDRAWN:
            if not standing or row.position != len(standing) - 1:
                raise HangnetError(f"{where}: withdraws position {row.position}, not the last")
            if row.index != standing[-1].index:
                raise HangnetError(f"{where}: withdraws sample {row.index}, not the one answered")
            standing.pop()
            continue
        if row.position != len(standing):
            raise HangnetError(
                f"{where}: answers position {row.position}, expected {len(standing)}"
            )
        if row.position >= n:
            raise HangnetError(f"{where}: position {row.position} is beyond the session's n {n}")
        if subset is not None and row.index != int(subset[row.position]):
            raise HangnetError(
                f"{where}: sample {row.index} is not the session's sample at position "
                f"{row.position}: the file does not match this dataset's subset"
            )
        standing.append(row)
    return standing


def read_labels(path: str | Path, subset: np.ndarray | None = None) -> LabelsFile:
    """Parse and replay a labels file, naming the line of anything malformed."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise HangnetError(f"cannot read labels file {path}: {exc.strerror}") from None
    complete = data[: data.rfind(b"\n") + 1]
    try:
        text = complete.decode("utf-8")
    except UnicodeDecodeError:
        raise HangnetError(f"{path} is not a text file (not UTF-8)") from None
    lines = text.splitlines()
    key = _parse_header(path, lines)
    head = 1 + len(KEY_FIELDS)
    if len(lines) <= head or lines[head] != ",".join(COLUMNS):
        raise HangnetError(f"{path} line {head + 1}: expected the column row {','.join(COLUMNS)}")
    rows = []
    for number, text in enumerate(lines[head + 1 :], start=head + 2):
        try:
            fields = next(csv.reader([text]), [])  # one line, one row: the writer quotes no newline
        except csv.Error as exc:
            raise HangnetError(f"{path} line {number}: {exc}") from None
        rows.append(_parse_row(path, number, fields))
    answers = _replay(path, rows, subset, key.n)
    return LabelsFile(path, key, rows, answers, len(data) - len(complete))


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


def load_answers(dataset: Dataset, labels: str | Path) -> tuple[LabelsFile, np.ndarray, np.ndarray]:
    """The standing answers of a labels file on `dataset`: (file, indices, human floor 0/1)."""
    key = read_labels(labels).key
    why = key.mismatch(SessionKey.for_dataset(dataset, key.split, key.seed, key.n))
    if why:
        raise HangnetError(f"refusing labels file {labels}: {why}")
    subset = pick_subset(dataset, key.split, key.n, key.seed)
    parsed = read_labels(labels, subset)
    indices = np.array([row.index for row in parsed.answers], dtype=np.int64)
    human = np.array([row.answer == "floor" for row in parsed.answers], dtype=np.uint8)
    return parsed, indices, human
