"""A damaged dataset names its damage: chunks deleted or corrupted, arrays gone or
resized. Every reader that meets the damage refuses in one line naming the array
(and the samples), and none returns a figure computed from fill values."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from cli_helper import run_cli

import hangnet
from hangnet.errors import HangnetError
from hangnet.training.data import load_splits

N, CHUNK = 24, 8  # the tiny preset's chunks: three of them


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    path = tmp_path_factory.mktemp("damage") / "whole.zarr"
    hangnet.generate("tiny", N, path, seed=4, progress=False)
    hangnet.split(path, seed=0)
    return path


def chunk_file(path, name: str, chunk: int):
    """The file of chunk `chunk` (along samples) of array `name`."""
    meta = json.loads((path / name / "zarr.json").read_text())
    return path / name / "/".join(["c", str(chunk)] + ["0"] * (len(meta["shape"]) - 1))


def delete_chunk(name, chunk):
    return lambda path: chunk_file(path, name, chunk).unlink()


def overwrite_chunk(name, chunk, data: bytes):
    return lambda path: chunk_file(path, name, chunk).write_bytes(data)


def truncate_chunk(name, chunk):
    def damage(path):
        file = chunk_file(path, name, chunk)
        file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])

    return damage


def delete_array(name):
    return lambda path: shutil.rmtree(path / name)


def delete_metadata(name):
    return lambda path: (path / name / "zarr.json").unlink()


def resize_array(name):
    def damage(path):
        meta = json.loads((path / name / "zarr.json").read_text())
        meta["shape"][0] = N // 2
        (path / name / "zarr.json").write_text(json.dumps(meta))

    return damage


# (damage, the array it hits, the words a refusal holds, whether it is a file gone:
# found from the file names alone, so that every reader refuses before it reads)
CASES = [
    (delete_chunk("depth_mm", 1), "depth_mm", "samples 8..15: chunk missing", True),
    (delete_chunk("com", 2), "com", "samples 16..23: chunk missing", True),
    (delete_chunk("floor", 0), "floor", "samples 0..7: chunk missing", True),
    (delete_chunk("status", 1), "status", "samples 8..15: chunk missing", True),
    (delete_chunk("split", 2), "split", "samples 16..23: chunk missing", True),
    (delete_chunk("garment", 1), "garment", "samples 8..15: chunk missing", True),  # all zeros
    (truncate_chunk("depth_mm", 0), "depth_mm", "samples 0..7: chunk unreadable", False),
    (overwrite_chunk("floor", 1, b"garbage"), "floor", "samples 8..15: chunk unreadable", False),
    (overwrite_chunk("com", 0, b""), "com", "samples 0..7: chunk unreadable", False),
    (overwrite_chunk("status", 2, b"\x28\xb5\x2f\xfd"), "status", "chunk unreadable", False),
    (delete_array("verts_final"), "verts_final", "is missing", True),
    (delete_metadata("pin_xyz"), "pin_xyz", "is missing", True),
    (resize_array("seed"), "seed", f"holds {N // 2} samples, not {N}", True),
]
# What each reader reads: it refuses unreadable chunks of these arrays.
INFO_READS = {"status", "floor", "split"}
TRAINING_READS = {"status", "floor", "split", "com", "depth_mm", "pin_xyz", "pin_vertex"}


@pytest.fixture(params=CASES, ids=lambda case: f"{case[1]}: {case[2]}")
def damaged(request, whole, tmp_path):
    damage, name, words, file_gone = request.param
    path = tmp_path / "damaged.zarr"
    shutil.copytree(whole, path)
    damage(path)
    return path, name, words, file_gone


def test_check_names_the_damage(damaged, capsys):
    path, name, words, _ = damaged
    code, out, err = run_cli(["check", path], capsys)
    assert code == 1 and out == ""
    assert f"array {name!r}" in err and words in err, err
    assert "Traceback" not in err


def test_reading_the_damaged_array_names_it(damaged):
    path, name, words, _ = damaged
    with pytest.raises(HangnetError, match=f"array '{name}'.*{words.split(':')[0]}"):
        hangnet.open_dataset(path)[name]


def test_info_names_the_damage_it_can_see(damaged, whole, capsys):
    path, name, words, file_gone = damaged
    code, out, err = run_cli(["info", path], capsys)
    if file_gone or name in INFO_READS:
        assert code == 1 and err.count("\n") == 1 and f"array {name!r}" in err, err
    else:  # info reads no such chunk: its figures are the whole dataset's
        assert code == 0, err
        assert out == run_cli(["info", whole], capsys)[1].replace(str(whole), str(path))


def test_training_reads_no_fill_values(damaged):
    path, name, words, file_gone = damaged
    if file_gone or name in TRAINING_READS:
        with pytest.raises(HangnetError, match=f"array '{name}'"):
            load_splits(path, ("train", "val"))
    else:
        assert len(load_splits(path, ("train",)).splits["train"]) > 0


def test_a_whole_dataset_checks_clean(whole, capsys):
    code, out, _ = run_cli(["check", whole], capsys)
    assert code == 0 and "whole" in out
    assert hangnet.check_dataset(whole) == []


def test_every_chunk_of_a_written_shard_is_stored_even_when_it_is_all_zeros(whole):
    garment = hangnet.open_dataset(whole)["garment"]
    assert not garment.any()  # the towel's code, 0 in every sample: the fill value
    assert all(chunk_file(whole, "garment", i).is_file() for i in range(N // CHUNK))
    assert np.array_equal(garment, np.zeros(N, np.uint8))
