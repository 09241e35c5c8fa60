import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_the_session_folder(tmp_path_factory):
    """stable-baselines3 makes a log folder for every model.learn() without a logger (/tmp/SB3-<date> unless
    SB3_LOGDIR says where): the tests' go into their own session folder, which pytest cleans up."""
    os.environ.setdefault("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3")))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)
