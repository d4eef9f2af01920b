"""CLI commands print what an independent count gives; a refusal is one line and writes nothing."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest
import yaml
import zarr
from cli_helper import run_cli
from conftest import tiny_config
from labelkit import CliServer, hangnet
from test_label import fetch
from toy_dataset import N_VERTICES, toy_batch, write_toy_dataset

import hangnet.eval.crosscheck as crosscheck_module
from hangnet.config import Config, config_from_dict, load_config
from hangnet.data.layout import dataset_attrs
from hangnet.data.writer import DatasetWriter
from hangnet.models.files import load_model
from hangnet.presets import preset
from hangnet.sim.camera import Camera
from hangnet.sim.records import STATUS_FAILED, STATUS_OK
from hangnet.training.loop import train, train_sweep
from hangnet.training.recipes import TrainConfig

N = 40
N_FAILED = 3  # toy_batch fails the last N_FAILED samples
TRAIN, VAL, TEST = 0, 1, 2  # split codes on disk (docs/dataset.md)
ONE_EPOCH = ["--epochs", "1", "--batch-size", "16", "--threads", "1", "--no-bf16"]


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    path = write_toy_dataset(tmp_path_factory.mktemp("cli") / "toy.zarr", n=N, n_failed=N_FAILED)
    # Label noise on two test samples (training never sees them): a classifier that learns
    # the image's rule gets them wrong, so its accuracy is not a trivial 1.000.
    group = zarr.open_group(str(path), mode="r+")
    floor = group["floor"][:]
    test = np.flatnonzero((group["status"][:] == STATUS_OK) & (group["split"][:] == TEST))
    floor[test[:2]] ^= 1
    group["floor"][:] = floor
    return path


@pytest.fixture(scope="module")
def arrays(toy):
    """The dataset's arrays read straight from Zarr, not through hangnet's Dataset."""
    group = zarr.open_group(str(toy), mode="r")
    return {k: group[k][:] for k in ("status", "floor", "split", "com", "depth_mm")}


@pytest.fixture(scope="module")
def models(toy, tmp_path_factory):
    """A classifier and a two-step regression sweep (one epoch): numbers to recompute."""
    root = tmp_path_factory.mktemp("cli-models")
    fast = {"epochs": 1, "batch_size": 16, "lr": 1e-3, "bf16": False}
    # Enough epochs for the classifier to predict both classes (one epoch: all "hanged").
    learns = fast | {"epochs": 7, "batch_size": 4, "l2": 0.0}
    train(toy, root / "cls", TrainConfig.for_task("classification", **learns), threads=1,
          progress=False)  # fmt: skip
    train_sweep(toy, root / "sweep", [0, 50], TrainConfig.for_task("regression", **fast),
                threads=1, progress=False)  # fmt: skip
    return root


def one_line_error(code, err, message):
    """The CLI's contract for a refusal: exit 1 and one line on stderr naming the problem."""
    assert code == 1, err
    assert err.count("\n") == 1 and err.startswith("hangnet: error: "), err
    assert message in err, err


# --- hangnet config -------------------------------------------------------------------


def test_config_prints_the_paper_config_and_an_edited_copy_loads(tmp_path, capsys):
    code, out, err = run_cli(["config"], capsys)
    assert code == 0, err
    data = yaml.safe_load(out)
    assert config_from_dict(data) == preset("paper")
    # The published code's setup, by hand: a 12 x 12 cloth, pins in its box, a flat start.
    assert data["garment"]["resolution"] == [12, 12] and data["protocol"]["start"] == "flat"
    assert data["sampling"]["pin_min"] == [-0.01, -0.4, 1.3]
    # What the command is for: copy the text, change a value, load it.
    mass = f"mass_kg: {data['garment']['mass_kg']!r}\n"
    assert out.count(mass) == 1
    edited = tmp_path / "mine.yaml"
    edited.write_text(out.replace(mass, "mass_kg: 0.2\n"))
    paper = preset("paper")
    heavier = paper.garment.model_copy(update={"mass_kg": 0.2})
    expected = paper.model_copy(update={"garment": heavier})
    assert load_config(edited) == expected != paper


def test_config_prints_paper_text_as_config_defaults(capsys):
    """paper-text is Config(): section 4.1.1, a 21 x 21 towel of 150 g, pins around (0, 0, 1.5)."""
    code, out, err = run_cli(["config", "--preset", "paper-text"], capsys)
    assert code == 0, err
    data = yaml.safe_load(out)
    assert config_from_dict(data) == Config()
    assert data["garment"]["resolution"] == [21, 21] and data["garment"]["mass_kg"] == 0.15
    assert data["sampling"]["pin_mean"] == [0.0, 0.0, 1.5]


@pytest.mark.parametrize("suffix", [".yaml", ".toml"])
def test_config_out_writes_a_file_that_loads_back(tmp_path, capsys, suffix):
    path = tmp_path / f"c{suffix}"
    code, out, err = run_cli(["config", "--out", path], capsys)
    assert code == 0 and out == f"wrote {path}\n", err
    assert load_config(path) == preset("paper")  # TOML has no null: engine.version must drop out


def test_config_refuses_an_unknown_preset_in_one_line(capsys):
    code, _, err = run_cli(["config", "--preset", "nope"], capsys)
    one_line_error(code, err, "unknown preset 'nope'")


def test_the_command_an_unknown_key_error_suggests_exists_and_shows_the_key(tmp_path, capsys):
    # It suggested `hangnet config --show`, an option the command never had (exit 2).
    bad = tmp_path / "bad.yaml"
    bad.write_text("garment:\n  widht_m: 0.5\n")
    code, _, err = run_cli(["generate", "--config", bad, "--n", 2, "--out", tmp_path / "x"], capsys)
    one_line_error(code, err, "garment.widht_m: unknown key")
    suggested = re.search(r"`hangnet ([^`]*)`", err).group(1).split()
    code, out, err = run_cli(suggested, capsys)
    assert code == 0, err
    assert "width_m:" in out
    assert not (tmp_path / "x").exists()


# --- hangnet info ---------------------------------------------------------------------


def test_info_counts_match_the_arrays(toy, arrays, capsys):
    code, out, err = run_cli(["info", toy], capsys)
    assert code == 0, err
    status, floor, split = arrays["status"], arrays["floor"], arrays["split"]
    ok = status == STATUS_OK
    assert ok.sum() == N - N_FAILED  # by construction of the toy dataset
    rate_ok = 1 - floor[ok].mean()
    # The test tells the rate of ok samples from the rate of all samples.
    assert f"{rate_ok:.1%}" != f"{1 - floor.mean():.1%}"
    assert f"samples   {N}  written {N}  ok {N - N_FAILED}  failed {N_FAILED}\n" in out
    assert f"hang rate {rate_ok:.1%} of ok samples" in out
    counts = [int(np.sum(split[ok] == code)) for code in (TRAIN, VAL, TEST)]
    assert sum(counts) == N - N_FAILED
    assert f"split     train {counts[0]}  val {counts[1]}  test {counts[2]}\n" in out
    failed = ", ".join(str(i) for i in range(N - N_FAILED, N))
    assert f"failures  {N_FAILED}: samples {failed}\n" in out


def test_info_on_a_half_written_dataset_counts_only_what_is_written(tmp_path, capsys):
    # A killed `generate` leaves shards behind; info is how a user sees how far it got.
    cfg = tiny_config()
    path = tmp_path / "half.zarr"
    attrs = dataset_attrs(cfg, Camera.from_config(cfg.camera).attrs())
    writer = DatasetWriter.open(path, cfg, 24, attrs, N_VERTICES)
    batch = toy_batch(24, (cfg.camera.height, cfg.camera.width), seed=1)
    batch.status[17] = STATUS_FAILED
    for start in (0, 16):  # chunks 0 and 2 of 3; chunk 1 was never written
        writer.write(start, batch.rows(start, start + 8))
    written = np.r_[0:8, 16:24]
    ok = written[written != 17]
    code, out, err = run_cli(["info", path], capsys)
    assert code == 0, err
    assert "samples   24  written 16  ok 15  failed 1\n" in out
    assert f"hang rate {1 - batch.floor[ok].mean():.1%} of ok samples" in out
    assert "failures  1: samples 17\n" in out
    assert not any(line.startswith("split") for line in out.splitlines())  # none yet


# --- hangnet show ---------------------------------------------------------------------


@pytest.mark.parametrize("n", [0, -3])
def test_show_with_no_images_is_a_one_line_error(toy, tmp_path, capsys, n):
    out = tmp_path / "grid.png"
    code, stdout, err = run_cli(["show", toy, "--n", n, "--out", out], capsys)
    assert code == 1
    assert err == f"hangnet: error: --n must be at least 1 (got {n})\n"
    assert not out.exists()


def test_reading_a_dataset_imports_neither_torch_nor_numba():
    """`hangnet info`, `show`, `split` and `view` start fast: they read records, not the solver."""
    code = (
        "import sys; import hangnet.cli, hangnet.data.dataset, hangnet.data.show, "
        "hangnet.label.view, hangnet.data.split; "
        "assert 'torch' not in sys.modules and 'numba' not in sys.modules, "
        "sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'numba'))[:5]"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


# --- hangnet evaluate -----------------------------------------------------------------


def test_evaluate_writes_a_report_whose_numbers_match_a_recount(toy, arrays, models, tmp_path,
                                                                capsys):  # fmt: skip
    out = tmp_path / "report"
    code, stdout, err = run_cli(["evaluate", toy, models / "cls", models / "sweep", "--out", out],
                                capsys)  # fmt: skip
    assert code == 0, err
    headline, wrote = stdout.splitlines()  # the classifier's line, then where the report is
    assert wrote == f"wrote {out / 'report.md'}"
    text = (out / "report.md").read_text()
    test = np.flatnonzero((arrays["status"] == STATUS_OK) & (arrays["split"] == TEST))
    truth = arrays["floor"][test]
    assert f"test split: {len(test)} samples, floor rate {truth.mean():.3f}." in text
    p_floor = load_model(models / "cls").predict_mm(arrays["depth_mm"][test])["p_floor"]
    pred = p_floor > 0.5
    assert 0 < pred.sum() < len(pred), "a one-class classifier cannot tell accuracies apart"
    accuracy = np.mean(pred == truth)
    assert re.search(rf"^\| HANGnet_classify \(cls\) \| {accuracy:.3f} \|", text, re.M)
    hanged = (~pred) & (truth == 0)
    f1 = 2 * hanged.sum() / ((~pred).sum() + (truth == 0).sum())
    assert headline.startswith("HANGnet_classify (cls)  ROC-AUC ")
    assert headline.endswith(f"hanged F1 {f1:.2f}")
    com = load_model(models / "sweep" / "t50").predict_mm(arrays["depth_mm"][test])["com"]
    mse = np.mean((com.astype(np.float64) - arrays["com"][test, 50]) ** 2)
    assert re.search(rf"^\| 50 \| [0-9.]+ \| [0-9.]+ \| {mse:.5f} \|", text, re.M)


# --- hangnet train --sweep / --all-steps -----------------------------------------------


def check_trained_on_its_step(model_dir, t, arrays):
    """model.json names step t, and its val MSE is the one against com[:, t] (not another t)."""
    model = load_model(model_dir)
    assert model.task == "regression" and model.time_step == t and model.meta["time_step"] == t
    val = np.flatnonzero((arrays["status"] == STATUS_OK) & (arrays["split"] == VAL))
    com = model.predict_mm(arrays["depth_mm"][val])["com"].astype(np.float64)
    mse = np.mean((com - arrays["com"][val, t]) ** 2)
    assert model.meta["history"][-1]["val_mse"] == pytest.approx(mse, rel=1e-4)


def test_train_sweep_writes_one_model_per_tenth_step(toy, arrays, tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["train", toy, "--task", "regression", "--sweep", "--out", out, *ONE_EPOCH]
    code, stdout, err = run_cli(args, capsys)
    assert code == 0, err
    names = ["t00", "t10", "t20", "t30", "t40", "t50"]  # t = 0, 10, .., 50, as --help says
    assert sorted(p.name for p in out.iterdir()) == names
    assert stdout.endswith(f"wrote 6 models under {out}\n")
    for name in names:
        check_trained_on_its_step(out / name, int(name[1:]), arrays)


def test_train_all_steps_writes_51_models_each_recording_its_step(toy, arrays, tmp_path, capsys):
    out = tmp_path / "all"
    args = ["train", toy, "--task", "regression", "--all-steps", "--out", out, *ONE_EPOCH,
            "--train-limit", "8"]  # fmt: skip
    code, stdout, err = run_cli(args, capsys)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == [f"t{t:02d}" for t in range(51)]
    assert stdout.endswith(f"wrote 51 models under {out}\n")
    for t in range(51):
        assert load_model(out / f"t{t:02d}").meta["time_step"] == t
    for t in (1, 37):  # steps only --all-steps has; the trajectory moves between them
        check_trained_on_its_step(out / f"t{t:02d}", t, arrays)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--task", "classification", "--sweep"], "--sweep and --all-steps apply to --task regr"),
        (["--task", "multi", "--all-steps"], "--sweep and --all-steps apply to --task regression"),
        (["--task", "regression", "--sweep", "--time-step", "10"], "give --time-step or --sweep"),
        (["--task", "regression", "--all-steps", "--time-step", "0"], "give --time-step or --sw"),
    ],
)
def test_train_refuses_sweeps_that_make_no_sense_and_writes_nothing(toy, tmp_path, capsys, args,
                                                                    message):  # fmt: skip
    out = tmp_path / "m"
    code, _, err = run_cli(["train", toy, *args, "--out", out, *ONE_EPOCH], capsys)
    one_line_error(code, err, message)
    assert not out.exists()


# --- hangnet generate refusals -------------------------------------------------------


@pytest.mark.parametrize(
    "args, message",
    [
        (["--preset", "paper", "--config", "CFG"], "give --preset or --config, not both"),
        (["--config", "CFG", "--engine", "bullet"], "unknown --engine 'bullet'"),
        (["--config", "CFG", "--seed", "-1"], "--seed must lie in 0..2**63-1 (got -1)"),
        # Config.with_seed does not validate: 2**63 crashed with a traceback in the worker,
        # after the dataset's directory was created.
        (["--config", "CFG", "--seed", str(2**63)], f"--seed must lie in 0..2**63-1 (got {2**63})"),
    ],
)
def test_generate_refuses_bad_options_in_one_line_and_writes_nothing(tmp_path, capsys, args,
                                                                     message):  # fmt: skip
    # The tiny config exists and is valid, so only the option named can be the problem
    # (and a refusal that lets the run through finishes in seconds, not minutes).
    tiny = tmp_path / "tiny.yaml"
    tiny_config().save(tiny)
    out = tmp_path / "x.zarr"
    args = [tiny if a == "CFG" else a for a in args]
    code, _, err = run_cli(["generate", *args, "--n", 2, "--out", out], capsys)
    one_line_error(code, err, message)
    assert not out.exists()


# --- hangnet crosscheck ---------------------------------------------------------------


def fake_engine(floor, status):
    """An engine's run of len(floor) trials with these outcomes (frames: the CoM, 2 vertices)."""
    batch = toy_batch(len(floor), (8, 8), seed=0)
    batch.floor = np.asarray(floor, np.uint8)
    batch.status = np.asarray(status, np.uint8)
    batch.frames = np.repeat(batch.com.transpose(1, 0, 2)[:, :, None], 2, axis=2)
    return batch


@pytest.fixture
def fake_engines(monkeypatch, tmp_path):
    """Crosscheck with both engines replaced by fixed outcomes: the CLI's numbers by hand.

    The engines themselves run for real in test_blender.py; here Blender is not needed.
    """
    runs = {}
    monkeypatch.setattr("hangnet.sim.blender.blender_version", lambda python=None: "5.0.1")
    monkeypatch.setattr(crosscheck_module, "run_engine", lambda cfg, name, *a: runs[name])
    tiny = tmp_path / "tiny.yaml"
    tiny_config().save(tiny)
    return runs, ["crosscheck", "--config", tiny, "--n", 4, "--out", tmp_path / "cc"]


def test_crosscheck_prints_agreement_and_hang_rates_counted_by_hand(fake_engines, tmp_path,
                                                                    capsys):  # fmt: skip
    runs, args = fake_engines
    runs["hangnet"] = fake_engine(floor=[0, 1, 1, 1], status=[1, 1, 1, 1])
    runs["blender"] = fake_engine(floor=[0, 0, 1, 1], status=[1, 1, 1, 2])
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    # Both finished trials 0-2; labels agree on 0 and 2: 2/3. Hang rates over each engine's
    # finished trials: hangnet 1 of 4, Blender 2 of 3.
    cc = tmp_path / "cc"
    assert out == (f"{cc}/report.md: label agreement 66.7% over 3 trials; "
                   "hangnet hang rate 25.0%  blender hang rate 66.7%\n")  # fmt: skip
    assert "3 finished in both" in (cc / "report.md").read_text()


def test_crosscheck_agreement_and_kappa_match_a_hand_count():
    """Ten trials; Blender fails the last. Over the 9 both finished, by hand:
    confusion [[2, 1], [2, 4]] (rows hangnet, columns Blender; hanged, floor),
    agreement 6/9. hangnet hangs 3 of the 9 and Blender 4, so chance agreement
    is (3/9)(4/9) + (6/9)(5/9) = 14/27 and kappa (6/9 - 14/27) / (1 - 14/27) =
    4/13. Hang rates count each engine's own finished trials: 3/10 and 4/9."""
    runs = {
        "hangnet": fake_engine(floor=[0, 0, 0, 1, 1, 1, 1, 1, 1, 1], status=[1] * 10),
        "blender": fake_engine(floor=[0, 0, 1, 0, 1, 1, 1, 1, 0, 0], status=[1] * 9 + [2]),
    }
    summary = crosscheck_module.compare(tiny_config(), runs)
    assert summary["both_ok"] == 9
    assert summary["confusion"] == [[2, 1], [2, 4]]
    assert summary["agreement"] == pytest.approx(6 / 9)
    assert summary["chance_agreement"] == pytest.approx(14 / 27)
    assert summary["kappa"] == pytest.approx(4 / 13)
    assert summary["engines"]["hangnet"]["hang_rate"] == pytest.approx(0.3)
    assert summary["engines"]["blender"]["hang_rate"] == pytest.approx(4 / 9)
    assert summary["engines"]["blender"]["failed"] == 1


def test_crosscheck_with_no_trial_finished_in_both_engines_still_reports(fake_engines, tmp_path,
                                                                         capsys):  # fmt: skip
    # A Blender that fails every trial crashed the plot of the CoM gap (a traceback, no
    # report.md, no trials.npz) after the whole run; the report should say what happened.
    runs, args = fake_engines
    runs["hangnet"] = fake_engine(floor=[0, 1, 1, 1], status=[1, 1, 1, 1])
    runs["blender"] = fake_engine(floor=[1, 1, 1, 1], status=[2, 2, 2, 2])
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    cc = tmp_path / "cc"
    assert out == (f"{cc}/report.md: label agreement - over 0 trials; "
                   "hangnet hang rate 25.0%  blender -\n")  # fmt: skip
    assert "0 finished in both" in (cc / "report.md").read_text()
    for name in ("com_gap.png", "offset.png", "trials.npz", "crosscheck.json"):
        assert (cc / name).stat().st_size > 0
    assert np.load(cc / "trials.npz")["blender_status"].tolist() == [2, 2, 2, 2]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--preset", "paper", "--config", "CFG"], "give --preset or --config, not both"),
        (["--config", "CFG", "--seed", "-1"], "--seed must lie in 0..2**63-1 (got -1)"),
        (["--config", "CFG", "--n", "0"], "--n must be positive (got 0)"),
        (["--config", "CFG", "--workers", "0"], "--workers must be positive (got 0)"),
        (["--config", "CFG"], "make install-blender"),  # a Python without bpy, below
    ],
)
def test_crosscheck_refuses_in_one_line_before_writing(tmp_path, capsys, monkeypatch, args,
                                                       message):  # fmt: skip
    import sys

    monkeypatch.setenv("HANGNET_BLENDER_PYTHON", sys.executable)  # hangnet's Python: no bpy
    tiny = tmp_path / "tiny.yaml"
    tiny_config().save(tiny)
    out = tmp_path / "cc"
    args = [tiny if a == "CFG" else a for a in args]
    code, _, err = run_cli(["crosscheck", *args, "--out", out], capsys)
    one_line_error(code, err, message)
    assert not out.exists()


# --- hangnet view --model --------------------------------------------------------------


def test_view_with_a_model_serves_its_predictions(toy, arrays, models):
    server = CliServer("view", toy, "--model", models / "cls")
    try:
        status, body = fetch(f"{server.base}/api/meta", token=server.token)
        assert status == 200 and json.loads(body)["has_model"] is True
        status, body = fetch(f"{server.base}/api/samples?per_page=200", token=server.token)
        assert status == 200
        page = json.loads(body)
    finally:
        server.kill()
    ok = np.flatnonzero(arrays["status"] == STATUS_OK)
    assert [s["index"] for s in page["samples"]] == ok.tolist()  # failed samples not shown
    expected = load_model(models / "cls").predict_mm(arrays["depth_mm"][ok])["p_floor"]
    shown = np.array([s["p_floor"] for s in page["samples"]])
    np.testing.assert_allclose(shown, expected, rtol=1e-5, atol=1e-6)
    assert [s["floor"] for s in page["samples"]] == arrays["floor"][ok].tolist()


@pytest.mark.parametrize("which, message", [
    ("sweep/t50", "is a regression model: it gives no P(floor)"),
    ("other-size", "takes 48x48 images"),
])  # fmt: skip
def test_view_refuses_a_model_without_p_floor_or_of_another_size(toy, models, tmp_path, which,
                                                                 message):  # fmt: skip
    model = models / which
    if which == "other-size":
        big = write_toy_dataset(tmp_path / "big.zarr", n=16, hw=(48, 48))
        model = tmp_path / which
        train(big, model, TrainConfig.for_task("classification", epochs=1), threads=1,
              progress=False)  # fmt: skip
    # A subprocess with a timeout: a refusal that let the server start would block forever.
    result = hangnet("view", toy, "--model", model, "--no-browser", timeout=60)
    one_line_error(result.returncode, result.stderr, message)
