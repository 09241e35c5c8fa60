"""ViSP 3.5.0's own closed IBVS loop in C++ (``benchmarks/visp/ibvs_loop.cpp``), built against libvisp-dev.

``benchmarks/speed.py`` times it beside ibvs-gym's B = 1 loop in the same run, and ``tests/test_visp_cpp.py``
compares the twists of the two loops iteration by iteration. The program is built on first use (and
rebuilt when its source changes) into ``benchmarks/visp/build/`` with the compiler flags that
``pkg-config visp`` gives; where ViSP is not installed, ``available()`` says why.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).resolve().parent / "visp" / "ibvs_loop.cpp"
BINARY = SOURCE.parent / "build" / "ibvs_loop"


def available() -> str | None:
    """None when the C++ loop can be built here, else the reason it cannot."""
    if shutil.which("pkg-config") is None:
        return "pkg-config is not installed"
    if subprocess.run(["pkg-config", "--exists", "visp"], check=False).returncode != 0:
        return "ViSP is not installed (Debian: apt-get install libvisp-dev)"
    if shutil.which("c++") is None:
        return "no C++ compiler (c++)"
    return None


def build() -> Path:
    """The built program, compiled when missing or older than its source.

    Raises:
        RuntimeError: with the reason when ViSP or a compiler is missing, or the compiler's message.
    """
    why = available()
    if why is not None:
        raise RuntimeError(why)
    if BINARY.exists() and BINARY.stat().st_mtime >= SOURCE.stat().st_mtime:
        return BINARY
    flags = subprocess.run(["pkg-config", "--cflags", "--libs", "visp"], capture_output=True, text=True, check=True)
    BINARY.parent.mkdir(exist_ok=True)
    partial = BINARY.with_name(BINARY.name + ".partial")
    proc = subprocess.run(
        ["c++", "-O2", str(SOURCE), "-o", str(partial), *flags.stdout.split()], capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise RuntimeError(f"building {SOURCE.name} failed:\n{proc.stderr}")
    partial.replace(BINARY)  # a killed build leaves no half-written program behind
    return BINARY


def seconds_per_iteration(iterations: int, repeats: int) -> float:
    """The best seconds per closed-loop iteration of ViSP's loop over ``repeats`` runs."""
    out = subprocess.run([str(build()), str(iterations), str(repeats)], capture_output=True, text=True, check=True)
    return float(out.stdout.split()[0])


def trace(iterations: int) -> np.ndarray:
    """(iterations, 6) the twists ViSP's loop commands from tutorial-ibvs-4pts's start."""
    out = subprocess.run([str(build()), "trace", str(iterations)], capture_output=True, text=True, check=True)
    return np.array([[float(v) for v in line.split()] for line in out.stdout.splitlines()])
