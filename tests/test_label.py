"""The labels file and the labelling server, without a browser: guarantees and bad input."""

import json
import shutil
import socket
import urllib.error
import urllib.request

import numpy as np
import pytest
from labelkit import hangnet, labelled_dataset

from hangnet.data.dataset import Dataset, split_indices
from hangnet.errors import HangnetError
from hangnet.label.labelling import LabelApp
from hangnet.label.labels_file import WITHDRAWN, pick_subset, read_labels
from hangnet.label.server import Server
from hangnet.label.session import open_session


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return labelled_dataset(tmp_path_factory.getbasetemp())


def test_the_subset_is_seeded_and_drawn_from_the_split(dataset):
    ds = Dataset(dataset)
    test = set(split_indices(ds, "test").tolist())
    first, again = pick_subset(ds, "test", 5, seed=7), pick_subset(ds, "test", 5, seed=7)
    np.testing.assert_array_equal(first, again)
    assert set(first.tolist()) <= test and len(set(first.tolist())) == 5
    others = [pick_subset(ds, "test", 5, seed=s).tolist() for s in range(8, 12)]
    assert any(o != first.tolist() for o in others)


def test_answers_undo_and_repeats_are_replayed_from_the_file(dataset, tmp_path):
    labels = tmp_path / "labels.csv"
    _, session = open_session(dataset, labels, 5, "test", 0, "ada")
    assert session.answer(0, "hang", "r1")["position"] == 1
    assert session.answer(0, "hang", "r1")["position"] == 1  # the same request again
    assert session.answer(0, "floor", "r2")["position"] == 1  # a stale page's answer
    session.answer(1, "floor", "r3")
    assert session.undo(1, "r4")["position"] == 1
    assert session.undo(1, "r4")["position"] == 1  # a repeated Undo withdraws once
    session.answer(1, "hang", "r5")
    session.close()
    parsed = read_labels(labels)
    assert [(r.position, r.answer) for r in parsed.rows] == [
        (0, "hang"),
        (1, "floor"),
        (1, WITHDRAWN),
        (1, "hang"),
    ]
    _, again = open_session(dataset, labels, 5, "test", 0, "ada")
    assert again.position == 2  # resumes at the first unanswered position
    assert again.answer(1, "floor", "r5")["position"] == 2  # an old request id stays spent
    again.close()


def test_an_interrupted_last_write_is_dropped_and_the_file_stays_valid(dataset, tmp_path):
    labels = tmp_path / "labels.csv"
    _, session = open_session(dataset, labels, 5, "test", 0, "ada")
    session.answer(0, "floor", "a")
    session.close()
    with open(labels, "a") as handle:
        handle.write("1,4,hang,ad")  # what a kill in the middle of a write leaves
    _, session = open_session(dataset, labels, 5, "test", 0, "ada")
    assert session.position == 1 and "unfinished last line" in session.notice
    session.answer(1, "hang", "b")
    session.close()
    assert [r.request for r in read_labels(labels).answers] == ["a", "b"]


def test_one_labels_file_serves_one_session_at_a_time(dataset, tmp_path):
    _, first = open_session(dataset, tmp_path / "l.csv", 3, "test", 0, "ada")
    with pytest.raises(HangnetError, match="in use by another hangnet label session"):
        open_session(dataset, tmp_path / "l.csv", 3, "test", 0, "bob")
    first.close()


@pytest.mark.parametrize(
    "args, message",
    [
        (("--seed", "1"), "made with --seed 0, not --seed 1"),
        (("--n", "4"), "made with --n 3, not --n 4"),
        (("--split", "train"), "made with --split test, not --split train"),
    ],
)
def test_a_labels_file_for_another_session_is_refused(dataset, tmp_path, args, message):
    labels = tmp_path / "l.csv"
    open_session(dataset, labels, 3, "test", 0, "ada")[1].close()
    wanted = {"--n": "3", "--split": "test", "--seed": "0"} | dict(zip(args[::2], args[1::2]))
    with pytest.raises(HangnetError, match=message):
        open_session(dataset, labels, int(wanted["--n"]), wanted["--split"],
                     int(wanted["--seed"]), "ada")  # fmt: skip


def test_a_labels_file_from_another_dataset_is_refused(dataset, tmp_path):
    labels = tmp_path / "l.csv"
    open_session(dataset, labels, 3, "test", 0, "ada")[1].close()
    text = labels.read_text().splitlines()
    text[2] = "# dataset_id: 0123456789abcdef"
    labels.write_text("\n".join(text) + "\n")
    with pytest.raises(HangnetError, match="belongs to another dataset.*0123456789abcdef"):
        open_session(dataset, labels, 3, "test", 0, "ada")


@pytest.mark.parametrize(
    "row, message",
    [
        ("0,1,hang,ada,t", "line 9: expected 6 fields, found 5"),
        ("0,x,hang,ada,t,r", "line 9: position and index must be non-negative integers"),
        ("0,1,maybe,ada,t,r", "line 9: unknown answer 'maybe'"),
        ("2,1,hang,ada,t,r", "line 9: answers position 2, expected 0"),
        ("0,999,hang,ada,t,r", "line 9: sample 999 is not the session's sample at position 0"),
        ("0,1,withdrawn,ada,t,r", "line 9: withdraws position 0, not the last"),
    ],
)
def test_a_malformed_labels_file_names_the_line(dataset, tmp_path, row, message):
    labels = tmp_path / "l.csv"
    open_session(dataset, labels, 3, "test", 0, "ada")[1].close()
    with open(labels, "a") as handle:
        handle.write(row + "\n")
    with pytest.raises(HangnetError, match=message):
        open_session(dataset, labels, 3, "test", 0, "ada")


def test_not_a_labels_file_names_line_one(dataset, tmp_path):
    labels = tmp_path / "l.csv"
    labels.write_text("index,answer\n1,hang\n")
    with pytest.raises(HangnetError, match="line 1: not a hangnet labels file"):
        open_session(dataset, labels, 3, "test", 0, "ada")


def test_bad_command_lines_get_one_line_errors(dataset, tmp_path):
    unsplit = tmp_path / "unsplit.zarr"
    shutil.copytree(dataset, unsplit)
    shutil.rmtree(unsplit / "split")
    labels = tmp_path / "l.csv"
    n_test = len(split_indices(Dataset(dataset), "test"))
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        cases = [
            ((tmp_path / "nope.zarr", "--labels", labels), "does not exist"),
            ((unsplit, "--labels", labels), f"has no split: run `hangnet split {unsplit}`"),
            ((dataset, "--labels", labels, "--n", n_test + 1), f"test split of {dataset}"),
            ((dataset, "--labels", labels, "--n", 2, "--port", port), f"port {port} is already"),
        ]
        for args, message in cases:
            result = hangnet("label", *args, "--no-browser")
            assert result.returncode == 1, result
            assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
            assert result.stderr.startswith("hangnet: error: ") and message in result.stderr
    assert not labels.exists()  # refused before the labels file was touched


@pytest.fixture
def served(dataset, tmp_path):
    ds, session = open_session(dataset, tmp_path / "l.csv", 3, "test", 0, "ada")
    server = Server(LabelApp(ds, session))
    server.start_in_thread()
    yield server, session
    server.close()
    session.close()


def fetch(url, body=None, token=None):
    """(status, parsed body) of one request; HTTP errors are answers too."""
    headers = {"X-Hangnet-Token": token} if token else {}
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(url, data=data, headers=headers)
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_the_server_refuses_requests_without_the_token(served):
    server, _ = served
    base = f"http://127.0.0.1:{server.port}"
    for path in ("/", "/api/state", "/api/image/0.png", "/static/label.js", "/api/state?token=x"):
        status, body = fetch(base + path)
        assert status == 403 and b"forbidden" in body, path
    assert fetch(base + "/api/answer", {"position": 0, "answer": "hang", "request": "a"})[0] == 403
    status, body = fetch(f"{base}/?token={server.token}")
    assert status == 200 and server.token.encode() in body


def test_the_server_answers_bad_requests_with_http_errors(served):
    server, session = served
    base, token = f"http://127.0.0.1:{server.port}", server.token
    assert fetch(f"{base}/api/image/3.png", token=token)[0] == 404  # n is 3: positions 0-2
    assert fetch(f"{base}/api/image/-1.png", token=token)[0] == 404
    status, png = fetch(f"{base}/api/image/2.png", token=token)
    assert status == 200 and png.startswith(b"\x89PNG")
    bad = [{"position": 0, "answer": "maybe", "request": "a"}, {"position": "x"},
           {"position": 0, "answer": "hang", "request": "no spaces"}]  # fmt: skip
    for body in bad:
        assert fetch(f"{base}/api/answer", body, token)[0] == 400, body
    assert fetch(f"{base}/api/nothing", token=token)[0] == 404
    status, body = fetch(f"{base}/api/state", token=token)
    state = json.loads(body)
    assert status == 200 and set(state) == {"position", "n", "done", "labeller"}  # no truth
    assert session.position == 0  # nothing bad was recorded
