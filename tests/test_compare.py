"""Table 2: the metrics, the report on real labels, and (once models land) a real model."""

import re

import numpy as np
import pytest
from labelkit import hangnet, labelled_dataset
from PIL import Image

from hangnet.data.dataset import Dataset
from hangnet.errors import HangnetError
from hangnet.label.compare import (
    Comparison,
    class_metrics,
    human_comparison,
    write_report,
)
from hangnet.label.labels_file import pick_subset
from hangnet.label.session import open_session


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return labelled_dataset(tmp_path_factory.getbasetemp())


def test_class_metrics_match_hand_counts():
    # 3 hanged, 5 floor. Predictions: hanged right 2, wrong 1; floor right 4, wrong 1.
    truth = np.array([0, 0, 0, 1, 1, 1, 1, 1])
    guess = np.array([0, 0, 1, 1, 1, 1, 1, 0])
    m = class_metrics(truth, guess)
    assert m["Hanged"].precision == pytest.approx(2 / 3) and m["Hanged"].recall == 2 / 3
    assert m["Floor"].precision == pytest.approx(4 / 5) and m["Floor"].recall == 4 / 5
    assert m["Floor"].f1 == pytest.approx(0.8)
    assert (m["Hanged"].support, m["Floor"].support) == (3, 5)
    never_hanged = class_metrics(truth, np.ones(8, dtype=int))
    assert np.isnan(never_hanged["Hanged"].precision) and never_hanged["Hanged"].recall == 0


def label(dataset, path, answers, n, seed=3):
    """Answer the session's first positions through the real labels file."""
    _, session = open_session(dataset, path, n, "test", seed, "ada")
    for position, answer in enumerate(answers):
        session.answer(position, answer, f"r{position}")
    session.close()


def test_the_report_uses_the_answers_so_far_and_lists_disagreements(dataset, tmp_path):
    ds = Dataset(dataset)
    labels = tmp_path / "labels.csv"
    floor = ds["floor"]
    # A subset seed whose first five samples include a hanged one: without one the
    # hanged row would be empty and its checks would check nothing.
    hanged_first = (s for s in range(100) if not floor[pick_subset(ds, "test", 8, s)[:5]].all())
    seed = next(hanged_first, None)
    assert seed is not None, "no subset seed below 100 labels a hanged sample"
    label(dataset, labels, ["hang", "floor", "floor", "hang", "floor"], n=8, seed=seed)  # 5 of 8
    p_floor = np.where(floor == 1, 0.9, 0.1)  # a model that is right everywhere...
    cmp, parsed = human_comparison(ds, labels, lambda indices: p_floor[indices])
    assert len(cmp.indices) == 5
    np.testing.assert_array_equal(cmp.model, cmp.truth)
    np.testing.assert_array_equal(cmp.human, [0, 1, 1, 0, 1])
    np.testing.assert_array_equal(cmp.truth, floor[cmp.indices])
    expected_wrong = cmp.indices[cmp.human != cmp.truth]
    report = write_report(cmp, ds, parsed, "right-everywhere", tmp_path / "out")
    text = report.read_text()
    assert "5 of the session's 8" in text and "right-everywhere" in text
    for name in ("Hanged", "Floor"):
        human = class_metrics(cmp.truth, cmp.human)[name]
        row = next(line for line in text.splitlines() if line.startswith(f"| Human | {name}"))
        cells = [c.strip() for c in row.split("|")[3:7]]
        numbers = [human.precision, human.recall, human.f1]
        assert cells == [("–" if np.isnan(x) else f"{x:.2f}") for x in numbers] + [
            str(human.support)
        ]
    assert "| 0.80 | 0.90 | 0.85 | 146 |" in text  # the paper's model row beside ours
    # Fig. 6's two panels at 8.4 x 3.9 inches and 110 dpi. The model is right everywhere,
    # so its panel has cells at 100 %: the darkest blue of matplotlib's Blues.
    with Image.open(tmp_path / "out" / "confusion.png") as image:
        assert image.size == (924, 429)
        rgb = np.asarray(image.convert("RGB")).astype(np.int64)
    assert np.sum(np.abs(rgb - [8, 48, 107]).max(-1) <= 2) > 1000
    listed = [int(i) for i in re.findall(r"\]\(disagreements/(\d+)\.png\)", text)]
    assert sorted(listed) == sorted(expected_wrong.tolist())
    assert listed  # the answers above disagree with some labels: the loop checks images
    for index in listed:
        # The sample's own depth image, at its size: its nearest and its farthest pixels
        # in different colours where they are (a blank or constant image fails).
        depth = ds["depth_mm"][index]
        with Image.open(tmp_path / "out" / "disagreements" / f"{index}.png") as image:
            rgb = np.asarray(image.convert("RGB"))
        assert rgb.shape[:2] == depth.shape
        nearest = np.unravel_index(np.argmin(np.where(depth > 0, depth, 65535)), depth.shape)
        farthest = np.unravel_index(np.argmax(depth), depth.shape)
        assert tuple(rgb[nearest]) != tuple(rgb[farthest])


def test_compare_refuses_a_wrong_or_empty_labels_file_before_any_model(dataset, tmp_path):
    empty = tmp_path / "empty.csv"
    label(dataset, empty, [], n=4)
    with pytest.raises(HangnetError, match="no answers yet"):
        human_comparison(Dataset(dataset), empty, lambda indices: np.zeros(len(indices)))
    broken = tmp_path / "broken.csv"
    label(dataset, broken, ["hang"], n=4)
    with open(broken, "a") as handle:
        handle.write("5,1,hang,ada,t,r9\n")
    result = hangnet("compare", dataset, "--human", broken, "--model", tmp_path / "no-model",
                     "--out", tmp_path / "out")  # fmt: skip
    assert result.returncode == 1 and "line 10: answers position 5, expected 1" in result.stderr
    assert "Traceback" not in result.stderr


def test_comparison_checks_its_arrays_line_up():
    with pytest.raises(ValueError, match="differ in length"):
        Comparison(np.arange(3), np.zeros(3), np.zeros(3), np.zeros(2))
