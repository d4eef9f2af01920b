"""Generator and dataset: layout, determinism, resume, refusal, inspection."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr
from conftest import tiny_config
from PIL import Image

from hangnet.data.dataset import Dataset
from hangnet.data.generate import generate
from hangnet.errors import HangnetError

N = 24  # three shards of eight


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ref.zarr"
    summary = generate(tiny_config(seed=3), N, out, workers=1, progress=False)
    return out, summary


def arrays(path):
    group = zarr.open_group(str(path), mode="r")
    return {name: group[name][:] for name in group.array_keys()}


def test_layout_follows_docs_dataset_md(reference):
    out, summary = reference
    ds = Dataset(out)
    assert ds.attrs["hangnet_format"] == 1
    assert ds.attrs["n_frames"] == 51 and ds.attrs["floor_threshold_m"] == 0.81
    assert ds.attrs["camera"]["depth_unit"] == "mm"
    a = arrays(out)
    assert a["depth_mm"].dtype == np.uint16 and a["depth_mm"].shape == (N, 240, 240)
    assert a["com"].shape == (N, 51, 3) and a["com"].dtype == np.float32
    assert a["verts_release"].dtype == np.float16 and a["verts_release"].shape == (N, 49, 3)
    assert a["seed"].dtype == np.uint64
    assert a["garment"].dtype == np.uint8 and ds.attrs["garments"][0] == "towel"
    assert (ds.garments() == "towel").all()
    assert zarr.open_group(str(out), mode="r")["depth_mm"].chunks[0] <= 64
    assert (a["status"] > 0).all()
    ok = a["status"] == 1
    np.testing.assert_array_equal(a["floor"][ok], (a["com"][ok, -1, 2] < 0.81).astype(np.uint8))
    assert summary.ok + summary.failed == N


def test_the_config_on_disk_regenerates_the_same_dataset(reference, tmp_path):
    out, _ = reference
    cfg = Dataset(out).config
    generate(cfg, N, tmp_path / "again.zarr", progress=False)
    a, b = arrays(out), arrays(tmp_path / "again.zarr")
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_two_workers_give_bit_identical_arrays(reference, tmp_path):
    out, _ = reference
    generate(tiny_config(seed=3), N, tmp_path / "w2.zarr", workers=2, progress=False)
    a, b = arrays(out), arrays(tmp_path / "w2.zarr")
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


# Runs the CLI, but SIGKILLs its whole process group half way through the
# second shard: its data arrays are written, its status is not. A kill timed
# from outside raced the solver, which finishes this tiny dataset in 0.3 s.
KILL_MID_SECOND_SHARD = """
import os, signal, sys
from hangnet.cli import main
from hangnet.data.writer import DatasetWriter

calls = []
real_write = DatasetWriter.write

def write_then_die(self, start, batch):
    calls.append(start)
    if len(calls) < 2:
        return real_write(self, start, batch)
    for name in ("depth_mm", "com"):
        self.group[name][start : start + len(batch.status)] = getattr(batch, name)
    os.killpg(os.getpgid(0), signal.SIGKILL)

DatasetWriter.write = write_then_die
sys.argv = ["hangnet", *sys.argv[1:]]
main()
"""


def test_a_hard_killed_run_resumes_to_the_uninterrupted_result(reference, tmp_path):
    out, _ = reference
    cfg_path = tmp_path / "tiny.yaml"
    tiny_config(seed=3).save(cfg_path)
    target = tmp_path / "killed.zarr"
    args = ["generate", "--config", str(cfg_path), "--seed", "3", "--n", str(N),
            "--out", str(target)]  # fmt: skip
    killed = subprocess.run([sys.executable, "-c", KILL_MID_SECOND_SHARD, *args],
                            start_new_session=True, capture_output=True)  # fmt: skip
    assert killed.returncode == -signal.SIGKILL, killed.stderr.decode()[-2000:]
    partial = zarr.open_group(str(target), mode="r")["status"][:]
    assert (partial > 0).sum() == 8, "only the first shard should have landed"
    res = subprocess.run(
        [sys.executable, "-m", "hangnet.cli", *args], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    assert "(16 trials run" in res.stdout, "the resume should run only the missing shards"
    a, b = arrays(out), arrays(target)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def descendants(pid: int) -> set[int]:
    """The live processes below `pid` (Linux's /proc), at any depth."""
    found, todo = set(), [pid]
    while todo:
        for task in Path(f"/proc/{todo.pop()}/task").glob("*"):
            try:
                children = (task / "children").read_text().split()
            except (FileNotFoundError, ProcessLookupError):  # ended, or not listed here
                if task.exists():
                    pytest.skip("this kernel does not list a task's children in /proc")
                continue
            found |= {int(c) for c in children}
            todo += [int(c) for c in children]
    return found


def alive(pid: int) -> bool:
    try:  # a zombie has ended; only its entry is left for its parent to reap
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_hard_kill_of_generate_alone_stops_its_workers(tmp_path):
    # `kill -9` of the main process only, as `kill PID` from a shell or a job
    # manager does: the workers write shards themselves, and once went on
    # through the whole queue beside the resumed run.
    cfg_path = tmp_path / "tiny.yaml"
    tiny_config(seed=5).save(cfg_path)
    target = tmp_path / "long.zarr"
    main = subprocess.Popen(
        [sys.executable, "-m", "hangnet.cli", "generate", "--config", str(cfg_path),
         "--n", "200000", "--workers", "2", "--out", str(target)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        for _ in range(600):  # until the workers have written a shard
            time.sleep(0.2)
            if (target / "status").exists() and status_array(target)[:4096].any():
                break
        else:
            pytest.fail("no shard was written in two minutes")
        below = descendants(main.pid)
        assert len(below) >= 3, "a manager and two workers"
        main.send_signal(signal.SIGKILL)
        main.wait()
        for _ in range(100):
            if not any(alive(p) for p in below):
                break
            time.sleep(0.1)
        assert not [p for p in below if alive(p)], "processes left running after the kill"
    finally:
        with contextlib.suppress(ProcessLookupError):  # the group is gone when all went
            os.killpg(main.pid, signal.SIGKILL)


def status_array(path):
    """A dataset's `status` array, read as it is being written."""
    return zarr.open_group(str(path), mode="r")["status"]


def test_another_config_at_the_same_path_is_refused_naming_the_difference(reference):
    out, _ = reference
    cfg = tiny_config(seed=3)
    heavier = cfg.model_copy(update={"garment": cfg.garment.model_copy(update={"mass_kg": 0.2})})
    with pytest.raises(HangnetError, match="garment.mass_kg"):
        generate(heavier, N, out, progress=False)


def test_an_output_path_holding_something_else_is_refused(tmp_path):
    other = tmp_path / "notes.zarr"
    other.mkdir()
    (other / "readme.txt").write_text("mine")
    with pytest.raises(HangnetError, match=r"holds a folder of 1 other files \(readme.txt\)"):
        generate(tiny_config(), 8, other, progress=False)
    assert (other / "readme.txt").read_text() == "mine"


def test_a_dataset_of_another_format_is_refused(reference, tmp_path):
    out, _ = reference
    copy = tmp_path / "old.zarr"
    subprocess.run(["cp", "-r", str(out), str(copy)], check=True)
    zarr.open_group(str(copy), mode="r+").attrs["hangnet_format"] = 99
    with pytest.raises(HangnetError, match="format 99"):
        Dataset(copy)


def test_info_and_show(reference, tmp_path):
    out, _ = reference
    text = Dataset(out).info()
    assert "hang rate" in text and "samples   24" in text
    res = subprocess.run(
        [sys.executable, "-m", "hangnet.cli", "show", str(out), "--n", "4",
         "--out", str(tmp_path / "g.png")], capture_output=True, text=True,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    # Four images in a 2 x 2 grid beside the CoM plot: (2.2 x 2 + 6) x (2.3 x 2 + 0.6)
    # inches at 110 dpi. The plot's right 60 % holds one curve per trial, green where it
    # hanged and red where it fell (light: alpha 0.25), so both colours must be there.
    with Image.open(tmp_path / "g.png") as image:
        assert image.size == (1144, 572)
        rgb = np.asarray(image.convert("RGB")).astype(np.int64)
    r, g, b = np.moveaxis(rgb[:, int(0.4 * rgb.shape[1]) :], -1, 0)
    floor = Dataset(out)["floor"][:]
    assert 0 < floor.mean() < 1  # both outcomes among the trials
    assert np.sum((g > r + 15) & (g > b + 15)) > 100  # the hanged trials' curves
    assert np.sum((r > g + 25) & (r > b + 25)) > 100  # the fallen ones'


def test_ray_executor_gives_the_same_dataset(reference, tmp_path):
    pytest.importorskip("ray")
    import ray

    out, _ = reference
    try:
        generate(tiny_config(seed=3), N, tmp_path / "ray.zarr", workers=2, executor="ray",
                 progress=False)  # fmt: skip
    finally:
        ray.shutdown()
    a, b = arrays(out), arrays(tmp_path / "ray.zarr")
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


FULL_DISK_RUN = """
import json, subprocess, sys
sys.path.insert(0, sys.argv[2])
import numpy as np
from conftest import tiny_config
from hangnet.data.dataset import Dataset
from hangnet.data.generate import generate
from hangnet.errors import HangnetError

mount = sys.argv[1]
subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", mount], check=True)
try:
    generate(tiny_config(), 64, mount + "/full.zarr", progress=False)
    error = None
except HangnetError as exc:
    error = str(exc)
ds = Dataset(mount + "/full.zarr")
written = ds.status > 0
print(json.dumps({"error": error, "written": int(written.sum()),
                  "finite": bool(np.isfinite(ds["com"][written]).all())}))
"""


def test_a_full_disk_stops_with_one_line_and_keeps_written_samples(tmp_path):
    """On a 300 kB disk, in a private mount namespace of the run's own user
    namespace (`unshare`), so it needs no root."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode != 0:
        pytest.skip("this kernel allows no user namespaces (unshare -rm), so no private tmpfs")
    tests = str(Path(__file__).parent)
    run = subprocess.run(["unshare", "-rm", sys.executable, "-c", FULL_DISK_RUN, str(mount), tests],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["error"] is not None and "disk full" in result["error"]
    assert "\n" not in result["error"]
    assert result["written"] > 0, "the disk should fit a few shards"
    assert result["finite"]


def test_yaw_turns_a_free_hanging_garment_about_its_pin():
    from hangnet.sim.trial import Simulator

    sim = Simulator(tiny_config())
    vertex, pin = np.array([0, 0]), np.array([[0.0, 0.9, 1.6], [0.0, 0.9, 1.6]])  # far from the bar
    settled = sim.settle(vertex, pin, np.array([0.0, 90.0]))
    assert settled.settled.all()
    rel = settled.positions - torch.tensor(pin, dtype=torch.float32)[:, None]
    turned = np.stack([-rel[0, :, 1], rel[0, :, 0], rel[0, :, 2]], -1)
    np.testing.assert_allclose(rel[1].numpy(), turned, atol=1e-6)


def test_split_is_stratified_seeded_and_stored(reference, tmp_path):
    from hangnet.data.dataset import split_indices
    from hangnet.data.layout import TEST, TRAIN, VAL
    from hangnet.data.split import stratified_split, write_split

    floor = np.r_[np.zeros(750, np.uint8), np.ones(250, np.uint8)]
    ok = np.ones(1000, bool)
    ok[:10] = False
    split = stratified_split(floor, ok, seed=1)
    assert (split[:10] == 255).all()
    for code, frac in ((TEST, 0.2), (VAL, 0.16), (TRAIN, 0.64)):
        chosen = split == code
        assert abs(chosen.sum() / ok.sum() - frac) < 0.01
        assert abs(floor[chosen].mean() - floor[ok].mean()) < 0.01
    assert (stratified_split(floor, ok, seed=1) == split).all()
    assert (stratified_split(floor, ok, seed=2) != split).any()

    copy = tmp_path / "copy.zarr"
    subprocess.run(["cp", "-r", str(reference[0]), str(copy)], check=True)
    ds = Dataset(copy)
    with pytest.raises(HangnetError, match="hangnet split"):
        split_indices(ds, "test")
    stored = write_split(copy, seed=5)
    ds = Dataset(copy)
    assert ds.attrs["split_seed"] == 5
    assert (ds["split"] == stored).all()
    parts = [split_indices(ds, name) for name in ("train", "val", "test")]
    assert sum(map(len, parts)) == (ds.status == 1).sum()
    assert "split     train" in ds.info()


def test_cached_rest_shapes_are_keyed_by_the_solver_code(monkeypatch):
    """A hanging towel is chaotic: shapes cached by older kernels must not be reused."""
    from hangnet.sim import rest

    cfg = tiny_config()
    path = rest.rest_cache_path(cfg)
    assert rest.rest_cache_path(cfg) == path
    monkeypatch.setattr(rest, "solver_code_digest", lambda: "another kernel")
    assert rest.rest_cache_path(cfg) != path


def test_the_depth_image_is_the_render_of_the_released_vertices(reference):
    """`depth_mm` must show `verts_release` (not the garment after the drop, not
    another row's), and `com` must start at their mean (the paper's CoM).

    Tolerances, from the storage: float16 keeps a coordinate below 2 m to within
    half its 2^-10 m step (0.49 mm), so a surface point moves by at most
    0.49 mm * sqrt(3) = 0.85 mm, plus 0.5 mm rounding of each stored depth to
    whole mm: 1.4 mm. A 0.85 mm shift moves a silhouette by under one pixel, so
    only pixels beside one (the outline, or a fold's edge over the layer behind)
    may show another surface."""
    from hangnet.sim.camera import Camera
    from hangnet.sim.garment import build_garment
    from hangnet.sim.world import World

    out, _ = reference
    ds = Dataset(out)
    cfg = ds.config
    camera = Camera.from_config(cfg.camera)
    scene = camera.scene_depth(World.from_config(cfg.scene))
    triangles = build_garment(cfg.garment, cfg.material).triangles
    ok = np.flatnonzero(ds.status == 1)
    released = torch.as_tensor(ds["verts_release"][ok].astype(np.float32))
    stored = ds["depth_mm"][ok].astype(np.int64)
    background = camera.to_mm(scene)[None].astype(np.int64)

    def compare(verts):
        render = camera.depth_mm(verts, triangles, scene).astype(np.int64)
        garment = (render != background) | (stored != background)
        both = (render != background) & (stored != background)
        return render, garment.sum(), both

    render, pixels, both = compare(released)
    off = both & (np.abs(render - stored) > 1.4)
    assert not (off & ~next_to_a_depth_jump(stored, 20)).any(), "depth is not verts_release's"
    assert off.sum() < 0.01 * pixels
    assert both.sum() >= 0.9 * pixels, "the garment's silhouette is not that of verts_release"
    final = torch.as_tensor(ds["verts_final"][ok].astype(np.float32))
    assert compare(final)[2].sum() < 0.5 * pixels, "the image shows the garment after the drop"
    np.testing.assert_allclose(ds["com"][ok, 0], released.numpy().mean(1), atol=0.49e-3)
    np.testing.assert_allclose(ds["com"][ok, -1], final.numpy().mean(1), atol=0.49e-3)


def next_to_a_depth_jump(depth, jump_mm):
    """Pixels [N, H, W] with a 4-neighbour more than `jump_mm` nearer or farther."""
    near = np.zeros(depth.shape, bool)
    for axis in (1, 2):
        step = np.abs(np.diff(depth, axis=axis)) > jump_mm
        pad_lo = [(0, 0)] * 3
        pad_hi = [(0, 0)] * 3
        pad_lo[axis], pad_hi[axis] = (1, 0), (0, 1)
        near |= np.pad(step, pad_lo) | np.pad(step, pad_hi)
    return near


# Config keys added after format 1 was first written, with defaults that keep
# every earlier dataset as it was; a dataset of then stores none of them.
KEYS_ADDED = {"sampling": ("distribution", "pin_min", "pin_max"), "camera": ("forward", "hfov_deg")}


def test_a_dataset_stored_before_the_newer_config_keys_opens_and_resumes(reference, tmp_path):
    """As written by an earlier version: the stored config lacks KEYS_ADDED and
    the last shard is unwritten. info reads it, and generate finishes it to the
    same arrays as an uninterrupted run."""
    import shutil

    out, _ = reference
    old = tmp_path / "old.zarr"
    shutil.copytree(out, old)
    group = zarr.open_group(str(old), mode="r+")
    config = dict(group.attrs["config"])
    for section, keys in KEYS_ADDED.items():
        config[section] = {k: v for k, v in config[section].items() if k not in keys}
    group.attrs["config"] = config
    group["status"][16:] = 0  # the last shard never landed
    assert "distribution" not in Dataset(old).attrs["config"]["sampling"]
    assert "ok 16" in Dataset(old).info()
    summary = generate(tiny_config(seed=3), N, old, workers=1, progress=False)
    assert summary.trials_run == 8
    a, b = arrays(out), arrays(old)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
