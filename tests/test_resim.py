"""Re-drops (`hangnet resim`): reproducible, resumable, honest, and refusing bad input."""

import signal
import subprocess
import sys

import numpy as np
import pytest
import zarr
from cli_helper import run_cli
from conftest import tiny_config

from hangnet.data.dataset import Dataset
from hangnet.data.generate import generate
from hangnet.data.resim import ResimSpec, resim
from hangnet.errors import HangnetError

N = 24  # three shards of eight
K, SIGMA_MM = 3, 2.0


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("resim") / "base.zarr"
    generate(tiny_config(seed=3), N, out, progress=False)
    return out


def copy_of(path, tmp_path, name="copy.zarr"):
    target = tmp_path / name
    subprocess.run(["cp", "-r", str(path), str(target)], check=True)
    return target


def redrops(path):
    group = zarr.open_group(str(path), mode="r")
    return {name: group[name][:] for name in ("p_floor_sim", "resim_ok", "resim_status")}


@pytest.fixture(scope="module")
def reference(dataset, tmp_path_factory):
    out = copy_of(dataset, tmp_path_factory.mktemp("ref"))
    resim(out, K, SIGMA_MM, progress=False)
    return out


def test_zero_noise_reproduces_every_stored_label_exactly(dataset, tmp_path):
    out = copy_of(dataset, tmp_path)
    resim(out, 2, 0.0, progress=False)
    ds = Dataset(out)
    ok = ds.status == 1
    assert ok.sum() >= N - 2
    np.testing.assert_array_equal(ds["p_floor_sim"][ok], ds["floor"][ok].astype(np.float32))
    assert (ds["resim_ok"][ok] == 2).all() and (ds["resim_status"] == 1).all()


def test_noise_makes_some_outcomes_uncertain_and_counts_are_consistent(reference):
    ds = Dataset(reference)
    ok = ds.status == 1
    p, copies = ds["p_floor_sim"][ok], ds["resim_ok"][ok]
    assert (copies == K).all(), "no copy of this tiny towel should fail"
    # p is a count of K copies: a multiple of 1/K.
    np.testing.assert_allclose(p * K, np.round(p * K), atol=1e-5)
    assert ((p > 0) & (p < 1)).any(), "2 mm of noise should flip some of these 24 drops"
    # Most copies keep their trial's label: the noise is small.
    assert np.mean(np.abs(p - ds["floor"][ok])) < 0.5
    assert ds.attrs["resim"]["k"] == K and ds.attrs["resim"]["sigma_mm"] == SIGMA_MM


def test_two_workers_give_the_same_outcomes(dataset, reference, tmp_path):
    out = copy_of(dataset, tmp_path)
    resim(out, K, SIGMA_MM, workers=2, progress=False)
    for name, values in redrops(reference).items():
        np.testing.assert_array_equal(values, redrops(out)[name], err_msg=name)


def test_generate_with_resim_equals_generate_then_resim(reference, tmp_path):
    out = tmp_path / "onepass.zarr"
    generate(tiny_config(seed=3), N, out, progress=False, resim=ResimSpec(K, SIGMA_MM))
    for name, values in redrops(reference).items():
        np.testing.assert_array_equal(values, redrops(out)[name], err_msg=name)


KILL_IN_SECOND_SHARD = """
import os, signal, sys
from hangnet.cli import main
from hangnet.data.writer import DatasetWriter

calls = []
real = DatasetWriter.write_resim

def write_then_die(self, start, outcomes, chosen=None):
    calls.append(start)
    if len(calls) < 2:
        return real(self, start, outcomes, chosen)
    self.group["p_floor_sim"][start : start + len(outcomes.ok)] = outcomes.p_floor
    os.killpg(os.getpgid(0), signal.SIGKILL)

DatasetWriter.write_resim = write_then_die
sys.argv = ["hangnet", *sys.argv[1:]]
main()
"""


def test_a_hard_killed_resim_resumes_to_the_uninterrupted_result(dataset, reference, tmp_path):
    out = copy_of(dataset, tmp_path)
    args = ["resim", str(out), "--k", str(K), "--sigma-mm", str(SIGMA_MM)]
    killed = subprocess.run([sys.executable, "-c", KILL_IN_SECOND_SHARD, *args],
                            start_new_session=True, capture_output=True)  # fmt: skip
    assert killed.returncode == -signal.SIGKILL, killed.stderr.decode()[-2000:]
    assert (redrops(out)["resim_status"] == 1).sum() == 8, "only the first shard should land"
    res = subprocess.run([sys.executable, "-m", "hangnet.cli", *args], capture_output=True,
                         text=True)  # fmt: skip
    assert res.returncode == 0, res.stderr
    for name, values in redrops(reference).items():
        np.testing.assert_array_equal(values, redrops(out)[name], err_msg=name)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--k", "0"], "--k must lie in 1..255"),
        (["--sigma-mm", "-1"], "--sigma-mm must be zero or positive"),
    ],
)
def test_bad_settings_are_one_line_errors(dataset, tmp_path, capsys, args, message):
    out = copy_of(dataset, tmp_path)
    code, _, err = run_cli(["resim", out, *args], capsys)
    assert code == 1 and message in err and err.count("\n") == 1
    assert "p_floor_sim" not in zarr.open_group(str(out), mode="r"), "nothing may be written"


def test_a_resume_with_another_k_or_sigma_names_the_key(reference, tmp_path, capsys):
    out = copy_of(reference, tmp_path)
    code, _, err = run_cli(["resim", out, "--k", "5", "--sigma-mm", str(SIGMA_MM)], capsys)
    assert code == 1 and "resim.k: 3 on disk vs 5 requested" in err
    code, _, err = run_cli(["resim", out, "--k", str(K), "--sigma-mm", "0.5"], capsys)
    assert code == 1 and "resim.sigma_mm: 2.0 on disk vs 0.5 requested" in err
    np.testing.assert_array_equal(redrops(out)["resim_ok"], redrops(reference)["resim_ok"])


def test_a_dataset_without_release_states_or_of_another_format_is_refused(dataset, tmp_path,
                                                                         capsys):  # fmt: skip
    no_verts = copy_of(dataset, tmp_path, "noverts.zarr")
    subprocess.run(["rm", "-r", str(no_verts / "verts_release")], check=True)
    code, _, err = run_cli(["resim", no_verts], capsys)
    assert code == 1 and "no verts_release" in err
    other = copy_of(dataset, tmp_path, "other.zarr")
    zarr.open_group(str(other), mode="r+").attrs["hangnet_format"] = 99
    code, _, err = run_cli(["resim", other], capsys)
    assert code == 1 and "format 99" in err
    for path in (no_verts, other):
        assert "p_floor_sim" not in zarr.open_group(str(path), mode="r")


def test_release_states_from_other_code_are_refused(dataset, tmp_path):
    """A re-run that does not give the stored garment must not be dropped as if it did."""
    out = copy_of(dataset, tmp_path)
    group = zarr.open_group(str(out), mode="r+")
    verts = group["verts_release"][:8]
    group["verts_release"][:8] = verts + np.float16(0.01)
    with pytest.raises(HangnetError, match="does not give the stored release states"):
        resim(out, K, SIGMA_MM, progress=False)
    assert (zarr.open_group(str(out), mode="r")["resim_status"][:] == 0).all()


def test_the_early_stop_never_decides_a_drop_that_ends_hanged():
    """Full paper drops: once the stop rule holds, the garment ends on the floor, and its
    reachable height never rises by the margin (energy the solver adds)."""
    import torch

    from hangnet.presets import preset
    from hangnet.sim.replicas import DECIDED_MARGIN_M, reachable_height
    from hangnet.sim.sampling import sample_seeds
    from hangnet.sim.solver import ClothState
    from hangnet.sim.trial import Simulator

    cfg = preset("paper-text")
    sim = Simulator(cfg)
    batch = sim.run(sample_seeds(11, np.arange(96)))
    ok = np.flatnonzero(batch.status == 1)
    state = ClothState.from_positions(batch.released[torch.as_tensor(ok)])
    mass = sim.solver.mass.double()
    weight = float(mass.sum()) * 9.81
    threshold = cfg.protocol.floor_threshold_m
    heights, below, com_z = [], [], []
    for _ in range(cfg.protocol.n_frames - 1):
        sim.solver.step_frame(state)
        heights.append(reachable_height(state, mass, weight))
        below.append((state.x[2].amax(0) < threshold).numpy())
        com_z.append(state.com()[:, 2].numpy())
    heights, below, com_z = map(np.array, (heights, below, com_z))  # [frames, trials]
    fired = below & (heights < threshold - DECIDED_MARGIN_M)
    hanged = batch.floor[ok] == 0
    assert hanged.any() and fired.any(0).sum() > len(ok) // 2
    assert not (fired.any(0) & hanged).any(), "the rule fired on a garment that ended hanged"
    later_max = np.maximum.accumulate(heights[::-1], 0)[::-1]
    rise = np.where(below, later_max - heights, 0.0).max()
    assert rise < DECIDED_MARGIN_M, f"h rose by {rise:.3f} m after the garment was below"
    later_com = np.maximum.accumulate(com_z[::-1], 0)[::-1]
    assert np.where(fired, later_com, 0.0).max() < threshold - DECIDED_MARGIN_M


def test_trajectories_keep_every_copy_to_the_end_with_the_same_outcomes(dataset, reference,
                                                                        tmp_path):  # fmt: skip
    """Without the early stop the outcomes are the same; zero noise has zero spread."""
    out = copy_of(dataset, tmp_path)
    resim(out, K, SIGMA_MM, progress=False, trajectories=True)
    np.testing.assert_array_equal(redrops(out)["p_floor_sim"], redrops(reference)["p_floor_sim"])
    group = zarr.open_group(str(out), mode="r")
    ok = group["status"][:] == 1
    mean, std = group["com_sim_mean"][:][ok], group["com_sim_std"][:][ok]
    assert mean.shape[1:] == (51, 3) and np.isfinite(mean).all()
    # The copies start within sigma of the stored release: their CoM's spread at
    # release is that of a mean of V noisy vertices, sigma / sqrt(V) (here V = 49).
    # std is over K copies (ddof 0), so its mean square is (K - 1) / K of the variance.
    spread = np.sqrt((std[:, 0] ** 2).mean() * K / (K - 1))
    assert spread == pytest.approx(SIGMA_MM / 1000 / 7, rel=0.2)
    np.testing.assert_allclose(mean[:, 0], group["com"][:][ok, 0], atol=3 * SIGMA_MM / 1000 / 7)
    assert (std[:, -1] > std[:, 0]).mean() > 0.5, "chaos: the copies spread as they fall"
    zero = copy_of(dataset, tmp_path, "zero.zarr")
    resim(zero, 2, 0.0, progress=False, trajectories=True)
    z = zarr.open_group(str(zero), mode="r")
    assert (z["com_sim_std"][:][ok] == 0).all()
    np.testing.assert_array_equal(z["com_sim_mean"][:][ok], group["com"][:][ok])


def test_the_agreement_of_re_drops_with_labels_matches_scikit_learn():
    from sklearn.metrics import f1_score, roc_auc_score

    from hangnet.data.scores import agreement

    rng = np.random.default_rng(0)
    floor = (rng.random(400) < 0.75).astype(np.uint8)
    p = np.clip(floor + rng.normal(0, 0.4, 400), 0, 1)
    p = (np.round(p * 8) / 8).astype(np.float32)  # K = 8 copies
    p[:5] = np.nan  # every copy failed
    a = agreement(floor, p)
    y, q = floor[5:], p[5:]
    assert a["samples"] == 395
    assert a["majority_auc"] == pytest.approx(roc_auc_score(y, q))
    assert a["majority_f1_floor"] == pytest.approx(f1_score(y, q > 0.5))
    assert a["majority_f1_hanged"] == pytest.approx(f1_score(1 - y, q <= 0.5))
    assert a["labels_kept"] == pytest.approx(np.mean(np.where(y == 1, q, 1 - q)))
    assert a["mixed"] == pytest.approx(np.mean((q > 0) & (q < 1)))


def test_the_one_roc_auc_and_class_scores_match_scikit_learn_on_tied_scores():
    """`data.scores` is the one ROC-AUC and F1 of `hangnet info` and of the reports
    (`eval.metrics`): on scores with many ties it gives scikit-learn's numbers."""
    from sklearn.metrics import precision_recall_fscore_support, roc_auc_score

    from hangnet.data.scores import class_scores, roc_auc

    rng = np.random.default_rng(1)
    for trial in range(300):
        n = int(rng.integers(2, 600))
        y = rng.random(n) < rng.uniform(0.05, 0.95)
        score = rng.random(n)
        if trial % 3:  # a few distinct values, as K copies give: ties within and across classes
            levels = int(rng.integers(1, 12))
            score = np.round(score * levels) / levels
        if trial % 5 == 0:
            score = score.astype(np.float32)
        if y.all() or not y.any():
            assert roc_auc(y, score) is None
            continue
        assert abs(roc_auc(y, score) - roc_auc_score(y, score)) <= 1e-12
        pred = score > 0.5
        precision, recall, f1, support = precision_recall_fscore_support(
            y, pred, labels=[False, True], zero_division=0
        )
        for c, (truth, said) in enumerate(((~y, ~pred), (y, pred))):
            got = class_scores(truth, said)
            assert (got["precision"], got["recall"], got["f1"], got["support"]) == (
                precision[c], recall[c], f1[c], support[c]
            )  # fmt: skip
