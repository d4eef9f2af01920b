"""The report: files, and numbers that agree with a hand count from the model's own output."""

import json

import numpy as np
import pytest
from cli_helper import run_cli
from toy_dataset import write_toy_dataset

from hangnet.data.dataset import Dataset, split_indices
from hangnet.data.preprocess import preprocess_depth
from hangnet.errors import HangnetError
from hangnet.eval.metrics import calibration, classification_metrics
from hangnet.eval.report import evaluate
from hangnet.models.files import load_model
from hangnet.training.loop import train, train_sweep
from hangnet.training.recipes import TrainConfig

FAST = {"epochs": 2, "batch_size": 16, "lr": 1e-3}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    toy = write_toy_dataset(root / "toy.zarr", n=96, hw=(32, 32))
    train(toy, root / "cls", TrainConfig.for_task("classification", **FAST), threads=1,
          progress=False)  # fmt: skip
    train(toy, root / "multi", TrainConfig.for_task("multi", **FAST), threads=1, progress=False)
    train_sweep(toy, root / "sweep", [0, 50], TrainConfig.for_task("regression", **FAST),
                threads=1, progress=False)  # fmt: skip
    out = evaluate(toy, [root / "cls", root / "multi", root / "sweep"], root / "report")
    return toy, root, out


def test_report_files(report):
    _, _, out = report
    names = {p.name for p in out.iterdir()}
    assert {"report.md", "metrics.json", "fig6_confusion.png", "roc_pr.png", "reliability.png",
            "fig4_mse_vs_t.png", "fig5_axis_mse_vs_t.png"} <= names  # fmt: skip
    for name in names - {"report.md", "metrics.json"}:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_table_1_counts_match_a_hand_count(report):
    toy, root, out = report
    ds = Dataset(toy)
    test = split_indices(ds, "test")
    truth = ds["floor"][test]
    p = load_model(root / "cls").predict_mm(ds["depth_mm"][test])["p_floor"]
    pred = p > 0.5
    metrics = json.loads((out / "metrics.json").read_text())
    m = metrics["classifiers"]["HANGnet_classify (cls)"]
    for label, name in ((0, "hanged"), (1, "floor")):
        tp = np.sum((pred == label) & (truth == label))
        fp = np.sum((pred == label) & (truth != label))
        fn = np.sum((pred != label) & (truth == label))
        assert m["per_class"][name]["support"] == np.sum(truth == label)
        assert m["per_class"][name]["precision"] == pytest.approx(tp / (tp + fp) if tp + fp else 0)
        assert m["per_class"][name]["recall"] == pytest.approx(tp / (tp + fn) if tp + fn else 0)
    text = (out / "report.md").read_text()
    floor = m["per_class"]["floor"]
    assert (f"| floor | {floor['precision']:.2f} | {floor['recall']:.2f} | {floor['f1']:.2f} "
            f"| {floor['support']} | 0.78 | 0.88 | 0.83 | 2181 |") in text  # fmt: skip
    majority = metrics["baselines"]["majority class"]["per_class"]
    assert majority["floor"]["recall"] == 1.0 and majority["hanged"]["recall"] == 0.0
    assert "logistic regression on pin_xyz" in metrics["baselines"]
    assert load_model(root / "cls").meta["metrics"]["test"]["classification"] == m


def test_time_sweep_numbers(report):
    toy, root, out = report
    ds = Dataset(toy)
    test = split_indices(ds, "test")
    metrics = json.loads((out / "metrics.json").read_text())
    assert [r["t"] for r in metrics["time_sweep"]] == [0, 50]
    t50 = metrics["time_sweep"][1]
    com = load_model(root / "sweep" / "t50").predict_preprocessed(
        preprocess_depth(ds["depth_mm"][test]))["com"]  # fmt: skip
    sq = (com.astype(np.float64) - ds["com"][test, 50]) ** 2
    assert t50["test"]["mse"] == pytest.approx(sq.mean(), rel=1e-5)
    assert t50["test"]["mse_xyz"] == pytest.approx(sq.mean(0), rel=1e-5)
    meta = load_model(root / "sweep" / "t50").meta
    assert t50["val_mse"] == meta["history"][-1]["val_mse"]  # regression keeps the last epoch
    assert len(metrics["multi_trajectory"]["HANGnet_multi (multi)"]) == 51
    assert "| 50 |" in (out / "report.md").read_text()


def table(text: str, heading: str) -> dict[str, list[str]]:
    """The markdown table under `heading` (a whole line of report.md): its rows' cells
    by their first cell."""
    lines = text.splitlines()
    rows = {}
    for line in lines[lines.index(heading) + 1 :]:
        if line.startswith("#"):
            break
        if line.startswith("| "):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            rows[cells[0]] = cells[1:]
    return rows


def hand_table_1(truth: np.ndarray, pred: np.ndarray) -> dict[str, tuple]:
    """Precision, recall, F1 and support per class, counted with numpy."""
    rows = {}
    for label, name in ((0, "hanged"), (1, "floor")):
        tp = np.sum((pred == label) & (truth == label))
        fp = np.sum((pred == label) & (truth != label))
        fn = np.sum((pred != label) & (truth == label))
        precision = tp / (tp + fp) if tp + fp else 0.0
        recall = tp / (tp + fn) if tp + fn else 0.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        rows[name] = (precision, recall, f1, int(np.sum(truth == label)))
    return rows


def hand_roc_auc(truth: np.ndarray, p: np.ndarray) -> float:
    """The chance that a floor sample scores above a hanged one (ties count half)."""
    floor, hanged = p[truth == 1][:, None], p[truth == 0][None, :]
    return float(np.mean((floor > hanged) + 0.5 * (floor == hanged)))


def test_the_reports_tables_are_a_hand_count_of_the_predictions(report):
    """Table 1 and the ranking table as printed, for both networks' P(floor) and the
    majority-class baseline, against counts from the predictions and the labels; the
    report rounds to 2 (Table 1) and 3 decimals."""
    toy, root, out = report
    ds = Dataset(toy)
    test = split_indices(ds, "test")
    truth = ds["floor"][test].astype(np.int64)
    train_floor = ds["floor"][split_indices(ds, "train")]
    p_floor = {
        "HANGnet_classify (cls)": load_model(root / "cls").predict_mm(ds["depth_mm"][test]),
        "HANGnet_multi (multi)": load_model(root / "multi").predict_mm(ds["depth_mm"][test]),
    }
    p_floor = {name: pred["p_floor"].astype(np.float64) for name, pred in p_floor.items()}
    # The majority class of the train split, with certainty.
    p_floor["majority class"] = np.full(len(test), float(train_floor.mean() > 0.5))
    text = (out / "report.md").read_text()
    ranking = table(text, "## Beyond the paper: ranking and calibration")
    for name, p in p_floor.items():
        rows = table(text, f"### {name}")
        for cls, (precision, recall, f1, support) in hand_table_1(truth, p > 0.5).items():
            printed = rows[cls]
            assert float(printed[0]) == pytest.approx(precision, abs=0.005 + 1e-9), (name, cls)
            assert float(printed[1]) == pytest.approx(recall, abs=0.005 + 1e-9), (name, cls)
            assert float(printed[2]) == pytest.approx(f1, abs=0.005 + 1e-9), (name, cls)
            assert int(printed[3]) == support
        recalls = [np.mean((p > 0.5)[truth == c] == c) for c in (0, 1)]
        row = ranking[name if "HANGnet" in name else f"baseline: {name}"]
        assert float(row[0]) == pytest.approx(np.mean((p > 0.5) == truth), abs=5e-4 + 1e-9)
        assert float(row[1]) == pytest.approx(np.mean(recalls), abs=5e-4 + 1e-9)
        assert float(row[2]) == pytest.approx(hand_roc_auc(truth, p), abs=5e-4 + 1e-9)
        assert float(row[6]) == pytest.approx(np.mean((p - truth) ** 2), abs=5e-4 + 1e-6)


def test_the_reports_regression_tables_are_a_hand_count_of_the_predictions(report):
    """The time sweep's and the trajectory head's test MSE, and the head's RMS error in
    cm, as printed (5 and 2 decimals), against the models' predictions on the test split."""
    toy, root, out = report
    ds = Dataset(toy)
    test = split_indices(ds, "test")
    com = ds["com"][test].astype(np.float64)
    text = (out / "report.md").read_text()
    sweep = table(text, "## Regression: the time sweep (paper, Figs. 4 and 5)")
    assert set(sweep) == {"t", "0", "50"}  # the header row, then one row per model
    for t in (0, 50):
        model = load_model(root / "sweep" / f"t{t:02d}")
        sq = (model.predict_mm(ds["depth_mm"][test])["com"] - com[:, t]) ** 2
        printed = [float(c) for c in sweep[str(t)]]
        np.testing.assert_allclose(printed[2:], [sq.mean(), *sq.mean(0)], rtol=0, atol=5e-6)
        chosen = model.meta["history"][model.meta["selected_epoch"] - 1]
        np.testing.assert_allclose(printed[:2], [chosen["train_mse"], chosen["val_mse"]],
                                   rtol=0, atol=5e-6)  # fmt: skip
    trajectory = load_model(root / "multi").predict_mm(ds["depth_mm"][test])["trajectory"]
    sq = (trajectory - com) ** 2  # [N, 51, 3]
    head = table(text, "### HANGnet_multi (multi): trajectory head")
    rms = table(text, "### HANGnet_multi (multi): trajectory RMS error, cm")
    assert set(head) == {"t", "0", "50"} and set(rms) == {"t", *map(str, range(0, 51, 5))}
    for t in (0, 50):
        printed = [float(c) for c in head[str(t)]]
        np.testing.assert_allclose(printed, [sq[:, t].mean(), *sq[:, t].mean(0)], atol=5e-6)
    for t in range(0, 51, 5):
        printed = [float(c) for c in rms[str(t)][:3]]
        np.testing.assert_allclose(printed, 100 * np.sqrt(sq[:, t].mean(0)), rtol=0, atol=0.005)


def test_the_figures_have_their_size_and_show_their_data(report):
    """Each figure at 130 dpi, the confusion figure one 3.6-inch panel per classifier and
    baseline; and drawn: every series is in colour while axes and text are grey, so a
    figure whose data went missing has no coloured pixels."""
    from PIL import Image

    _, _, out = report
    inches = {"fig6_confusion.png": (3.6 * 4, 3.4),  # cls, multi, majority, logistic
              "roc_pr.png": (9, 4), "reliability.png": (5, 6), "fig4_mse_vs_t.png": (6, 4),
              "fig5_axis_mse_vs_t.png": (12, 3.8)}  # fmt: skip
    for name, (w, h) in inches.items():
        with Image.open(out / name) as image:
            assert image.size == (round(130 * w), round(130 * h)), name
            rgb = np.asarray(image.convert("RGB")).astype(np.int64)
        colours = len(np.unique(rgb @ [1 << 16, 1 << 8, 1]))
        coloured = np.mean(rgb.max(-1) - rgb.min(-1) > 60)
        assert colours > 100 and coloured > 0.003, (name, colours, coloured)
    # A confusion matrix with a class predicted every time (the majority baseline's
    # floor row): a cell at 100 %, the darkest blue of matplotlib's Blues.
    with Image.open(out / "fig6_confusion.png") as image:
        rgb = np.asarray(image.convert("RGB")).astype(np.int64)
    assert np.sum(np.abs(rgb - [8, 48, 107]).max(-1) <= 2) > 1000


def test_metrics_survive_a_class_with_no_support():
    m = classification_metrics(np.ones(6, np.uint8), np.linspace(0.2, 0.9, 6))
    assert m["per_class"]["hanged"] == {"precision": 0.0, "recall": 0.0, "f1": 0.0, "support": 0}
    assert m["roc_auc"] is None and m["pr_auc_hanged"] is None
    assert m["per_class"]["floor"]["recall"] == pytest.approx(3 / 6)  # 0.62, 0.76, 0.9


def test_ece_by_hand():
    floor = np.array([0, 1, 1, 1])
    p = np.array([0.05, 0.15, 0.95, 0.85])
    # bins [0,.1): p .05, rate 0; [.1,.2): .15 vs 1; [.8,.9): .85 vs 1; [.9,1]: .95 vs 1
    by_hand = (0.05 + 0.85 + 0.15 + 0.05) / 4
    assert calibration(floor, p)["ece"] == pytest.approx(by_hand)


def test_evaluate_refuses_a_folder_without_models(report, tmp_path):
    toy, _, _ = report
    with pytest.raises(HangnetError, match="neither a model directory"):
        evaluate(toy, [tmp_path], tmp_path / "r")


def test_evaluate_refuses_a_dataset_of_another_size(report, tmp_path):
    _, root, _ = report
    other = write_toy_dataset(tmp_path / "big.zarr", n=16, hw=(48, 48))
    with pytest.raises(HangnetError, match="model input 32x32, dataset images 48x48"):
        evaluate(other, [root / "cls"], tmp_path / "r")


def test_the_physics_ceiling_row_and_brier_scores_match_a_hand_count(report, tmp_path):
    """p_floor_sim as `hangnet resim` writes it; the ceiling is its majority vote."""
    import subprocess

    import zarr

    from hangnet.data.resim import ResimSpec, prepare
    from hangnet.data.writer import every_chunk_stored

    toy, root, _ = report
    copy = tmp_path / "toy.zarr"
    subprocess.run(["cp", "-r", str(toy), str(copy)], check=True)
    group = zarr.open_group(str(copy), mode="r+")
    prepare(group, ResimSpec(4, 1.0), copy)
    floor = group["floor"][:]
    rng = np.random.default_rng(0)
    # Four copies per sample: mostly the label, sometimes not, one sample all failed.
    p_sim = np.where(rng.random(len(floor)) < 0.8, floor, rng.integers(0, 5, len(floor)) / 4)
    p_sim = p_sim.astype(np.float32)
    test = split_indices(Dataset(copy), "test")
    p_sim[test[0]] = np.nan
    with every_chunk_stored():  # as the writer stores them (data/check.py)
        group["p_floor_sim"][:] = p_sim
        group["resim_ok"][:] = np.where(np.isnan(p_sim), 0, 4)
        group["resim_status"][:] = 1
    out = evaluate(copy, [root / "cls"], tmp_path / "report")
    metrics = json.loads((out / "metrics.json").read_text())
    ceiling = metrics["physics_ceiling"]
    truth, sim = floor[test[1:]], p_sim[test[1:]]
    pred = sim > 0.5
    for label, name in ((0, "hanged"), (1, "floor")):
        tp = np.sum((pred == label) & (truth == label))
        assert ceiling["per_class"][name]["precision"] == pytest.approx(tp / np.sum(pred == label))
        assert ceiling["per_class"][name]["recall"] == pytest.approx(tp / np.sum(truth == label))
    assert ceiling["left_out"] == 1 and ceiling["n"] == len(test) - 1
    assert ceiling["resim"] == {"k": 4, "sigma_mm": 1.0}
    p_model = load_model(root / "cls").predict_mm(Dataset(copy)["depth_mm"][test])["p_floor"]
    m = metrics["classifiers"]["HANGnet_classify (cls)"]
    assert m["brier"] == pytest.approx(np.mean((p_model - floor[test]) ** 2), rel=1e-5)
    assert m["brier_sim"] == pytest.approx(np.mean((p_model[1:] - sim) ** 2), rel=1e-5)
    wrong = (p_model[1:] > 0.5) != (truth == 1)
    mixed = (sim > 0) & (sim < 1)
    errors = metrics["mistakes"]
    assert errors["mistakes"] == wrong.sum() and errors["mixed"] == mixed.sum()
    assert errors["mistakes_on_mixed"] == (wrong & mixed).sum()
    assert (out / "mistakes.png").read_bytes()[:4] == b"\x89PNG"
    text = (out / "report.md").read_text()
    assert "## Physics ceiling" in text and "4 times with 1.0 mm" in text
    hanged = ceiling["per_class"]["hanged"]
    assert f"| hanged | {hanged['precision']:.2f} | {hanged['recall']:.2f} |" in text


def test_robustness_scores_every_model_on_every_condition(tmp_path, capsys):
    """Rows: models; columns: each dataset's test split through each sensor. A cell
    is the model's ROC-AUC and hanged F1 there (the clean one as `evaluate` gives
    it), n/a where the model cannot read the samples; bad names fail first."""
    from hangnet import api

    toy = write_toy_dataset(tmp_path / "toy.zarr", n=96, hw=(48, 48))
    other = write_toy_dataset(tmp_path / "wide.zarr", n=96, hw=(48, 64), seed=1)
    model = api.train(toy, "classification", tmp_path / "m", epochs=1, progress=False)
    state = api.train(toy, "state", tmp_path / "s", epochs=2, progress=False)
    code, stdout, err = run_cli(["robustness", model, state, "--test", toy, "--test", other,
                                 "--sensor", "ideal", "--sensor", "tof", "--out",
                                 tmp_path / "r"], capsys)  # fmt: skip
    assert code == 0, err
    summary = json.loads((tmp_path / "r" / "robustness.json").read_text())
    assert [c["sensor"] for c in summary["conditions"]] == ["ideal", "tof"] * 2
    image, pins = summary["models"]
    clean, noisy, wide, _ = summary["conditions"]
    report = api.evaluate(toy, [model], tmp_path / "e")
    expected = json.loads((report.parent / "metrics.json").read_text())["classifiers"]
    (auc,) = [m["roc_auc"] for m in expected.values()]
    assert clean["cells"][image]["roc_auc"] == pytest.approx(auc)
    assert noisy["cells"][image]["roc_auc"] != clean["cells"][image]["roc_auc"]
    assert noisy["cells"][pins] == clean["cells"][pins]  # the state model reads no image
    assert wide["cells"][image] is None and wide["cells"][pins] is not None
    table = (tmp_path / "r" / "robustness.md").read_text()
    assert "toy: towel, tof" in table and "n/a" in table
    code, _, err = run_cli(["robustness", model, "--test", toy, "--sensor", "kinect-v9"], capsys)
    assert code == 1 and "unknown sensor 'kinect-v9'" in err
    # Taken from the calibrated pose, the images are left as they are by --align-camera.
    code, _, err = run_cli(["robustness", model, "--test", toy, "--align-camera", "--out",
                            tmp_path / "a"], capsys)  # fmt: skip
    assert code == 0, err
    (aligned,) = json.loads((tmp_path / "a" / "robustness.json").read_text())["conditions"]
    assert aligned["aligned"] and aligned["label"].endswith(", aligned")
    assert aligned["cells"][image] == clean["cells"][image]
    report = api.evaluate(toy, [model], tmp_path / "ea", align_camera=True)
    assert "Each test image aligned from its camera's pose" in report.read_text()
    again = json.loads((report.parent / "metrics.json").read_text())["classifiers"]
    assert [m["roc_auc"] for m in again.values()] == [auc]
