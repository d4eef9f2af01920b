"""Every command refuses bad input the same way: one line on stderr that names the
problem, a non-zero exit, no traceback, and nothing written or changed.

The cases run through the real CLI (`hangnet.cli.main`, in-process), grouped
by command in CASES: a new command adds its rows there. Each row is
(command line, words the message must hold); "{name}" in a command line is
a path of the `world` below.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from cli_helper import run_cli
from conftest import tiny_config
from toy_dataset import write_toy_dataset

from hangnet.models.depth_input import write_png_mm
from hangnet.presets import PRESETS
from hangnet.training.loop import train
from hangnet.training.recipes import TrainConfig
from hangnet.training.state import train_state


def snapshot(root: Path) -> dict[str, str]:
    """Every file under `root` with its content's hash: what a refusal must leave alone."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    } | {str(p.relative_to(root)) + "/": "" for p in root.rglob("*") if p.is_dir()}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A split toy dataset, its image and state models, and files good and bad."""
    root = tmp_path_factory.mktemp("bad-input")
    toy = write_toy_dataset(root / "toy.zarr", n=40, n_failed=3)
    write_toy_dataset(root / "unsplit.zarr", n=16, n_failed=0, split=False)
    fast = {"epochs": 1, "batch_size": 16, "bf16": False}
    train(toy, root / "cls", TrainConfig.for_task("classification", **fast), threads=1,
          progress=False)  # fmt: skip
    train_state(toy, root / "state", TrainConfig.for_task("state", epochs=1), progress=False)
    (root / "cls" / "checkpoint.pt").unlink()  # a finished model, as a user keeps one
    depth = np.zeros((32, 32), np.uint16)
    depth[8:20, 10:22] = 1200
    write_png_mm(root / "good.png", depth)
    write_png_mm(root / "metres.png", depth // 1000)
    write_png_mm(root / "tenths.png", depth * 10)
    write_png_mm(root / "empty.png", depth * 0)
    write_png_mm(root / "wide.png", np.full((48, 64), 1200, np.uint16))
    from PIL import Image

    Image.new("RGB", (32, 32)).save(root / "rgb.png")
    np.save(root / "objects.npy", np.array([object()]), allow_pickle=True)
    (root / "notes.txt").write_text("not a depth image\n")
    (root / "broken.yaml").write_text("garment: [unclosed\n")
    (root / "unknown-key.yaml").write_text("garmnet: {}\n")
    (root / "unrelated").mkdir()
    (root / "folder.png").mkdir()
    (root / "unrelated" / "thesis.tex").write_text("\\chapter{}\n")
    (root / "config.yaml").write_text("# the user's own edits\n")
    (root / "model.onnx").write_bytes(b"an earlier export")
    for name, edit in (("format99", {"hangnet_model": 99}), ("edited", {"input_hw": [64, 64]})):
        shutil.copytree(root / "cls", root / name)
        meta = json.loads((root / name / "model.json").read_text())
        (root / name / "model.json").write_text(json.dumps(meta | edit))
    shutil.copytree(root / "cls", root / "torn")
    (root / "torn" / "model.safetensors").write_bytes(b"\x00" * 10)
    shutil.copytree(root / "cls", root / "mixed")
    shutil.copy(root / "state" / "model.safetensors", root / "mixed" / "model.safetensors")
    return root


# (command line, words the one-line message holds), by command.
CASES = {
    "generate": [
        ("generate --preset tiny --n 0 --out {tmp}/x.zarr", "--n must be positive"),
        ("generate --preset tiny --n -5 --out {tmp}/x.zarr", "--n must be positive"),
        ("generate --preset tiny --n 2 --workers 0 --out {tmp}/x.zarr", "--workers must be"),
        ("generate --preset tiny --n 2 --resim -1 --out {tmp}/x.zarr", "--resim must lie"),
        ("generate --preset papr --n 2 --out {tmp}/x.zarr", "unknown preset 'papr'"),
        ("generate --preset tiny --config {broken.yaml} --n 2 --out {tmp}/x.zarr", "not both"),
        ("generate --config {tmp}/none.yaml --n 2 --out {tmp}/x.zarr", "none.yaml"),
        ("generate --config {broken.yaml} --n 2 --out {tmp}/x.zarr", "broken.yaml"),
        ("generate --config {unknown-key.yaml} --n 2 --out {tmp}/x.zarr", "garmnet"),
        ("generate --preset tiny --n 2 --out {notes.txt}/x.zarr", "is a file, not a folder"),
        ("generate --preset tiny --n 2 --out /proc/hangnet.zarr", "not writable"),
        ("generate --preset tiny --n 2 --out {notes.txt}", "holds a file"),
        ("generate --preset tiny --n 2 --out {unrelated}", "holds a folder of 1 other files"),
        ("generate --preset tiny --n 2 --out {cls}", "holds a model"),
        ("generate --preset tiny --n 2 --out {toy.zarr}", "another config"),
        ("generate --preset tiny --n 2 --engine bullet --out {tmp}/x.zarr", "--engine"),
        ("generate --preset tiny --n 2 --device tpu --out {tmp}/x.zarr", "tpu"),
        ("generate --preset tiny --n 2 --executor dask --out {tmp}/x.zarr", "dask"),
        ("generate --preset tiny --n 2 --seed -1 --out {tmp}/x.zarr", "--seed must lie"),
    ],
    "resim": [
        ("resim {toy.zarr} --k 0", "--k must lie"),
        ("resim {toy.zarr} --split training", "training"),
        ("resim {tmp}/none.zarr", "does not exist"),
    ],
    "info": [
        ("info {tmp}/none.zarr", "does not exist"),
        ("info {notes.txt}", "not a hangnet dataset"),
        ("info {unrelated}", "not a hangnet dataset"),
        ("info {cls}", "not a hangnet dataset"),
    ],
    "check": [
        ("check {tmp}/none.zarr", "does not exist"),
        ("check {cls}", "not a hangnet dataset"),
    ],
    "show": [
        ("show {toy.zarr} --out {tmp}/grid.txt", "unknown image type .txt"),
        ("show {toy.zarr} --out {folder.png}", "is a folder"),
        ("show {toy.zarr} --n 0 --out {tmp}/g.png", "--n"),
        ("show {toy.zarr} --sensor kinect-v9 --out {tmp}/g.png", "kinect-v9"),
        ("show {tmp}/none.zarr --out {tmp}/g.png", "does not exist"),
    ],
    "split": [
        ("split {toy.zarr} --test 1.5", "split fractions must lie in [0, 1)"),
        ("split {tmp}/none.zarr", "does not exist"),
        ("split {cls}", "not a hangnet dataset"),
    ],
    "config": [
        ("config --preset papr", "unknown preset 'papr'"),
        ("config --out {tmp}/paper.json", "ending in .yaml or .toml"),
        ("config --out {config.yaml}", "exists"),
        ("config --out {notes.txt}/paper.yaml", "is a file, not a folder"),
    ],
    "train": [
        ("train {toy.zarr} --task colour --out {tmp}/m", "colour"),
        ("train {toy.zarr} --task classification --recipe fast --out {tmp}/m", "fast"),
        ("train {toy.zarr} --task classification --threads -1 --out {tmp}/m", "--threads"),
        ("train {toy.zarr} --task classification --epochs 0 --out {tmp}/m", "epochs"),
        ("train {toy.zarr} --task classification --out {state}", "holds a model"),
        ("train {toy.zarr} --task state --out {cls}", "holds a model"),
        ("train {toy.zarr} --task classification --out {toy.zarr}", "holds a dataset"),
        ("train {toy.zarr} --task classification --out {notes.txt}", "holds a file"),
        ("train {toy.zarr} --task classification --out {unrelated}", "other files"),
        ("train {tmp}/none.zarr --task classification --out {tmp}/m", "does not exist"),
        ("train {unsplit.zarr} --task classification --out {tmp}/m", "has no split"),
        ("train {toy.zarr} --task classification --sweep --out {tmp}/m", "regression only"),
        ("train {toy.zarr} --task classification --init {tmp}/no-model --out {tmp}/m", "no-model"),
    ],
    "evaluate": [
        ("evaluate {toy.zarr} {tmp}/no-model --out {tmp}/r", "no-model"),
        ("evaluate {tmp}/none.zarr {cls} --out {tmp}/r", "does not exist"),
        ("evaluate {toy.zarr} {cls} --out {toy.zarr}", "holds a dataset"),
        ("evaluate {toy.zarr} {cls} --out {notes.txt}", "holds a file"),
        ("evaluate {toy.zarr} {cls} --out {cls}", "holds a model"),
        ("evaluate {toy.zarr} {cls} --sensor kinect-v9 --out {tmp}/r", "kinect-v9"),
    ],
    "robustness": [
        ("robustness {cls} --test {toy.zarr} --sensor kinect-v9 --out {tmp}/r", "kinect-v9"),
        ("robustness {cls} --test {toy.zarr} --out {state}", "holds a model"),
        ("robustness {cls} --test {tmp}/none.zarr --out {tmp}/r", "does not exist"),
    ],
    "predict": [
        ("predict {state} {good.png}", "is a state model"),
        ("predict {cls} {tmp}/none.png", "no such file"),
        ("predict {cls} {objects.npy}", "holds Python objects"),
        ("predict {cls} {notes.txt}", "unsupported file type .txt"),
        ("predict {cls} {metres.png}", "metres stored as integers"),
        ("predict {cls} {tenths.png}", "tenths of a mm"),
        ("predict {cls} {empty.png}", "no depth readings"),
        ("predict {cls} {wide.png}", "--intrinsics"),
        ("predict {cls} {rgb.png}", "16-bit PNG"),
        ("predict {cls} {good.png} --intrinsics {tmp}/none.json", "none.json"),
        ("predict {cls} {good.png} --background {wide.png}", "background"),
        ("predict {tmp}/no-model {good.png}", "no such model directory"),
        ("predict {format99} {good.png}", "format 99"),
        ("predict {torn} {good.png}", "truncated"),
        ("predict {edited} {good.png}", "for the model.json architecture"),
        ("predict {mixed} {good.png}", "different trainings"),
    ],
    "export": [
        ("export {state} --onnx {tmp}/m.onnx", "takes no image"),
        ("export {cls} --onnx {tmp}/m.txt", "ending in .onnx"),
        ("export {cls} --onnx {model.onnx}", "exists"),
        ("export {cls} --onnx {unrelated}", "ending in .onnx"),
    ],
    "plan": [
        ("plan {state} --trials 0 --out {tmp}/p", "--trials"),
        ("plan {state} --stop-at often --out {tmp}/p", "--stop-at"),
        ("plan {state} --out {notes.txt}", "holds a file"),
        ("plan {tmp}/no-model --out {tmp}/p", "no-model"),
    ],
    "plan-views": [
        ("plan-views {state} --trials 0 --seed 0 --out {tmp}/v.zarr", "--trials"),
        ("plan-views {state} --trials 1 --seed 0 --out {cls}", "holds a model"),
    ],
    "usage": [
        ("frobnicate", "No such command"),
        ("info {toy.zarr} --bogus", "No such option: --bogus"),
        ("train {toy.zarr} --out {tmp}/m", "--task"),
    ],
}
ROWS = [(command, *row) for command, rows in CASES.items() for row in rows]


def fill(line: str, world: Path, tmp: Path) -> list[str]:
    """The command line's words, each {name} replaced by that path of the world (or tmp)."""
    names = {p.name: str(p) for p in world.iterdir()} | {"tmp": str(tmp)}
    return [re.sub(r"\{([^}]+)\}", lambda m: names[m[1]], part) for part in line.split()]


@pytest.mark.parametrize(("command", "line", "words"), ROWS, ids=[r[1] for r in ROWS])
def test_bad_input_is_one_line_and_changes_nothing(world, tmp_path, capsys, monkeypatch, command,
                                                   line, words):  # fmt: skip
    monkeypatch.chdir(tmp_path)
    before = snapshot(world), snapshot(tmp_path)
    code, out, err = run_cli(fill(line, world, tmp_path), capsys)
    assert code not in (0, None), (out, err)
    assert "Traceback" not in out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hangnet: error: "), err
    assert words in lines[0], lines[0]
    assert (snapshot(world), snapshot(tmp_path)) == before


def test_there_are_sixty_cases_or_more_across_every_command():
    from typer.main import get_command

    from hangnet.cli import app

    commands = set(get_command(app).commands)
    tested = {row[0] for row in ROWS}
    assert len(ROWS) >= 60
    assert tested >= commands - {"label", "compare", "view", "crosscheck"}  # tested elsewhere


def test_the_help_pages_name_every_preset():
    from hangnet.cli.app import PRESET_NAMES

    assert PRESET_NAMES == tuple(PRESETS)


def test_predict_goes_on_past_a_bad_file_and_fails_at_the_end(world, capsys):
    files = [world / "metres.png", world / "good.png", world / "empty.png"]
    code, out, err = run_cli(["predict", world / "cls", *files], capsys)
    assert code == 1
    assert out.count("\n") == 1 and out.startswith(f"{world / 'good.png'}: ")
    assert err.splitlines()[-1] == "hangnet: error: 2 of 3 files could not be predicted"


def test_version_and_switches_without_placeholders(capsys):
    from hangnet.version import __version__

    code, out, _ = run_cli(["--version"], capsys)
    assert (code, out.strip()) == (0, f"hangnet {__version__}")
    code, out, _ = run_cli(["predict", "--help"], capsys)
    assert code == 0 and "--json" in out and "<bool>" not in out


def test_an_unforeseen_error_is_one_line_and_debug_shows_the_traceback(world, capsys, monkeypatch):
    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr("hangnet.api.open_dataset", broken)
    code, _, err = run_cli(["info", world / "toy.zarr"], capsys)
    assert code == 1 and err.count("\n") == 1 and "unexpected ZeroDivisionError: a bug" in err
    assert "hangnet --debug info" in err
    with pytest.raises(ZeroDivisionError):
        run_cli(["--debug", "info", world / "toy.zarr"], capsys)


# --- the data-loss cases of issue 40: each wrote over work on the code before it ---


def test_train_over_another_finished_model_leaves_it_whole(world, tmp_path, capsys):
    other = tmp_path / "other"
    shutil.copytree(world / "state", other)
    before = snapshot(other)
    args = ["train", world / "toy.zarr", "--task", "classification", "--epochs", "1",
            "--threads", "1", "--out", other]  # fmt: skip
    code, _, err = run_cli(args, capsys)
    assert code == 1 and "holds a model" in err and "--force" in err
    assert snapshot(other) == before
    code, _, err = run_cli([*args, "--force"], capsys)
    assert code == 0 and "replacing a model" in err
    assert json.loads((other / "model.json").read_text())["task"] == "classification"


def test_train_into_a_dataset_writes_nothing_into_it(world, tmp_path, capsys):
    data = tmp_path / "data.zarr"
    shutil.copytree(world / "toy.zarr", data)
    before = snapshot(data)
    code, _, err = run_cli(["train", data, "--task", "state", "--out", data], capsys)
    assert code == 1 and "holds a dataset" in err
    assert snapshot(data) == before


def test_a_replaced_split_says_so_and_evaluate_warns_of_leakage(tmp_path, capsys):
    data = write_toy_dataset(tmp_path / "data.zarr", n=40, n_failed=3)
    train(data, tmp_path / "cls", TrainConfig.for_task("classification", epochs=1, bf16=False),
          threads=1, progress=False)  # fmt: skip
    code, _, err = run_cli(["split", data, "--seed", "0"], capsys)
    assert code == 0 and "replacing" not in err  # the same split again
    code, _, err = run_cli(["split", data, "--seed", "5"], capsys)
    assert code == 0 and "replacing the split" in err and "(seed 0 -> 5)" in err
    code, _, err = run_cli(["evaluate", data, tmp_path / "cls", "--out", tmp_path / "r"], capsys)
    assert code == 0
    assert "WARNING: HANGnet_classify (cls): trained on another split of this dataset" in err
    assert "trained on another split" in (tmp_path / "r" / "report.md").read_text()


def test_a_finished_dataset_resumes_and_says_so(tmp_path, capsys):
    cfg = tmp_path / "tiny.yaml"
    tiny_config().save(cfg)
    args = ["generate", "--config", cfg, "--n", 4, "--out", tmp_path / "d.zarr"]
    assert run_cli(args, capsys)[0] == 0
    code, _, err = run_cli(args, capsys)
    assert code == 0 and "resuming" in err and "4 of 4 trials already written" in err


def test_a_half_built_skeleton_is_replaced_not_refused(tmp_path, capsys):
    cfg = tmp_path / "tiny.yaml"
    tiny_config().save(cfg)
    stub = tmp_path / "d.zarr.creating"  # what a kill while the arrays were made leaves
    stub.mkdir()
    (stub / "zarr.json").write_text("{}")
    code, _, err = run_cli(["generate", "--config", cfg, "--n", 2, "--out", tmp_path / "d.zarr"],
                           capsys)  # fmt: skip
    assert code == 0, err
    assert not stub.exists() and (tmp_path / "d.zarr" / "status").is_dir()


# --- interrupts: Ctrl-C at any moment, then the same command, gives the same dataset ---

GENERATE = ["generate", "--preset", "tiny", "--n", 8, "--batch", 2, "--out"]


def hangnet_process(args, cwd):
    """`hangnet ARGS` as a shell starts it: Ctrl-C (SIGINT) reaches it as from a terminal."""
    command = [str(Path(sys.executable).with_name("hangnet")), *map(str, args)]
    return subprocess.Popen(command, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=default_sigint)  # fmt: skip


def default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a background job's shell ignores it


def arrays_of(path: Path) -> dict[str, np.ndarray]:
    group = zarr.open_group(str(path), mode="r")
    return {name: group[name][:] for name in group.array_keys()}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("uninterrupted")
    assert hangnet_process([*GENERATE, "whole.zarr"], cwd).wait() == 0
    return arrays_of(cwd / "whole.zarr")


@pytest.mark.parametrize("after_s", [0.1, 2.0, 3.5])
def test_generate_interrupted_then_rerun_equals_an_uninterrupted_run(uninterrupted, tmp_path,
                                                                     after_s):  # fmt: skip
    cut = hangnet_process([*GENERATE, "cut.zarr"], tmp_path)
    time.sleep(after_s)
    cut.send_signal(signal.SIGINT)
    _, err = cut.communicate()
    assert "Traceback" not in err
    if cut.returncode == 130:  # stopped before it finished: it says so, and how to go on
        said = [line for line in err.splitlines() if "hangnet: interrupted" in line]
        assert said, err
        assert "trials" not in err or said[-1].endswith("rerun the same command to resume"), err
    again = hangnet_process([*GENERATE, "cut.zarr"], tmp_path)
    _, err = again.communicate()
    assert again.returncode == 0, err
    mine = arrays_of(tmp_path / "cut.zarr")
    assert mine.keys() == uninterrupted.keys()
    for name in mine:
        np.testing.assert_array_equal(mine[name], uninterrupted[name], err_msg=name)
