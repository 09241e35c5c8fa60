"""The ibvs-gym benchmark (``make benchmark``).

At this stage: the analytic comparison. Every IBVS variant and PBVS servo the published cases (ViSP's
tutorial-ibvs-4pts starts, Chaumette's pure rotations about the optical axis) and a seeded sample of
random start poses in the kinematic simulator; the tables say whether each run converged or why not,
the iterations, the final error, the largest depth reached and the camera path length. The tables are
printed and written, with every run, to ``results/analytic/`` (markdown and JSON, written atomically).

Usage: ``.venv/bin/python agents/benchmark.py [--episodes 200] [--seed 0] [--out results/analytic]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers import IBVS, PBVS, AdaptiveGain
from ibvs_gym.geometry import se3
from ibvs_gym.sim import ServoResult, desired_features, run_servo, square_target

TARGET = square_target(0.2)
Z_STAR = 0.75
T_CD_O = se3.from_translation_thetau([0, 0, Z_STAR], [0, 0, 0])
CAMERA = PinholeCamera(fx=800, fy=800, cx=320, cy=240, width=640, height=480)


def controllers() -> dict[str, object]:
    """The analytic baselines, by the name the tables use."""
    return {
        "IBVS current": IBVS("current", 0.5),
        "IBVS desired": IBVS("desired", 0.5),
        "IBVS mean": IBVS("mean", 0.5),
        "IBVS mpj": IBVS("mpj", 0.5),
        "IBVS current adaptive": IBVS("current", AdaptiveGain(4.0, 0.4, 30.0)),
        "IBVS current continuous": IBVS("current", 0.5, continuous_start=4.0),
        "IBVS current DLS": IBVS("current", 0.5, damping=0.05),
        "PBVS camera": PBVS(TARGET, 0.5, translation="camera"),
        "PBVS object": PBVS(TARGET, 0.5, translation="object"),
    }


def published_cases() -> dict[str, np.ndarray]:
    """Named initial poses T_c_o, all servoed to T_cd_o = (0, 0, 0.75)."""
    rz = lambda deg: se3.from_translation_thetau([0, 0, Z_STAR], [0, 0, math.radians(deg)])  # noqa: E731
    return {
        "ViSP tutorial-ibvs-4pts": se3.from_translation_thetau([0.15, -0.1, 1.0], np.radians([10, -10, 50])),
        "ViSP tutorial, 2nd start": se3.from_translation_thetau([0.3, 0.3, 1.2], [0.349066, 0.349066, 1.5708]),
        "rotation 90 deg about z": rz(90),
        "rotation 170 deg about z": rz(170),
        "rotation 180 deg about z": rz(180),
    }


def random_starts(n: int, rng: np.random.Generator) -> np.ndarray:
    """Starts around the desired view: depth 0.5-1.5 m, lateral offset up to 0.2 m, rotation about
    the optical axis up to 90 deg and tilt up to 20 deg, kept only if the target is in the image."""
    xys, _ = desired_features(TARGET, T_CD_O)
    out = []
    while len(out) < n:
        t = np.r_[rng.uniform(-0.2, 0.2, 2), rng.uniform(0.5, 1.5)]
        w = np.r_[rng.uniform(-1, 1, 2) * math.radians(20), rng.uniform(-1, 1) * math.radians(90)]
        T = se3.from_translation_thetau(t, w)
        xy, z = desired_features(TARGET, T)
        if (z > 0.1).all() and CAMERA.in_view(CAMERA.to_pixels(xy), margin=5).all():
            out.append(T)
    del xys
    return np.array(out)


def wilson(k: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (scipy)."""
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


@dataclass
class Row:
    case: str
    controller: str
    reason: str
    iterations: int
    final_error: float
    max_depth: float
    path_length: float
    path_ratio: float

    @classmethod
    def of(cls, case: str, name: str, r: ServoResult) -> Row:
        ratio = r.path_length / r.straight_line if r.straight_line > 1e-9 else math.nan
        return cls(case, name, r.reason, r.iterations, r.final_error, r.max_depth, r.path_length, ratio)


def markdown(headers: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    line = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"  # noqa: E731
    return "\n".join([line(headers), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


def write_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and rename, so a crash never leaves half a results file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="IBVS/PBVS analytic benchmark")
    parser.add_argument("--episodes", type=int, default=200, help="random start poses (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")
    parser.add_argument("--out", type=Path, default=Path("results/analytic"), help="output folder")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    t0 = time.perf_counter()
    ctrls = controllers()

    case_rows = []
    for case, T in published_cases().items():
        for name, ctrl in ctrls.items():
            case_rows.append(Row.of(case, name, run_servo(ctrl, TARGET, T, T_CD_O, max_iterations=3000)))

    starts = random_starts(args.episodes, np.random.default_rng(args.seed))
    random_rows: dict[str, list[Row]] = {name: [] for name in ctrls}
    for i, T in enumerate(starts):
        for name, ctrl in ctrls.items():
            r = run_servo(ctrl, TARGET, T, T_CD_O, max_iterations=1500, camera=CAMERA)
            random_rows[name].append(Row.of(f"random {i}", name, r))

    fmt = lambda x, spec=".3g": "-" if not math.isfinite(x) else format(x, spec)  # noqa: E731
    table1 = markdown(
        ["case", "controller", "result", "iterations", "final ||e||^2", "max depth (m)", "path (m)"],
        [
            [
                r.case,
                r.controller,
                r.reason,
                str(r.iterations),
                fmt(r.final_error),
                fmt(r.max_depth),
                fmt(r.path_length),
            ]
            for r in case_rows
        ],
    )
    agg = []
    for name, rows in random_rows.items():
        ok = [r for r in rows if r.reason == "converged"]
        lo, hi = wilson(len(ok), len(rows))
        fails: dict[str, int] = {}
        for r in rows:
            if r.reason != "converged":
                fails[r.reason] = fails.get(r.reason, 0) + 1
        med = lambda xs: float(np.median(xs)) if xs else math.nan  # noqa: E731
        agg.append([
            name,
            f"{100 * len(ok) / len(rows):.1f} [{100 * lo:.1f}, {100 * hi:.1f}]",
            fmt(med([r.iterations for r in ok]), ".0f"),
            fmt(med([r.max_depth for r in ok])),
            fmt(med([r.path_ratio for r in ok])),
            ", ".join(f"{k} {v}" for k, v in sorted(fails.items())) or "-",
        ])  # fmt: skip
    table2 = markdown(
        [
            "controller",
            "success % [95% Wilson]",
            "median iterations",
            "median max depth (m)",
            "median path / straight",
            "failures",
        ],
        agg,
    )
    header = (
        f"# Analytic IBVS/PBVS benchmark\n\ncommit {git_commit()}, `agents/benchmark.py --episodes {args.episodes} "
        f"--seed {args.seed}`; kinematic camera, dt = 0.04 s, saturation 1 m/s and 90 deg/s, stop at "
        f"||s - s*||^2 < 1e-4.\n"
    )
    report = (
        f"{header}\n## Published cases (no field-of-view limit, as in ViSP's tutorial)\n\n{table1}\n\n"
        f"## {len(starts)} random starts (640x480 image, f = 800 px; leaving the image fails)\n\n{table2}\n"
    )
    print(report)
    write_atomic(args.out / "report.md", report)
    write_atomic(
        args.out / "runs.json",
        json.dumps(
            {
                "commit": git_commit(),
                "argv": sys.argv,
                "seed": args.seed,
                "published": [vars(r) for r in case_rows],
                "random": [vars(r) for rows in random_rows.values() for r in rows],
            },
            indent=1,
        ),
    )
    print(f"wrote {args.out}/report.md and runs.json in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
