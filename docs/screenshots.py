"""Redraw docs/label-page.png and docs/viewer.png from a dataset, in headless Chromium.

.venv/bin/python docs/screenshots.py DATASET   # a split dataset, e.g. demo/paper-256.zarr
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from playwright.sync_api import expect, sync_playwright

from hangnet.data.dataset import Dataset
from hangnet.label.labelling import LabelApp
from hangnet.label.server import Server
from hangnet.label.session import open_session
from hangnet.label.view import ViewApp

DOCS = Path(__file__).parent
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def label_page(browser, dataset: Path, labels: Path) -> None:
    ds, session = open_session(dataset, labels, 12, "test", 4, "docs")
    for position, answer in enumerate(["floor", "hang", "floor"]):  # a session under way
        session.answer(position, answer, f"docs{position}")
    server = Server(LabelApp(ds, session))
    server.start_in_thread()
    page = browser.new_page(viewport={"width": 1100, "height": 940})
    page.goto(server.url)
    expect(page.locator("#hang")).to_be_enabled()
    page.screenshot(path=DOCS / "label-page.png")
    page.close()
    server.close()
    session.close()


def viewer(browser, dataset: Path) -> None:
    server = Server(ViewApp(Dataset(dataset)))
    server.start_in_thread()
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(server.url + "&per_page=10")
    expect(page.locator(".card")).to_have_count(10)
    page.wait_for_function("[...document.images].every((image) => image.complete)")
    page.screenshot(path=DOCS / "viewer.png", full_page=True)
    page.close()
    server.close()


def main(dataset: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        label_page(browser, dataset, Path(tmp) / "labels.csv")
        viewer(browser, dataset)
        browser.close()
    print(f"wrote {DOCS / 'label-page.png'} and {DOCS / 'viewer.png'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
