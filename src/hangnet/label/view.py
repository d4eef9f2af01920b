"""The dataset viewer: a page of samples with their labels and CoM heights over time.

Filters (split, label) and paging run on the server over the dataset's small
per-sample arrays; a page fetches only its own depth images. With a model,
P(floor) is computed for the samples of each page as it is shown, and kept.
"""

from __future__ import annotations

import re
import threading
from functools import lru_cache

import numpy as np

from hangnet.data.dataset import Dataset
from hangnet.data.layout import NO_SPLIT, SPLIT_NAMES
from hangnet.label.images import colorbar_png, depth_png
from hangnet.label.model import FloorProbability
from hangnet.label.server import App, HttpError, Request, Response, int_arg
from hangnet.sim.records import STATUS_OK

DEPTH_PATH = re.compile(r"^/api/depth/(\d+)\.png$")
SPLIT_OF_CODE = {code: name for name, code in SPLIT_NAMES.items()} | {NO_SPLIT: "none"}
LABELS = {"hang": 0, "floor": 1}
PER_PAGE = 24


class ViewApp(App):
    page = "view.html"

    def __init__(self, dataset: Dataset, predict: FloorProbability | None = None):
        self.dataset = dataset
        self.predict = predict
        self.status = dataset.status
        self.ok = np.flatnonzero(self.status == STATUS_OK)
        self.floor = dataset["floor"]
        self.split = dataset["split"] if "split" in dataset.group else None
        self.com_z = dataset["com"][:, :, 2]
        self._p_floor: dict[int, float] = {}
        self._lock = threading.Lock()
        self.image = lru_cache(maxsize=256)(self._render)

    def api(self, request: Request) -> Response:
        if request.method != "GET":
            raise HttpError(405, "the viewer only reads")
        if request.path == "/api/meta":
            return Response.json(self.meta())
        if request.path == "/api/samples":
            return Response.json(self.samples(request.query))
        if request.path == "/api/colorbar.png":
            return Response.png(colorbar_png())
        found = DEPTH_PATH.match(request.path)
        if found:
            return Response.png(self.image(int(found.group(1))))
        raise HttpError(404, f"no such page {request.path}")

    def meta(self) -> dict:
        attrs = self.dataset.attrs
        return {
            "dataset": self.dataset.path.name,
            "ok": len(self.ok),
            "has_split": self.split is not None,
            "has_model": self.predict is not None,
            "frame_dt_s": attrs["frame_dt_s"],
            "floor_threshold_m": attrs["floor_threshold_m"],
        }

    def select(self, split: str, label: str) -> np.ndarray:
        """Finished samples in one split ('all' or a name) with one label ('all' or a name)."""
        chosen = self.ok
        if split != "all":
            if self.split is None:
                raise HttpError(400, "this dataset has no split: run hangnet split first")
            if split not in SPLIT_NAMES:
                raise HttpError(400, f"split must be all, {', '.join(SPLIT_NAMES)}")
            chosen = chosen[self.split[chosen] == SPLIT_NAMES[split]]
        if label != "all":
            if label not in LABELS:
                raise HttpError(400, "label must be all, hang or floor")
            chosen = chosen[self.floor[chosen] == LABELS[label]]
        return chosen

    def samples(self, query: dict[str, str]) -> dict:
        chosen = self.select(query.get("split", "all"), query.get("label", "all"))
        per_page = min(max(int_arg(query.get("per_page", PER_PAGE), "per_page"), 1), 200)
        pages = max(1, -(-len(chosen) // per_page))
        page = min(max(int_arg(query.get("page", 1), "page"), 1), pages)
        shown = chosen[(page - 1) * per_page : page * per_page]
        p_floor = self.floor_probabilities(shown)
        return {
            "total": len(chosen),
            "page": page,
            "pages": pages,
            "samples": [self.card(int(i), p_floor.get(int(i))) for i in shown],
        }

    def card(self, index: int, p_floor: float | None) -> dict:
        split = SPLIT_OF_CODE[int(self.split[index])] if self.split is not None else None
        return {
            "index": index,
            "floor": int(self.floor[index]),
            "split": split,
            "com_z": np.round(self.com_z[index].astype(float), 4).tolist(),
            "p_floor": p_floor,
        }

    def floor_probabilities(self, indices: np.ndarray) -> dict[int, float]:
        if self.predict is None:
            return {}
        with self._lock:  # one model call at a time; pages seen before are cached
            missing = np.array([i for i in indices if int(i) not in self._p_floor], dtype=np.int64)
            if len(missing):
                for i, p in zip(missing, self.predict(missing)):
                    self._p_floor[int(i)] = float(p)
            return {int(i): self._p_floor[int(i)] for i in indices}

    def _render(self, index: int) -> bytes:
        if not 0 <= index < len(self.dataset) or self.status[index] != STATUS_OK:
            raise HttpError(404, f"sample {index} is not a finished sample of this dataset")
        with self._lock:
            depth = self.dataset.group["depth_mm"][index]
        return depth_png(depth)


def run_viewer(dataset, model_dir, port: int, browser: bool, echo) -> None:
    """Serve the viewer of `dataset` until Ctrl-C, with the predictions of the model
    in `model_dir` (or none), on 127.0.0.1:`port` (0: a free one), opened in a
    browser if `browser`; `echo` prints its lines.

    >>> run_viewer("tiny.zarr", None, 0, True, print)  # doctest: +SKIP
    """
    from hangnet.label.server import Server

    ds = Dataset(dataset)
    predict = None
    if model_dir is not None:
        from hangnet.label.model import floor_probability

        predict = floor_probability(ds, model_dir)
    server = Server(ViewApp(ds, predict), port)
    echo(f"{dataset}: {len(ds)} samples")
    if server.run(echo, browser):
        echo("stopped")
