"""The scripts in examples/ run as a user would run them, on tiny sizes."""

import subprocess
import sys
from pathlib import Path

import numpy as np

import hangnet

EXAMPLES = Path(__file__).parents[1] / "examples"


def run_example(name: str, *args, cwd: Path) -> str:
    result = subprocess.run([sys.executable, EXAMPLES / name, *map(str, args)], cwd=cwd,
                            capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def test_generate_train_predict(tmp_path):
    out = run_example("generate_train_predict.py", "--preset", "tiny", "--n", "48",
                      "--epochs", "1", "--workers", "1", "--out", "run", cwd=tmp_path)  # fmt: skip
    ds = hangnet.open_dataset(tmp_path / "run" / "tiny-48.zarr")
    assert len(ds) == 48 and "split" in ds.arrays
    assert (tmp_path / "run" / "classify" / "model.safetensors").is_file()
    predictions = [line for line in out.splitlines() if line.startswith("sample")]
    assert 0 < len(predictions) == min(8, len(ds.split_indices("test")))


def test_custom_hanger_from_yaml(tmp_path):
    out = run_example("custom_hanger.py", "--quick", "--n", "16", "--out", "run", cwd=tmp_path)
    ds = hangnet.open_dataset(tmp_path / "run" / "drying_rack.zarr")
    bars = [p for p in ds.config.scene.primitives if p.kind == "capsule" and p.start[2] == 1.0]
    assert sorted(b.start[0] for b in bars) == [-0.1, 0.1]  # the YAML's two bars
    assert "hang rate" in out and (tmp_path / "run" / "drying_rack.png").stat().st_size > 0


def test_drop_a_mesh_garment(tmp_path):
    """The T-shirt's drops: each label follows its final CoM, as the script reports."""
    out = run_example("drop_garment.py", "--quick", "--n", "4", "--out", "run", cwd=tmp_path)
    drops = np.load(tmp_path / "run" / "drops.npz")
    ok = drops["status"] == 1
    assert ok.any() and drops["com"].shape == (4, 51, 3)
    np.testing.assert_array_equal(drops["floor"][ok], drops["com"][ok, -1, 2] < 0.81)
    assert int(out.split()[0]) == int((ok & ~drops["floor"]).sum())
    assert (tmp_path / "run" / "com.png").stat().st_size > 0
