"""The labelling page and the viewer, driven in real headless Chromium against the real server.

Needs Debian's `chromium` (/usr/bin/chromium; `make test` installs it) and the
pinned Playwright from requirements-dev.txt, which drives that browser. Under
`make test` (HANGNET_REQUIRE_BROWSER=1) a missing browser fails; elsewhere it skips.
"""

import os
from pathlib import Path

import numpy as np
import pytest
from labelkit import CHROMIUM, CHROMIUM_ARGS, CliServer, hangnet, labelled_dataset

from hangnet.data.dataset import Dataset
from hangnet.label.labels_file import WITHDRAWN, pick_subset, read_labels
from hangnet.label.server import Server
from hangnet.label.view import ViewApp

if os.environ.get("HANGNET_REQUIRE_BROWSER") == "1":  # make test: never skip silently
    import playwright.sync_api as sync_api

    if not Path(CHROMIUM).exists():
        pytest.fail(f"needs {CHROMIUM}: apt-get install chromium", pytrace=False)
else:
    sync_api = pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"needs {CHROMIUM} (apt-get install chromium)", allow_module_level=True)
expect = sync_api.expect


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return labelled_dataset(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


def ready(page, progress: str) -> None:
    """Wait until the page shows `progress` and takes answers again (next image loaded)."""
    expect(page.locator("#progress")).to_have_text(progress)
    if not page.locator("#finished").is_visible():
        expect(page.locator("#hang")).to_be_enabled()


def test_label_by_clicks_and_keys_undo_and_resume_after_sigkill(dataset, tmp_path, browser):
    labels = tmp_path / "labels.csv"
    args = ("label", dataset, "--n", 6, "--split", "test", "--seed", 2,
            "--labels", labels, "--name", "tester")  # fmt: skip
    subset = pick_subset(Dataset(dataset), "test", 6, seed=2)
    page = browser.new_page()
    server = CliServer(*args)
    try:
        page.goto(server.url)
        ready(page, "0 / 6")
        page.click("#hang")
        ready(page, "1 / 6")
        page.keyboard.press("f")
        ready(page, "2 / 6")
        page.keyboard.press("h")
        ready(page, "3 / 6")
        page.keyboard.press("u")  # withdraws the 'hang' at position 2
        ready(page, "2 / 6")
        page.dblclick("#floor")  # a double click is one answer
        ready(page, "3 / 6")
        body = page.inner_text("body")
        assert not any(f"#{i}" in body for i in subset)  # no index on the page

        server.kill()  # SIGKILL mid-session
        on_disk = read_labels(labels, subset)
        assert [r.answer for r in on_disk.answers] == ["hang", "floor", "floor"]
        assert [r.answer for r in on_disk.rows].count(WITHDRAWN) == 1
        page.keyboard.press("h")  # the server is gone: the page says so, nothing advances
        expect(page.locator("#message")).to_contain_text("Not saved")
        ready(page, "3 / 6")

        server = CliServer(*args)
        assert "3 of 6 answered" in "\n".join(server.lines)
        page.goto(server.url)
        ready(page, "3 / 6")  # resumes at the first unlabelled sample
        page.keyboard.press("h")
        ready(page, "4 / 6")
        page.click("#floor")
        ready(page, "5 / 6")
        page.reload()  # a reload neither loses nor repeats anything
        ready(page, "5 / 6")
        page.keyboard.press("f")
        ready(page, "6 / 6")
        expect(page.locator("#finished")).to_contain_text("All done")
        page.keyboard.press("Backspace")  # undo from the finish screen, then answer again
        ready(page, "5 / 6")
        page.keyboard.press("f")
        ready(page, "6 / 6")
    finally:
        server.kill()
        page.close()
    final = read_labels(labels, subset)
    assert [r.answer for r in final.answers] == ["hang", "floor", "floor", "hang", "floor", "floor"]
    assert [r.index for r in final.answers] == subset.tolist()
    assert [r.position for r in final.answers] == list(range(6))
    assert len(final.rows) == 10 and {r.labeller for r in final.rows} == {"tester"}


@pytest.mark.parametrize("command", ["label", "view"])
def test_the_page_without_the_token_is_refused(dataset, tmp_path, browser, command):
    args = ("--n", 2, "--labels", tmp_path / "l.csv") if command == "label" else ()
    server = CliServer(command, dataset, *args)
    page = browser.new_page()
    try:
        response = page.goto(server.base + "/")
        assert response.status == 403
        assert "forbidden" in page.inner_text("body")
        assert page.goto(server.base + "/?token=wrong" + server.token).status == 403
        assert page.goto(server.url).status == 200  # the printed URL works
    finally:
        server.kill()
        page.close()


def test_the_viewer_filters_pages_and_shows_predictions(dataset, browser):
    ds = Dataset(dataset)
    floor = ds["floor"]
    # Probabilities of our own making: right on every sample but the lowest index.
    p_floor = np.where(floor == 1, 0.8, 0.3)
    p_floor[0] = 1 - p_floor[0]
    server = Server(ViewApp(ds, lambda indices: p_floor[indices]))
    server.start_in_thread()
    page = browser.new_page()
    try:
        page.goto(server.url + "&per_page=5")
        cards = page.locator(".card")
        expect(cards).to_have_count(5)
        ok = np.flatnonzero(ds["status"] == 1)  # failed trials are not shown
        assert len(ok) < len(ds)  # the dataset has some, so this checks that too
        n_pages = -(-len(ok) // 5)
        expect(page.locator("#page")).to_have_text(f"1 / {n_pages}")
        expect(page.locator(".card .prediction.wrong")).to_have_count(1)  # sample 0
        expect(page.locator(".card img").first).to_have_js_property("complete", True)
        page.click("#next")
        expect(page.locator("#page")).to_have_text(f"2 / {n_pages}")
        expect(cards.first).to_have_attribute("data-index", str(ok[5]))
        page.select_option("#label", "floor")
        expect(page.locator("#count")).to_have_text(f"{int(floor.sum())} samples")
        expect(page.locator(".card .truth.hang")).to_have_count(0)
        page.select_option("#split", "test")
        test = np.flatnonzero((ds["split"] == 2) & (floor == 1))
        expect(page.locator("#count")).to_have_text(f"{len(test)} samples")
        first = page.locator(".card").first
        expect(first).to_have_attribute("data-index", str(test[0]))
        expect(first).to_contain_text(f"model P(floor) {p_floor[test[0]]:.2f}")
        expect(first.locator("svg polyline")).to_have_count(1)
    finally:
        page.close()
        server.close()


def test_table2_end_to_end_from_labels_entered_in_the_page(dataset, tmp_path, browser):
    """A model trained by the project against labels typed into the page.

    Runs once the models branch provides `hangnet.load_model` and `hangnet train`.
    """
    hangnet_pkg = pytest.importorskip("hangnet")
    if not hasattr(hangnet_pkg, "load_model"):
        pytest.skip("needs hangnet.load_model and hangnet train (the models branch)")
    model = tmp_path / "model"
    trained = hangnet("train", dataset, "--task", "classification", "--epochs", 1,
                      "--out", model, timeout=600)  # fmt: skip
    assert trained.returncode == 0, trained.stderr
    labels = tmp_path / "labels.csv"
    server = CliServer("label", dataset, "--n", 5, "--labels", labels, "--name", "browser")
    page = browser.new_page()
    try:
        page.goto(server.url)
        for k, key in enumerate("fhff"):  # 4 of the 5: compare says how many it used
            ready(page, f"{k} / 5")
            page.keyboard.press(key)
        ready(page, "4 / 5")
    finally:
        server.kill()
        page.close()
    out = tmp_path / "report"
    result = hangnet("compare", dataset, "--human", labels, "--model", model, "--out", out)
    assert result.returncode == 0, result.stderr
    text = (out / "report.md").read_text()
    assert "4 of the session's 5" in text and "| Human | Floor |" in text
    assert (out / "confusion.png").exists()
    print(text)  # the Table 2 for the resolution note (pytest -s shows it)
