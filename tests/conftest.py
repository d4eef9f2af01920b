import os

import pytest
import torch

from hangnet.config import Config, GarmentConfig, GenerationConfig, ProtocolConfig, SolverConfig

# One thread: the generator runs each worker on one thread, and the tests
# check the same numbers.
torch.set_num_threads(1)


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Rest shapes are cached per session, never in the user's ~/.cache."""
    os.environ["HANGNET_CACHE"] = str(tmp_path_factory.mktemp("hangnet-cache"))


@pytest.fixture(autouse=True)
def _restore_threads():
    """Training sets torch's thread count (all cores by default); the suite runs on one."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def tiny_config(**update) -> Config:
    """A 7 x 7 towel in the paper's scene: seconds per dataset instead of minutes.

    Coarse time steps and a 3 s settle cap: these datasets test the generator
    (layout, determinism, resume), not the physics, which tests/test_physics.py
    checks with the paper's own settings.
    """
    cfg = Config(
        garment=GarmentConfig(width_m=0.3, height_m=0.3, resolution=(7, 7), mass_kg=0.05),
        solver=SolverConfig(substeps_per_frame=12, held_substeps_per_frame=24),
        protocol=ProtocolConfig(settle_max_s=3.0),
        generation=GenerationConfig(batch_size=8, chunk_size=8),
    )
    return cfg.model_copy(update=update)


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", help="also run the slow statistical tests")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow statistical test: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
