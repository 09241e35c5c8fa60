"""What the README's ``make test`` runs and how long it takes: the default test run (``pytest -m "not slow"``,
as the Makefile calls it) timed on this checkout, with its count of passed tests, and the count of the slow
tests that ``make test-slow`` adds (collected, not run). Its output is the README's generated block
``speed:tests``. The one test that checks every generated block is filled is left out of the timed run (it
cannot pass before this block exists), and the output says so.

Usage: ``.venv/bin/python benchmarks/test_time.py [--readme README.md]`` (``make readme-speed`` runs it;
about six minutes; nothing else should run on the machine meanwhile, its time is wall time).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from ibvs_gym._io import measuring_parser, print_and_record

ROOT = Path(__file__).resolve().parents[1]
#: pytest's last line: "979 passed, 21 deselected in 366.12s (0:06:06)"
SUMMARY = re.compile(r"^=*\s*(?P<passed>\d+) passed.*? in (?P<seconds>[0-9.]+)s", re.MULTILINE)
COLLECTED = re.compile(r"^(?P<n>\d+)(?:/\d+)? tests? collected", re.MULTILINE)


def pytest(*args: str) -> str:
    """pytest's output in this checkout (``-p no:cacheprovider``: the run leaves nothing behind)."""
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args],
        cwd=ROOT, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if proc.returncode != 0:
        raise SystemExit(f"pytest {' '.join(args)} failed ({proc.returncode}):\n{proc.stdout[-4000:]}")
    return proc.stdout


#: the test that needs this script's own block filled
SELF_CHECK = "tests/test_readme.py::test_every_generated_block_is_filled_and_names_its_commit"


def run() -> None:
    found = SUMMARY.search(pytest("-m", "not slow", "-q", "--deselect", SELF_CHECK))
    slow = COLLECTED.search(pytest("-m", "slow", "--collect-only", "-q"))
    if found is None or slow is None:
        raise SystemExit("pytest's summary line was not found")
    passed, seconds, cores = int(found["passed"]), float(found["seconds"]), len(os.sched_getaffinity(0))
    print(f"make test:       {passed:5d} tests passed in {seconds:6.1f} s on {cores} cores (and the check of the")
    print("                 generated blocks, which needs this one written, left out of the timed run)")
    print(f"make test-slow:  {int(slow['n']):5d} slow tests more (collected here, not run)")


def main() -> None:
    parser = measuring_parser(__doc__, "speed:tests")
    args = parser.parse_args()
    print_and_record(run, args.readme, "speed:tests")


if __name__ == "__main__":
    main()
