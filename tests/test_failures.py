"""The engine's failures: a garment that never gets static or that blows up fails alone,
is never labelled, and is counted; what the user splits and trains on excludes it."""

import numpy as np
import pytest
from conftest import tiny_config

from hangnet.config.trials import ProtocolConfig
from hangnet.data.dataset import Dataset
from hangnet.data.generate import generate
from hangnet.data.layout import NO_SPLIT
from hangnet.data.split import write_split
from hangnet.errors import HangnetError
from hangnet.sim.records import STATUS_FAILED, STATUS_OK
from hangnet.sim.sampling import sample_seeds
from hangnet.sim.trial import Simulator

N = 8


def test_garments_that_never_get_static_fail_and_are_counted(tmp_path):
    """A settle cap of 1/4 s: a flat towel swinging down from one vertex needs
    seconds to slow below 1 cm/s (its free fall alone reaches 1 m/s in 0.1 s),
    so no trial can be photographed static, and none may be labelled."""
    cfg = tiny_config(seed=2, protocol=ProtocolConfig(settle_max_s=0.25))
    out = tmp_path / "never-static.zarr"
    summary = generate(cfg, N, out, workers=1, progress=False)
    ds = Dataset(out)
    assert (ds.status == STATUS_FAILED).all()
    assert (ds["floor"] == 0).all()
    assert np.isinf(ds["settle_s"]).all()
    assert (summary.ok, summary.failed) == (0, N)
    with pytest.raises(HangnetError, match="no ok samples") as err:
        write_split(out)  # nothing to split: a clear error, not an empty split
    assert "\n" not in str(err.value)


def test_a_blown_up_garment_fails_alone():
    """A NaN vertex (what an exploded solve leaves) and a vertex flung 100 m off
    (its stiff edges pull it back metres per frame, far over 30 m/s) are
    flagged; the healthy garment beside them drops exactly as it does alone
    (the fused kernels keep trials independent, bit for bit)."""
    sim = Simulator(tiny_config())
    settled = sim.settle(np.array([0, 0, 0]), np.tile([0.5, 0.0, 1.5], (3, 1)))
    assert settled.settled.all()
    released = settled.positions.clone()
    released[1, 5, 0] = float("nan")
    released[2, 5, 2] += 100.0
    dropped = sim.drop(released)
    assert dropped.exploded.tolist() == [False, True, True]
    alone = sim.drop(released[:1])
    assert not alone.exploded[0]
    np.testing.assert_array_equal(dropped.com[0], alone.com[0])


def test_trials_over_the_speed_limit_fail_and_are_never_labelled():
    """With the blow-up limit below the speed a dropped garment reaches (about
    1.6 m/s after 0.17 s of free fall), every drop counts as exploded."""
    solver = tiny_config().solver.model_copy(update={"max_speed_m_s": 1.0})
    cfg = tiny_config(solver=solver)
    batch = Simulator(cfg).run(sample_seeds(7, np.arange(N)))
    assert (batch.status == STATUS_FAILED).all()
    assert (batch.floor == 0).all()


def test_failed_trials_stay_out_of_every_split(tmp_path):
    """Splits take ok trials only: a failed trial in train or test would teach or
    score a label that the physics never gave."""
    cfg = tiny_config(seed=4, protocol=ProtocolConfig(settle_max_s=2.0))
    out = tmp_path / "some-fail.zarr"
    generate(cfg, 24, out, workers=1, progress=False)
    status = Dataset(out).status
    assert (status == STATUS_FAILED).any() and (status == STATUS_OK).any()
    split = write_split(out, seed=0)
    assert (split[status == STATUS_FAILED] == NO_SPLIT).all()
    assert (split[status == STATUS_OK] != NO_SPLIT).all()
