"""The oracle tests catch the deliberate bugs of benchmarks/mutations.py: the env's sensor, plant and task,
the feature types, the controllers and the arm (slow: a fresh copy and its numba compiles per mutation)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_at_least_nine_in_ten_of_thirty_mutations_are_caught():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import mutations

    assert len(mutations.MUTATIONS) >= 30
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "mutations.py")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    caught, total = map(int, re.search(r"caught (\d+)/(\d+)", proc.stdout).groups())
    assert total == len(mutations.MUTATIONS) and caught >= 0.9 * total, proc.stdout
