"""The labelling page's API: one image at a time, answers kept by LabelSession.

The page learns the session's progress and nothing else: images are addressed
by their position in the session, never by dataset index, and no response
carries the ground truth or the pin.
"""

from __future__ import annotations

import re
import threading
from functools import lru_cache

from hangnet.data.dataset import Dataset
from hangnet.label.images import colorbar_png, depth_png
from hangnet.label.labels_file import ANSWERS
from hangnet.label.server import App, HttpError, Request, Response, int_arg
from hangnet.label.session import LabelSession, open_session

IMAGE_PATH = re.compile(r"^/api/image/(\d+)\.png$")


class LabelApp(App):
    page = "label.html"

    def __init__(self, dataset: Dataset, session: LabelSession):
        self.dataset = dataset
        self.session = session
        self._read_lock = threading.Lock()
        self.image = lru_cache(maxsize=64)(self._render)

    def api(self, request: Request) -> Response:
        if request.method == "GET" and request.path == "/api/state":
            return Response.json(self.state())
        if request.method == "GET" and request.path == "/api/colorbar.png":
            return Response.png(colorbar_png())
        found = IMAGE_PATH.match(request.path)
        if request.method == "GET" and found:
            return Response.png(self.image(int(found.group(1))))
        if request.method == "POST" and request.path in ("/api/answer", "/api/undo"):
            return Response.json(self.change(request.path, request.body or {}))
        raise HttpError(404, f"no such page {request.method} {request.path}")

    def state(self) -> dict:
        return {**self.session.state(), "labeller": self.session.labeller}

    def change(self, path: str, body: dict) -> dict:
        position = int_arg(body.get("position"), "position")
        request = str(body.get("request", ""))
        try:
            if path == "/api/undo":
                state = self.session.undo(position, request)
            else:
                answer = body.get("answer")
                if answer not in ANSWERS:
                    raise HttpError(400, "answer must be 'hang' or 'floor'")
                state = self.session.answer(position, answer, request)
        except ValueError as exc:
            raise HttpError(400, str(exc)) from None
        return {**state, "labeller": self.session.labeller}

    def _render(self, position: int) -> bytes:
        try:
            index = self.session.sample_at(position)
        except IndexError:
            raise HttpError(
                404, f"position {position} is outside this session (0 to {self.session.key.n - 1})"
            ) from None
        with self._read_lock:  # one zarr read at a time: threads share the store
            depth = self.dataset.group["depth_mm"][index]
        return depth_png(depth)


def run_labelling(
    dataset, labels, n: int, split: str, seed: int, labeller: str, port: int, browser: bool, echo
) -> None:
    """Serve the labelling page until Ctrl-C; every answer is already on disk by then.

    `n` samples of `split`, drawn and ordered by `seed`, labelled by `labeller`
    into the CSV `labels` (appended, so a rerun resumes); on 127.0.0.1:`port`
    (0: a free one), opened in a browser if `browser`; `echo` prints its lines.

    >>> run_labelling("tiny.zarr", "labels.csv", 20, "test", 0, "ann", 0, True,
    ...               print)  # doctest: +SKIP
    """
    from hangnet.label.server import Server

    server = Server(None, port)  # a busy port fails before the labels file is touched
    ds, session = open_session(dataset, labels, n, split, seed, labeller)
    server.mount(LabelApp(ds, session))
    if session.notice:
        echo(f"{labels}: {session.notice}")
    echo(f"{labels}: {session.position} of {n} answered; labelling as {session.labeller}")
    try:
        if server.run(echo, browser):
            echo(f"stopped: {session.position} of {n} answers saved in {labels}; rerun to resume")
    finally:
        session.close()
