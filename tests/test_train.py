"""Training: it learns, it resumes to the same weights, it refuses what it should."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr
from cli_helper import run_cli
from safetensors.torch import load_file
from toy_dataset import write_toy_dataset

from hangnet.data.dataset import Dataset, split_indices
from hangnet.data.scene import empty_scene
from hangnet.errors import HangnetError
from hangnet.models.architectures import ARCHITECTURE_FOR_TASK, build
from hangnet.models.files import Model, load_model
from hangnet.models.nets import HANGnetMulti
from hangnet.training.checkpoint import CHECKPOINT
from hangnet.training.data import load_splits
from hangnet.training.loop import batch_gradient, fit, train
from hangnet.training.losses import balanced_class_weights
from hangnet.training.recipes import TrainConfig, native_bf16
from hangnet.training.runner import Runner
from hangnet.training.warm_start import start_at_mean_trajectory, start_from

FAST = {"epochs": 3, "batch_size": 16, "lr": 1e-3}


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return write_toy_dataset(tmp_path_factory.mktemp("toy") / "toy.zarr", n=64, hw=(32, 32))


def test_overfits_32_samples_to_near_zero_loss(toy, tmp_path):
    data = load_splits(toy, ("train",))
    few = data.splits["train"].subset(np.arange(32))
    assert 0 < few.floor.sum() < 32  # both classes among the 32
    data.splits = {"train": few, "val": few}
    cfg = TrainConfig.for_task("classification", epochs=15, batch_size=4, lr=1e-3, l2=0.0)
    fit(data, tmp_path / "m", cfg, progress=False)
    history = load_model(tmp_path / "m").meta["history"]
    assert history[0]["train_loss"] > 0.3
    assert history[-1]["val_loss"] < 0.01  # the same 32 samples, in eval mode
    assert history[-1]["val_accuracy"] == 1.0


@pytest.mark.parametrize("task", ["classification", "regression", "multi"])
def test_micro_batches_give_the_whole_batch_loss_and_gradient(toy, task):
    split = load_splits(toy, ("train",)).splits["train"]
    idx = np.arange(16)
    results = {}
    for piece in (16, 4, 3):  # 3: uneven pieces (5 x 3 + 1)
        cfg = TrainConfig.for_task(task, batch_size=16, micro_batch=piece, bf16=False)
        torch.manual_seed(0)
        run = Runner(build(ARCHITECTURE_FOR_TASK[task], (32, 32)), cfg, torch.device("cpu"))
        weights = balanced_class_weights(split.floor)
        loss, sq = batch_gradient(run, split, cfg, weights, idx, split.images.read(idx))
        results[piece] = loss, sq, [p.grad.clone() for p in run.net.parameters()]
    whole_loss, whole_sq, whole_grads = results[16]
    assert whole_loss > 0 and (whole_sq > 0) == (task == "regression")
    for piece in (4, 3):
        loss, sq, grads = results[piece]
        assert loss == pytest.approx(whole_loss, rel=1e-5)
        assert sq == pytest.approx(whole_sq, rel=1e-5)
        for g, whole in zip(grads, whole_grads):
            torch.testing.assert_close(g, whole, rtol=1e-4, atol=1e-7)


def test_model_directory_records_what_made_it(toy, tmp_path):
    cfg = TrainConfig.for_task("classification", **FAST)
    train(toy, tmp_path / "m", cfg, threads=1, progress=False)
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["architecture"] == "HANGnet_classify" and meta["task"] == "classification"
    assert meta["input_hw"] == [32, 32] and meta["parameters"] == 18704 + (128 + 1) * 300 + 301
    assert meta["training"]["l2"] == 0.001 and meta["training"]["lr"] == 1e-3
    assert meta["dataset"]["content_hash"] == load_splits(toy, ("val",)).content_hash
    assert meta["preprocessing"]["function"] == "hangnet.data.preprocess.preprocess_depth"
    assert len(meta["history"]) == 3 and 1 <= meta["selected_epoch"] <= 3
    best = min(meta["history"], key=lambda r: r["val_loss"])
    assert meta["selected_epoch"] == best["epoch"]  # best epoch on validation
    assert meta["metrics"]["val"]["val_loss"] == best["val_loss"]


def weights(path):
    return load_file(str(path / "model.safetensors"))


class Interrupt(Exception):
    pass


def test_a_killed_run_resumes_to_the_uninterrupted_weights(toy, tmp_path):
    cfg = TrainConfig.for_task("regression", time_step=30, **FAST)
    train(toy, tmp_path / "straight", cfg, threads=1, progress=False)

    def stop_after_first_epoch(record):
        if record["epoch"] == 1:
            raise Interrupt

    with pytest.raises(Interrupt):
        train(toy, tmp_path / "killed", cfg, threads=1, progress=False,
              on_epoch_end=stop_after_first_epoch)  # fmt: skip
    assert (tmp_path / "killed" / CHECKPOINT).exists()
    assert not (tmp_path / "killed" / "model.json").exists()
    seen = []
    train(toy, tmp_path / "killed", cfg, threads=1, progress=False, on_epoch_end=seen.append)
    assert [r["epoch"] for r in seen] == [2, 3]  # epoch 1 was not trained again
    a, b = weights(tmp_path / "straight"), weights(tmp_path / "killed")
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)

    other = replace(cfg, seed=1)
    train(toy, tmp_path / "seed1", other, threads=1, progress=False)
    assert not torch.equal(weights(tmp_path / "seed1")["head.0.weight"], a["head.0.weight"])

    with pytest.raises(HangnetError, match=r"train\.lr: 0\.001 on disk vs 0\.0005 requested"):
        train(toy, tmp_path / "killed", replace(cfg, lr=5e-4), threads=1, progress=False)


def test_multi_head_trains_both_heads(toy, tmp_path):
    cfg = TrainConfig.for_task("multi", **FAST)
    train(toy, tmp_path / "m", cfg, threads=1, progress=False)
    model = load_model(tmp_path / "m")
    out = model.predict_mm(np.full((2, 32, 32), 1500, np.uint16))
    assert out["trajectory"].shape == (2, 51, 3) and out["p_floor"].shape == (2,)
    assert len(model.meta["history"][-1]["val_mse_per_t"]) == 51

    data = load_splits(toy, ("train",))
    net = HANGnetMulti((32, 32))
    start_at_mean_trajectory(net, data.splits["train"])
    mean = data.splits["train"].com.mean(0)
    torch.testing.assert_close(net.trajectory_head.bias.view(51, 3), torch.from_numpy(mean))


@pytest.fixture(scope="module")
def toy512(tmp_path_factory):
    """More samples than `toy`, so that a model must generalise to beat the mean."""
    return write_toy_dataset(tmp_path_factory.mktemp("toy512") / "toy.zarr", n=512, hw=(32, 32))


def held_out(path):
    """Test-split images and trajectories, and the train split's mean trajectory, read
    straight from the dataset's arrays (not through the training code)."""
    ds = Dataset(path)
    train_idx, test_idx = split_indices(ds, "train"), split_indices(ds, "test")
    com = ds["com"][:].astype(np.float64)
    return ds["depth_mm"][test_idx], com[test_idx], com[train_idx].mean(0)


def test_regression_beats_the_mean_centre_of_mass_on_held_out_samples(toy512, tmp_path):
    """The CoM at t = 50 is a known function of the image (tests/toy_dataset.py): hanged
    (|y| < 0.15, which the patch's depth tells) at z = 0.95 on the bar, else on the floor
    below the pin. A model that learned nothing from the images would do no better than
    the training set's mean CoM."""
    cfg = TrainConfig.for_task("regression", time_step=50, epochs=4, batch_size=16, lr=2e-3)
    train(toy512, tmp_path / "m", cfg, threads=1, progress=False)
    images, com, mean = held_out(toy512)
    pred = load_model(tmp_path / "m").predict_mm(images)["com"]
    sq, sq_mean = (pred - com[:, 50]) ** 2, (mean[50] - com[:, 50]) ** 2
    # Measured 0.20-0.26 of the mean's MSE over five training seeds; Z, the paper's
    # axis, 0.05-0.10.
    assert sq.mean() < 0.6 * sq_mean.mean()
    assert sq[:, 2].mean() < 0.4 * sq_mean[:, 2].mean()


def test_multi_head_beats_the_mean_trajectory_on_held_out_samples(toy512, tmp_path):
    """The trajectory head starts at the training set's mean trajectory (its random
    weights add about 2 % to that MSE here); training must take it clearly below that
    on unseen samples."""
    cfg = TrainConfig.for_task("multi", epochs=6, batch_size=16, lr=2e-3)
    train(toy512, tmp_path / "m", cfg, threads=1, progress=False)
    images, com, mean = held_out(toy512)
    pred = load_model(tmp_path / "m").predict_mm(images)["trajectory"]
    sq, sq_mean = (pred - com) ** 2, (mean - com) ** 2
    # Measured 0.31-0.53 of the mean's MSE over six training seeds; Z 0.16-0.36.
    assert sq.mean() < 0.75 * sq_mean.mean()
    assert sq[..., 2].mean() < 0.6 * sq_mean[..., 2].mean()


def test_refuses_datasets_without_split_or_of_another_format(tmp_path):
    plain = write_toy_dataset(tmp_path / "plain.zarr", n=16, split=False)
    cfg = TrainConfig.for_task("classification", **FAST)
    with pytest.raises(HangnetError, match="has no split: run `hangnet split"):
        train(plain, tmp_path / "m", cfg, progress=False)
    zarr.open_group(str(plain), mode="r+").attrs["hangnet_format"] = 99
    with pytest.raises(HangnetError, match="hangnet format 99"):
        train(plain, tmp_path / "m", cfg, progress=False)


def test_refuses_bad_settings(toy, tmp_path):
    with pytest.raises(HangnetError, match="--time-step must lie in 0..50"):
        TrainConfig.for_task("regression", time_step=51)
    with pytest.raises(HangnetError, match="unknown task"):
        TrainConfig.for_task("segmentation")


def test_cuda_trains_on_the_gpu_where_there_is_one_and_is_refused_where_there_is_none(
    toy, tmp_path, monkeypatch
):
    cfg = TrainConfig.for_task("classification", **{**FAST, "epochs": 1})
    if torch.cuda.is_available():
        # The run must really use the GPU, and its model must load and predict on the CPU.
        torch.cuda.reset_peak_memory_stats()
        train(toy, tmp_path / "gpu", cfg, device="cuda", threads=1, progress=False)
        assert torch.cuda.max_memory_allocated() > 0
        model = load_model(tmp_path / "gpu")
        assert model.meta["training"]["device"] == "cuda"
        assert all(w.dtype == torch.float32 for w in weights(tmp_path / "gpu").values())
        assert np.isfinite(model.predict_mm(np.full((2, 32, 32), 1500, np.uint16))["p_floor"]).all()
        # The same refusal as on a machine without CUDA: hide the device from torch.
        monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(HangnetError, match="--device cuda: no CUDA device") as err:
        train(toy, tmp_path / "m", cfg, device="cuda", threads=1, progress=False)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "m").exists()  # refused before anything is written


def test_cli_train_errors_are_one_line(tmp_path, capsys):
    plain = write_toy_dataset(tmp_path / "plain.zarr", n=16, split=False)
    args = ["train", plain, "--task", "classification", "--epochs", "1", "--out", tmp_path / "m"]
    code, _, err = run_cli(args, capsys)
    assert (
        code == 1
        and err == f"hangnet: error: {plain} has no split: run `hangnet split {plain}` first\n"
    )
    code, out, _ = run_cli(["split", plain], capsys)
    assert code == 0 and "train" in out
    code, out, err = run_cli(args + ["--threads", "1"], capsys)
    assert code == 0, err
    assert "HANGnet_classify at 32x32: 57,705 parameters" in out
    code, _, err = run_cli(args + ["--seed", "3"], capsys)
    assert code == 1 and "train.seed: 0 on disk vs 3 requested" in err and err.count("\n") == 1


def test_fp32_nchw_and_bf16_variants_train_to_the_defaults_weights(toy, tmp_path):
    """Same seed, same data, three epochs of regression (whose outputs move far from
    their start, unlike one epoch of the classifier's). Layout and precision change how
    the numbers are computed, never which model comes out."""
    assert TrainConfig.for_task("regression").bf16 is None  # default: where native
    ds = Dataset(toy)
    images = ds["depth_mm"][split_indices(ds, "test")]
    variants = {
        "default": {},
        "fp32": {"bf16": False},
        "nchw": {"bf16": False, "channels_last": False},
        "bf16": {"bf16": True},
    }
    runs = {}
    for name, update in variants.items():
        cfg = TrainConfig.for_task("regression", time_step=50, **FAST, **update)
        train(toy, tmp_path / name, cfg, threads=1, progress=False)
        model = load_model(tmp_path / name)
        assert model.meta["training"] | update == model.meta["training"]
        assert all(w.dtype == torch.float32 for w in weights(tmp_path / name).values())
        runs[name] = model, weights(tmp_path / name), model.predict_mm(images)["com"]

    # The default is bf16 exactly where the processor does bfloat16 itself (on this
    # 2-core AMD machine it does not): then it is that explicit run, to the bit.
    native = native_bf16("cpu")
    assert runs["default"][0].meta["training"]["bf16_used"] is native
    twin = runs["bf16" if native else "fp32"][1]
    for key, value in runs["default"][1].items():
        torch.testing.assert_close(value, twin[key], rtol=0, atol=0)

    # Channels-first is the same float32 arithmetic summed in another order: rounding
    # differences of ~1e-7 relative, far below one Adam step (lr = 1e-3 per weight).
    for key, value in runs["nchw"][1].items():
        torch.testing.assert_close(value, runs["fp32"][1][key], rtol=0, atol=1e-4)
    np.testing.assert_allclose(runs["nchw"][2], runs["fp32"][2], rtol=0, atol=1e-5)

    # bf16 autocast rounds activations to 8 significant bits (2^-9 = 0.2 % relative),
    # so its predictions move, but by a small part of what training moved them from
    # the initial weights' (seeded as `fit` seeds them). Another seed moves them ~10 %.
    torch.manual_seed(0)
    start = Model(build("HANGnet", (32, 32)), runs["fp32"][0].meta, tmp_path).predict_mm(images)
    trained = np.abs(runs["fp32"][2] - start["com"]).max()
    moved = np.abs(runs["bf16"][2] - runs["fp32"][2]).max()
    assert trained > 0.1 and 0 < moved < 0.02 * trained
    assert runs["bf16"][0].meta["training"]["bf16_used"] is True


def test_a_sigkilled_cli_run_resumes_to_the_uninterrupted_weights(toy, tmp_path):
    cfg = TrainConfig.for_task("classification", **{**FAST, "epochs": 12})
    train(toy, tmp_path / "straight", cfg, threads=1, progress=False)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "hangnet.cli", "train", str(toy), "--task", "classification",
           "--epochs", "12", "--batch-size", "16", "--lr", "0.001", "--threads", "1",
           "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.time() + 120
    while time.time() < deadline and not (out / CHECKPOINT).exists() and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # as hard as a kill gets, wherever it lands
    proc.wait()
    assert not (out / "model.json").exists(), "the run finished before the kill"
    done = torch.load(out / CHECKPOINT, weights_only=False)["history"]
    assert 1 <= len(done) < 12
    train(toy, out, cfg, threads=1, progress=False)
    a, b = weights(tmp_path / "straight"), weights(out)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a background job's shell ignores it


@pytest.mark.parametrize("when", ["at 0.5 s", "after the first epoch"])
def test_ctrl_c_then_the_same_command_gives_the_uninterrupted_weights(toy, tmp_path, when):
    cfg = TrainConfig.for_task("classification", **{**FAST, "epochs": 6})
    train(toy, tmp_path / "straight", cfg, threads=1, progress=False)
    out = tmp_path / "interrupted"
    cmd = [str(Path(sys.executable).with_name("hangnet")), "train", str(toy), "--task",
           "classification", "--epochs", "6", "--batch-size", "16", "--lr", "0.001",
           "--threads", "1", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_sigint)  # fmt: skip
    if when == "at 0.5 s":
        time.sleep(0.5)
    else:
        deadline = time.time() + 120
        while time.time() < deadline and not (out / CHECKPOINT).exists() and proc.poll() is None:
            time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate()
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "hangnet: interrupted" in err, err
    assert not (out / "model.json").exists(), "the run finished before the interrupt"
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    if (out / CHECKPOINT).exists() and when != "at 0.5 s":
        assert "resuming" in again.stderr
    a, b = weights(tmp_path / "straight"), weights(out)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_the_res_recipe_trains_hangres_with_mirrored_images(toy, tmp_path):
    """HANGres on the toy data: the mirror is on (the paper scene and camera are
    symmetric), and evaluation averages each image with its flip."""
    cfg = TrainConfig.for_task(
        "multi", "res", epochs=2, batch_size=16, micro_batch=16, crop=24, downsample=1
    )  # the recipe's 128 does not fit 32 x 32 images
    assert cfg.architecture == "HANGres" and cfg.class_weights == "none"
    train(toy, tmp_path / "res", cfg, threads=1, progress=False)
    model = load_model(tmp_path / "res")
    assert model.meta["architecture_params"]["mirror"] is True
    assert model.meta["training"]["optimizer"] == "adamw"
    images = np.random.default_rng(0).integers(500, 2000, (3, 32, 32)).astype(np.uint16)
    out = model.predict_mm(images)
    assert out["trajectory"].shape == (3, 51, 3) and out["p_floor"].shape == (3,)
    # The flip of an image is the mirror trial: the same P(floor), Y negated.
    flipped = model.predict_mm(images[..., ::-1].copy())
    np.testing.assert_allclose(flipped["p_floor"], out["p_floor"], rtol=1e-5)
    np.testing.assert_allclose(flipped["trajectory"][..., 1], -out["trajectory"][..., 1],
                               atol=1e-5)  # fmt: skip


def test_init_fine_tunes_a_model_and_restarts_a_trajectory_head_on_a_new_base(toy, tmp_path):
    """`--init`: every weight comes from the source model; from a model without an
    anchor into one with it, the trajectory head restarts at its least-squares
    fit on the features, since its outputs now mean offsets from the visible
    centroid. A least-squares fit is no worse than the mean on its own samples."""
    cfg = TrainConfig.for_task("multi", "res", epochs=1, batch_size=16, micro_batch=16,
                               crop=24, downsample=1, anchor=False)  # fmt: skip
    train(toy, tmp_path / "plain", cfg, threads=1, progress=False)
    source = load_model(tmp_path / "plain").net.state_dict()
    data = load_splits(toy, ("train",))
    anchored = replace(cfg, anchor=True, init=str(tmp_path / "plain"))
    net = build("HANGres", data.input_hw, **anchored.architecture_params(True, data.camera))
    net.set_scene(empty_scene(data.dataset))  # as `fit` does; the source has the same scene
    start_from(net, anchored.init, data.splits["train"])
    ours = net.state_dict()
    for key, value in source.items():
        if not key.startswith("trajectory_head"):
            torch.testing.assert_close(ours[key], value, rtol=0, atol=0)
    split = data.splits["train"]
    net.eval()
    with torch.no_grad():
        images = torch.from_numpy(split.images.read(np.arange(len(split))))[:, None]
        z, base = net.features(images)
        fitted = net.heads(z, base)["trajectory"]
        offset = (torch.from_numpy(split.com) - base[:, None]).mean(0)
    com = torch.from_numpy(split.com)
    assert ((fitted - com) ** 2).mean() <= ((base[:, None] + offset - com) ** 2).mean()
    train(toy, tmp_path / "tuned", anchored, threads=1, progress=False)
    meta = load_model(tmp_path / "tuned").meta
    assert meta["training"]["init"] == str(tmp_path / "plain")
    assert meta["architecture_params"]["anchor"] is True
    with pytest.raises(HangnetError, match="does not fit this network"):
        train(toy, tmp_path / "wide", replace(anchored, width=8), threads=1, progress=False)


def test_mirror_on_is_refused_where_the_camera_breaks_the_symmetry(tmp_path):
    from hangnet.config.scene import CameraConfig

    off_plane = CameraConfig(width=32, height=32, position=(1.5, 0.3, 1.2))
    oblique = write_toy_dataset(tmp_path / "oblique.zarr", n=32, hw=(32, 32), camera=off_plane)
    cfg = TrainConfig.for_task("multi", "res", epochs=1, batch_size=16, micro_batch=16,
                               mirror="on", crop=24, downsample=1)  # fmt: skip
    with pytest.raises(HangnetError, match="not mirror-symmetric"):
        train(oblique, tmp_path / "m", cfg, threads=1, progress=False)
    auto = replace(cfg, mirror="auto")
    train(oblique, tmp_path / "m", auto, threads=1, progress=False)
    assert load_model(tmp_path / "m").meta["architecture_params"]["mirror"] is False


def test_an_image_too_small_for_the_network_is_a_one_line_error(toy, tmp_path, capsys):
    args = ["train", toy, "--task", "multi", "--recipe", "res", "--out", tmp_path / "m"]
    code, _, err = run_cli(args, capsys)  # the recipe's crop of 128 in 32 x 32 images
    assert code == 1 and "a crop of 128 downsampled by 2 does not fit images of 32x32" in err
    assert err.count("\n") == 1 and not (tmp_path / "m").exists()


def test_soft_labels_train_on_the_re_drops_probability(tmp_path):
    data = write_toy_dataset(tmp_path / "soft.zarr", n=32, hw=(32, 32))
    group = zarr.open_group(str(data), mode="r+")
    p = np.where(group["floor"][:] == 1, 0.875, 0.125).astype(np.float32)
    group.create_array("p_floor_sim", data=p)
    group.create_array("resim_status", data=np.ones(32, np.uint8))
    cfg = TrainConfig.for_task("classification", epochs=1, batch_size=16, soft_labels=True)
    train(data, tmp_path / "m", cfg, threads=1, progress=False)
    meta = load_model(tmp_path / "m").meta
    assert meta["training"]["soft_labels"] is True and np.isfinite(meta["history"][0]["val_loss"])


def test_soft_labels_without_re_drops_are_a_one_line_error_and_write_nothing(toy, tmp_path,
                                                                             capsys):  # fmt: skip
    out = tmp_path / "soft"
    args = ["train", toy, "--task", "classification", "--soft-labels", "--out", out]
    code, _, err = run_cli(args, capsys)
    assert code == 1 and "--soft-labels needs: run `hangnet resim" in err
    assert err.count("\n") == 1 and not out.exists()


@pytest.mark.parametrize(
    "task, recipe, option, message",
    [
        ("state", "paper", {"init": "models/x"}, "--init fine-tunes an image model"),
        ("classification", "paper", {"anchor": True}, "--anchor is HANGres's"),
        ("multi", "res", {"release_weight": -1.0}, "--release-weight must be 0 or more"),
    ],
)
def test_fine_tuning_options_refuse_what_they_cannot_do(task, recipe, option, message):
    with pytest.raises(HangnetError, match=message):
        TrainConfig.for_task(task, recipe, **option)
