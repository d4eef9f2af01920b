"""The labels file's format: an append-only CSV that survives kills, reloads and double clicks.

Layout (docs/labelling.md)::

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
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hangnet.data.dataset import Dataset, split_indices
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
