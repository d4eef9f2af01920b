import os

import pytest
import torch

from hangnet.config import Config
from hangnet.presets import preset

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
    """The "tiny" preset (a 7 x 7 towel, coarse steps): seconds per dataset.

    These datasets test the generator (layout, determinism, resume), not the
    physics, which tests/test_physics.py checks with the paper's own settings.
    """
    return preset("tiny").model_copy(update=update)


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", help="also run the slow statistical tests")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow statistical test: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
