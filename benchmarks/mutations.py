"""Mutation check of the env's sensor, plant and task tests: each deliberate bug must fail a test.

Each mutation is applied to a fresh copy of the package, and the oracle tests (``tests/test_sensor_task.py``,
``tests/test_plant.py``) run against the copy; a mutation is caught when they fail. The unmutated copy
must pass first. Prints one line per mutation and ``caught K/N``; exits 1 unless every one is caught.

Usage: ``.venv/bin/python benchmarks/mutations.py [--jobs 2]`` (also run by the slow test suite).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TESTS = ["tests/test_sensor_task.py", "tests/test_plant.py"]

#: (name, file, original text, mutated text): the eight bugs the seams issue found surviving the tests.
MUTATIONS = [
    ("latency ignored", "ibvs_gym/envs/plant.py", "        if lat > 0:\n", "        if False:\n"),
    ("pixel noise x10", "ibvs_gym/envs/sensor.py", "u += pixel_noise * normal(s, idx)", "u += 10.0 * pixel_noise * normal(s, idx)"),
    ("intrinsics error dropped", "ibvs_gym/envs/sensor.py", "self.k_true * (1.0 + e * (2 * u[:, :4] - 1))", "self.k_true * (1.0 + 0.0 * e * (2 * u[:, :4] - 1))"),
    ("dropout writes zeros instead of holding", "ibvs_gym/envs/sensor.py", "                visible[b, k] = 0.0\n                continue\n",
     "                visible[b, k] = 0.0\n                held_xy[b, k, 0] = 0.0\n                held_xy[b, k, 1] = 0.0\n                continue\n"),
    ("depth bias x2", "ibvs_gym/envs/sensor.py", "z_est = Z * (1.0 + depth_bias[b, k])", "z_est = Z * (1.0 + 2.0 * depth_bias[b, k])"),
    ("sin -> cos in the target motion", "ibvs_gym/envs/plant.py", "twist_amp[b, j] * math.sin(phase)", "twist_amp[b, j] * math.cos(phase)"),
    ("action-cost sign flipped", "ibvs_gym/envs/task.py", "terms[b, 3] = -action_cost * a2", "terms[b, 3] = action_cost * a2"),
    ("fov_critical upper border removed", "ibvs_gym/envs/scenarios.py",
     "ok &= (border >= self.border_px[0]) & (border <= self.border_px[1])", "ok &= border >= self.border_px[0]"),
]  # fmt: skip


def _copy(dest: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc")
    for part in ("ibvs_gym", "tests"):
        shutil.copytree(ROOT / part, dest / part, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")


def run(mutation: tuple[str, str, str, str] | None, base: Path) -> tuple[str, bool, str]:
    """Apply one mutation (None: none) to a copy and run the tests; (name, tests passed, last line)."""
    name = "unmutated" if mutation is None else mutation[0]
    dest = Path(tempfile.mkdtemp(dir=base))
    _copy(dest)
    if mutation is not None:
        path = dest / mutation[1]
        text = path.read_text()
        if text.count(mutation[2]) != 1:
            raise SystemExit(f"mutation {name!r}: its text is not found once in {mutation[1]} (update the script)")
        path.write_text(text.replace(mutation[2], mutation[3]))
    env = {**os.environ, "PYTHONPATH": str(dest), "NUMBA_CACHE_DIR": str(dest / ".numba")}
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *TESTS],
        cwd=dest, env=env, capture_output=True, text=True,
    )  # fmt: skip
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    return name, proc.returncode == 0, lines[-1] if lines else proc.stderr[-200:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2, help="mutations tested at once (default 2)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        name, ok, last = run(None, base)
        print(f"{name:45s} {'pass' if ok else 'FAIL'}: {last}")
        if not ok:
            print("the unmutated copy must pass the tests first")
            return 1
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            results = list(pool.map(lambda m: run(m, base), MUTATIONS))
    caught = 0
    for name, passed, last in results:
        caught += not passed
        print(f"{name:45s} {'SURVIVED' if passed else 'caught'}: {last}")
    print(f"caught {caught}/{len(MUTATIONS)}")
    return 0 if caught == len(MUTATIONS) else 1


if __name__ == "__main__":
    raise SystemExit(main())
