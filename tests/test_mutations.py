"""The oracle tests of the env catch each deliberate bug of benchmarks/mutations.py (slow: 9 compiles)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_every_mutation_is_caught():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "mutations.py")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "caught 8/8" in proc.stdout
