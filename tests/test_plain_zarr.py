"""Whole-array reads without zarr (data/plain_zarr.py) give zarr's arrays, bit for bit."""

import numpy as np
import zarr
from toy_dataset import write_toy_dataset

from hangnet.data import plain_zarr
from hangnet.data.dataset import Dataset


def test_every_array_of_a_dataset_reads_as_through_zarr(tmp_path):
    path = write_toy_dataset(tmp_path / "toy.zarr", n=40, n_failed=3)
    group = zarr.open_group(str(path), mode="r")
    assert plain_zarr.group_attrs(path) == dict(group.attrs)
    names = sorted(group.array_keys())
    assert {"status", "floor", "depth_mm", "com", "split"} <= set(names)
    for name in names:
        want = group[name][:]
        got = plain_zarr.read_array(path / name)
        assert got is not None, name
        assert got.dtype == want.dtype and got.shape == want.shape, name
        assert got.tobytes() == want.tobytes(), name


def test_chunks_never_written_read_as_the_fill_value(tmp_path):
    path = tmp_path / "a.zarr"
    a = zarr.create_array(str(path), shape=(10, 2), chunks=(4, 2), dtype="float32", fill_value=7.5)
    a[4:8] = np.arange(8, dtype=np.float32).reshape(4, 2)  # chunks 0 and 2 stay unwritten
    assert not (path / "c" / "0").exists()
    np.testing.assert_array_equal(plain_zarr.read_array(path), a[:])


def test_another_layout_is_left_to_zarr(tmp_path):
    path = tmp_path / "sharded.zarr"
    a = zarr.create_array(str(path), shape=(8,), chunks=(2,), shards=(4,), dtype="uint8")
    a[:] = np.arange(8, dtype=np.uint8)
    assert plain_zarr.read_array(path) is None
    assert plain_zarr.read_array(tmp_path / "absent") is None


def test_a_dataset_opens_without_zarr_or_the_config_models(tmp_path):
    """`hangnet info` reads attributes and small arrays only; zarr and pydantic wait."""
    path = write_toy_dataset(tmp_path / "toy.zarr", n=16, n_failed=1)
    ds = Dataset(path)
    ds.info()
    assert ds._group is None and ds._config is None
    assert ds.config.seed == ds.attrs["config"]["seed"]  # validated when asked for
    assert "split" in ds and "nothing" not in ds
