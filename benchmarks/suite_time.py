"""Wall time of ``make benchmark``'s default suite on a fresh clone, of ``--quick`` and, with ``--full``, of the
full suite (issue 23's targets: <= 180 s, <= 30 s and <= 600 s on 2 cores, the venv already built).

A fresh clone is what a user has after ``git clone`` and set-up: this checkout's commit cloned into a
temporary folder, run with this interpreter (the venv) and an empty numba cache, so that the kernels are
compiled on the way as they would be. The default suite runs first (its time includes the compiling);
``--quick`` runs after it in the same clone, on the cache the first run filled (a user's second command),
and ``--full``'s ``--parts all`` (``make benchmark-full``) after that.
Each time is the benchmark CLI's own line ("wrote ... in N s ..."), which prints the parts' times too.

Usage: ``.venv/bin/python benchmarks/suite_time.py [--full] [--readme README.md]`` (``make speed-suite``;
about four minutes, fourteen with ``--full``; nothing else should run on the machine meanwhile, its time is
wall time).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from ibvs_gym._io import git_commit, measuring_parser, print_and_record

ROOT = Path(__file__).resolve().parents[1]
#: issue 23's targets, seconds
DEFAULT_TARGET, QUICK_TARGET, FULL_TARGET = 180.0, 30.0, 600.0
LINE = re.compile(r"^wrote .* in (?P<seconds>[0-9.]+) s on .*$", re.MULTILINE)


def timed_run(clone: Path, cache: Path, *args: str) -> tuple[float, str]:
    """(seconds, the CLI's timing line) of ``agents/benchmark.py ARGS`` in ``clone``."""
    env = {**os.environ, "PYTHONPATH": str(clone), "NUMBA_CACHE_DIR": str(cache)}
    env.pop("IBVS_GYM_COMMIT", None)  # the clone's results name the clone's commit
    proc = subprocess.run(
        [sys.executable, "agents/benchmark.py", *args], cwd=clone, env=env, capture_output=True, text=True, check=False
    )
    found = LINE.search(proc.stderr)
    if proc.returncode != 0 or found is None:
        raise SystemExit(f"agents/benchmark.py {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    return float(found["seconds"]), found[0]


def run(full: bool = False) -> None:
    commit = git_commit()
    if commit.endswith("-dirty"):
        raise SystemExit("the checkout has changes: a fresh clone would not run them; commit first")
    with tempfile.TemporaryDirectory() as tmp:
        clone, cache = Path(tmp) / "clone", Path(tmp) / "numba"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        subprocess.run(["git", "checkout", "-q", commit.split("-")[0]], cwd=clone, check=True)
        default, default_line = timed_run(clone, cache, "--out", str(Path(tmp) / "results"))
        quick, quick_line = timed_run(clone, cache, "--quick", "--out", str(Path(tmp) / "results-quick"))
        rows = [("default suite", default, DEFAULT_TARGET), ("--quick", quick, QUICK_TARGET)]
        if full:
            seconds, full_line = timed_run(clone, cache, "--parts", "all", "--out", str(Path(tmp) / "results-full"))
            rows.append(("full suite", seconds, FULL_TARGET))
    print(f"fresh clone of {commit}, an empty numba cache, {len(os.sched_getaffinity(0))} cores\n")
    print(f"make benchmark (default suite): {default_line}")
    print(f"--quick, after it:              {quick_line}")
    if full:
        print(f"--parts all, after it:          {full_line}")
    print()
    for name, seconds, target in rows:
        verdict = "met" if seconds <= target else "not met"
        print(f"{name + ':':16} {seconds:6.1f} s   {seconds / target:.2f} of the target <= {target:.0f} s ({verdict})")


def main() -> None:
    parser = measuring_parser(__doc__, "speed:suite")
    parser.add_argument("--full", action="store_true", help="also time the full suite (--parts all) after --quick")
    args = parser.parse_args()
    print_and_record(lambda: run(args.full), args.readme, "speed:suite")


if __name__ == "__main__":
    main()
