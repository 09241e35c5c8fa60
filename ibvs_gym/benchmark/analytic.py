"""Part 1, ``analytic``: every baseline with an analytic-part controller servoes ViSP's published cases
and random starts in the kinematic simulator."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibvs_gym._io import git_commit, write_text
from ibvs_gym.baselines import BASELINES, VISP_TUTORIAL_GAIN
from ibvs_gym.benchmark.common import fmt, markdown, median
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.evaluation import wilson
from ibvs_gym.geometry import se3
from ibvs_gym.sim import ServoResult, desired_features, run_servo_batch, square_target

TARGET = square_target(0.2)


Z_STAR = 0.75


T_CD_O = se3.from_translation_thetau([0, 0, Z_STAR], [0, 0, 0])


CAMERA = PinholeCamera(fx=800, fy=800, cx=320, cy=240, width=640, height=480)


def controllers() -> dict[str, object]:
    """Every registered baseline whose law has an analytic-part controller, by the name the tables use;
    the constant gains at ViSP's tutorial lambda (see ``ibvs_gym.baselines``)."""
    return {
        name: b.controller(TARGET, gain=VISP_TUTORIAL_GAIN if isinstance(b.gain, float) else None)
        for name, b in BASELINES.items()
        if b.law.controller is not None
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
        **canonical_tasks(),
    }


def canonical_tasks() -> dict[str, np.ndarray]:
    """Gans, Corke & Hutchinson's four canonical tasks (ICRA 2002) as initial poses T_c_o: the camera
    starts moved from the desired pose by a rotation about its optical axis, a translation back along
    it, a rotation about its y axis (an axis parallel to the image plane: the target leaves the image
    sideways), and all of them together."""

    def start(T_cd_c: np.ndarray) -> np.ndarray:  # the camera start in the desired camera frame
        return se3.inverse(T_cd_c) @ T_CD_O

    rot = lambda w: se3.from_translation_thetau([0, 0, 0], np.radians(w))  # noqa: E731
    return {
        "Gans 1: optical-axis rotation 160 deg": start(rot([0, 0, 160])),
        "Gans 2: optical-axis translation, 0.75 m back": start(se3.from_translation_thetau([0, 0, -0.75], [0, 0, 0])),
        "Gans 3: rotation 30 deg about the y axis": start(rot([0, 30, 0])),
        "Gans 4: combined": start(
            se3.from_translation_thetau([0.1, -0.05, -0.3], [0, 0, 0])
            @ rot([0, 0, 120])
            @ rot([15, 0, 0])
            @ rot([0, -10, 0])
        ),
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


def servo_rows(name: str, case_names: list[str], starts: np.ndarray, max_iterations: int, in_image: bool) -> list[Row]:
    """One controller's rows: all ``starts`` in one batched loop (equal to one run_servo each), with the
    image's bounds (``in_image``) or without them (a job of the benchmark's Runner)."""
    ctrl = controllers()[name]
    camera = CAMERA if in_image else None
    results = run_servo_batch(ctrl, TARGET, starts, T_CD_O, max_iterations=max_iterations, camera=camera)
    return [Row.of(case, name, r) for case, r in zip(case_names, results, strict=True)]


def analytic_part(episodes: int, seed: int, out: Path, runner: Runner | None = None) -> str:
    """The kinematic comparison of the analytic controllers; returns the markdown report. ``runner``: where
    each controller's runs go (default: here, one after the other)."""
    names = list(controllers())
    cases = published_cases()
    starts = random_starts(episodes, np.random.default_rng(seed))
    randoms = [f"random {i}" for i in range(len(starts))]
    jobs = [(n, list(cases), np.stack(list(cases.values())), 3000, False) for n in names]
    jobs += [(n, randoms, starts, 1500, True) for n in names]
    labels = [f"{n} on the published cases" for n in names] + [f"{n} on the random starts" for n in names]
    rows = (runner or Runner()).map(servo_rows, jobs, "analytic part", labels)
    by_controller = dict(zip(names, rows[: len(names)], strict=True))
    case_rows = [by_controller[name][i] for i in range(len(cases)) for name in names]
    random_rows: dict[str, list[Row]] = dict(zip(names, rows[len(names) :], strict=True))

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
        agg.append(
            [
                name,
                f"{100 * len(ok) / len(rows):.1f} [{100 * lo:.1f}, {100 * hi:.1f}]",
                fmt(median([r.iterations for r in ok]), ".0f"),
                fmt(median([r.max_depth for r in ok])),
                fmt(median([r.path_ratio for r in ok])),
                ", ".join(f"{k} {v}" for k, v in sorted(fails.items())) or "-",
            ]
        )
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
        f"# Analytic IBVS/PBVS benchmark\n\ncommit {git_commit()}, `agents/benchmark.py --episodes {episodes} "
        f"--seed {seed}`; kinematic camera, dt = 0.04 s, saturation 1 m/s and 90 deg/s, stop at "
        f"||s - s*||^2 < 1e-4.\n"
    )
    report = (
        f"{header}\n## Published cases and Gans et al.'s canonical tasks (no field-of-view limit, as in ViSP's "
        f"tutorial)\n\n{table1}\n\n"
        f"## {len(starts)} random starts (640x480 image, f = 800 px; leaving the image fails)\n\n{table2}\n"
    )
    print(report, flush=True)  # before anything is written: a failed write loses no result
    write_text(out / "analytic" / "report.md", report)
    payload = {
        "commit": git_commit(),
        "argv": sys.argv,
        "seed": seed,
        "published": [vars(r) for r in case_rows],
        "random": [vars(r) for rows in random_rows.values() for r in rows],
    }
    write_text(out / "analytic" / "runs.json", json.dumps(payload, indent=1))
    return report
