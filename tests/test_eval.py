"""The report: files, and numbers that agree with a hand count from the model's own output."""

import json

import numpy as np
import pytest
from toy_dataset import write_toy_dataset

from hangnet.data.dataset import Dataset
from hangnet.data.preprocess import preprocess_depth
from hangnet.data.split import split_indices
from hangnet.errors import HangnetError
from hangnet.eval.metrics import calibration, classification_metrics
from hangnet.eval.report import evaluate
from hangnet.models.files import load_model
from hangnet.train.config import TrainConfig
from hangnet.train.trainer import train, train_sweep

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
    group["p_floor_sim"][:] = p_sim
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
