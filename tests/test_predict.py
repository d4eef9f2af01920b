"""Prediction from files and arrays, the model-directory checks, ONNX export, CLI errors."""

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from cli_helper import run_cli as cli
from PIL import Image
from toy_dataset import write_toy_dataset

import hangnet
from hangnet.data.dataset import Dataset, split_indices
from hangnet.data.preprocess import preprocess_depth
from hangnet.errors import HangnetError
from hangnet.models.depth_input import metres_to_mm, read_depth_file, write_png_mm
from hangnet.models.export import export_onnx
from hangnet.training.loop import train
from hangnet.training.recipes import TrainConfig

FAST = {"epochs": 1, "batch_size": 16, "lr": 1e-3}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("predict")
    toy = write_toy_dataset(root / "toy.zarr", n=48, hw=(32, 32))
    for task in ("classification", "regression", "multi"):
        train(toy, root / task, TrainConfig.for_task(task, **FAST), threads=1, progress=False)
    res = TrainConfig.for_task("multi", "res", **FAST, micro_batch=16, crop=24, downsample=1)
    train(toy, root / "res", res, threads=1, progress=False)
    anchored = replace(res, epochs=1, anchor=True, release_weight=1.0)
    train(toy, root / "res-anchor", anchored, threads=1, progress=False)
    return toy, root


def test_load_model_api(models):
    toy, root = models
    depth_mm = Dataset(toy)["depth_mm"][:3]
    model = hangnet.load_model(root / "classification")
    assert model.task == "classification" and model.input_hw == (32, 32)
    out = model.predict(depth_mm[0].astype(np.float32) / 1000)  # one [H, W] image in metres
    assert set(out) == {"p_floor"} and out["p_floor"].shape == (1,)
    reg = hangnet.load_model(root / "regression").predict_mm(depth_mm)
    assert reg["com"].shape == (3, 3) and (reg["t"] == 50).all()
    multi = hangnet.load_model(root / "multi").predict(depth_mm / 1000.0)
    assert multi["trajectory"].shape == (3, 51, 3) and multi["p_floor"].shape == (3,)


def test_import_hangnet_stays_light():
    code = "import sys, hangnet; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_metres_map_onto_the_millimetres_a_sensor_writes():
    m = np.array([[1.2344, 0.0, np.nan], [np.inf, -1.0, 2.5]], dtype=np.float32)
    np.testing.assert_array_equal(metres_to_mm(m), [[1234, 0, 0], [0, 0, 2500]])


def test_predict_round_trip_through_png_and_npy(models, tmp_path, capsys):
    toy, root = models
    ds = Dataset(toy)
    test = split_indices(ds, "test")[:2]
    depth_mm = ds["depth_mm"][test]
    expected = hangnet.load_model(root / "classification").predict_preprocessed(
        preprocess_depth(depth_mm))["p_floor"]  # fmt: skip
    png = write_png_mm(tmp_path / "a.png", depth_mm[0])
    assert Image.open(png).mode.startswith("I;16")
    np.testing.assert_array_equal(read_depth_file(png), depth_mm[0])
    np.save(tmp_path / "b.npy", depth_mm[1].astype(np.float64) / 1000)  # float metres
    np.save(tmp_path / "c.npy", depth_mm)  # uint16 mm, a stack
    code, out, _ = cli(["predict", root / "classification", png, tmp_path / "b.npy",
                        tmp_path / "c.npy", "--json"], capsys)  # fmt: skip
    assert code == 0
    rows = [json.loads(line) for line in out.splitlines()]
    stack = tmp_path / "c.npy"
    files = [str(png), str(tmp_path / "b.npy"), f"{stack}[0]", f"{stack}[1]"]
    assert [r["file"] for r in rows] == files
    got = [r["p_floor"] for r in rows]
    np.testing.assert_allclose(got, [expected[0], expected[1], *expected], rtol=1e-6)
    assert rows[0]["label"] == ("floor" if expected[0] > 0.5 else "hanged")
    code, out, _ = cli(["predict", root / "regression", png], capsys)
    assert code == 0 and "CoM at t=50" in out


def test_onnx_outputs_equal_pytorch(models, tmp_path, capsys):
    import onnxruntime as ort

    toy, root = models
    images = preprocess_depth(Dataset(toy)["depth_mm"][:5])
    code, out, err = cli(["export", root / "multi", "--onnx", tmp_path / "multi.onnx"], capsys)
    assert code == 0 and "max |onnxruntime - torch|" in out, err
    export_onnx(root / "classification", tmp_path / "classification.onnx")
    export_onnx(root / "res", tmp_path / "res.onnx")  # HANGres: point map, keypoints, mirror
    export_onnx(root / "res-anchor", tmp_path / "res-anchor.onnx")  # and the visible centroid
    for task in ("classification", "multi", "res", "res-anchor"):
        session = ort.InferenceSession(str(tmp_path / f"{task}.onnx"))
        names = [o.name for o in session.get_outputs()]
        got = dict(zip(names, session.run(None, {"depth": images[:, None]})))
        expected = hangnet.load_model(root / task).predict_preprocessed(images)
        assert set(got) == set(expected)
        for key in got:
            np.testing.assert_allclose(got[key], expected[key], atol=1e-5, rtol=1e-4)


def bad_files(tmp_path):
    (tmp_path / "junk.png").write_bytes(b"not a png at all")
    (tmp_path / "junk.npy").write_bytes(b"\x93NUMPY garbage")
    Image.fromarray(np.zeros((32, 32), np.uint8)).save(tmp_path / "eight_bit.png")
    np.save(tmp_path / "small.npy", np.ones((16, 16), np.float32))
    np.save(tmp_path / "nan.npy", np.full((32, 32), np.nan, np.float32))
    np.save(tmp_path / "mm_as_float.npy", np.full((32, 32), 1500.0, np.float32))
    np.save(tmp_path / "int32.npy", np.full((32, 32), 1500, np.int32))
    (tmp_path / "depth.tiff").write_bytes(b"II*\x00")
    return {
        "junk.png": "not a readable PNG",
        "junk.npy": "not a readable .npy",
        "eight_bit.png": "a L PNG; depth must be a single-channel 16-bit PNG",
        "small.npy": "depth image is 16x16 (HxW), the model expects 32x32",
        "nan.npy": "every depth value is NaN",
        "mm_as_float.npy": "looks like millimetres stored as float",
        "int32.npy": "dtype int32; use float metres or uint16 millimetres",
        "depth.tiff": "unsupported file type .tiff",
        "missing.png": "no such file",
    }


def test_bad_depth_files_get_one_line_errors(models, tmp_path, capsys):
    _, root = models
    for name, message in bad_files(tmp_path).items():
        code, out, err = cli(["predict", root / "classification", tmp_path / name], capsys)
        assert code == 1, name
        assert err.startswith("hangnet: error: ") and message in err, (name, err)
        assert err.count("\n") == 1 and "Traceback" not in err


def test_float_where_millimetres_are_expected(models):
    _, root = models
    model = hangnet.load_model(root / "classification")
    with pytest.raises(HangnetError, match="expected integer millimetres"):
        model.predict_mm(np.full((32, 32), 1500.0))
    with pytest.raises(HangnetError, match="expected float metres"):
        model.predict(np.full((32, 32), 1500, np.uint16))


def test_model_directories_with_missing_or_mismatched_files(models, tmp_path):
    _, root = models
    for name in ("classification", "regression"):
        shutil.copytree(root / name, tmp_path / name)
    cls, reg = tmp_path / "classification", tmp_path / "regression"
    with pytest.raises(HangnetError, match="no such model directory"):
        hangnet.load_model(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(HangnetError, match="no model.json"):
        hangnet.load_model(tmp_path / "empty")
    shutil.copy(reg / "model.safetensors", cls / "model.safetensors")
    with pytest.raises(HangnetError, match="does not match model.json"):
        hangnet.load_model(cls)
    meta = json.loads((reg / "model.json").read_text())
    meta["input_hw"] = [48, 48]
    (reg / "model.json").write_text(json.dumps(meta))
    with pytest.raises(HangnetError, match=r"tensor 'trunk.dense.0.weight' is \(300, 128\)"):
        hangnet.load_model(reg)
    (reg / "model.json").write_text("{ not json")
    with pytest.raises(HangnetError, match="not valid JSON"):
        hangnet.load_model(reg)
    (reg / "model.safetensors").unlink()
    shutil.copy(root / "regression" / "model.json", reg / "model.json")
    with pytest.raises(HangnetError, match="no model.safetensors"):
        hangnet.load_model(reg)


def test_predict_refuses_a_state_model_in_one_line(capsys):
    """A state model reads a grasp, not an image: one line, exit 1, no traceback."""
    state = Path(__file__).parents[1] / "pretrained" / "paper-state"
    image = Path(__file__).parents[1] / "pretrained" / "examples" / "hanged-3.png"
    code, out, err = cli(["predict", state, image], capsys)
    assert code == 1 and out == "" and "is a state model" in err and "Traceback" not in err
    assert err.count("\n") == 1
