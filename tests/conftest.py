import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture
def benchmark_cli():
    """agents/benchmark.py as a module (registered in sys.modules, as its dataclasses need)."""
    if "ibvs_benchmark_cli" not in sys.modules:
        spec = importlib.util.spec_from_file_location("ibvs_benchmark_cli", ROOT / "agents" / "benchmark.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["ibvs_benchmark_cli"] = module
        spec.loader.exec_module(module)
    return sys.modules["ibvs_benchmark_cli"]
