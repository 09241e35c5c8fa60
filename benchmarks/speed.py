"""Speed of one closed-loop IBVS iteration, measured side by side in one run.

One iteration = project the 4 target points, build the interaction matrix, evaluate the control law,
integrate the camera pose (ViSP's tutorial-ibvs-4pts case). Timed:

- ibvs-gym single: ``KinematicSim.observe`` + ``IBVS.control`` + ``KinematicSim.step`` with B = 1;
- ibvs-gym batched: the same calls on B = 1024 cameras at once (iterations/s counts camera-steps);
- a plain numpy reference loop (what one writes first: ``np.linalg.pinv``, a numpy exponential),
  single and batched;
- machinevision-toolbox-python's ``IBVS.step()`` on the same case (the RVC3 book's code);
- ViSP 3.5.0's own loop in C++ (``benchmarks/visp/ibvs_loop.cpp``: ``vpPoint::track``, ``vpFeatureBuilder``,
  ``vpServo::computeControlLaw``, ``vpSimulatorCamera::setVelocity``), built against libvisp-dev when it
  is installed (``benchmarks/visp_cpp.py``), else the table says why it is missing.

Each figure is the best of several repeats (the machine is shared: the minimum is the least noisy
estimate of the cost). Ratios are computed from numbers measured in this run only.

Targets: >= 10x faster than machinevision-toolbox's step, >= 300 k iterations/s batched (issue 2), and
the single loop at most ViSP's C++ time per iteration (issue 23).

A second table times the control step alone of every registered baseline controller on B = 1024
cameras, per camera, next to plain IBVS's (issue 11: none more than 10x slower without a stated reason).

A third times what a fresh clone pays once: each controller's first call (and the env's first reset and
step) in a new process whose numba cache is empty, so that it compiles its kernels; a law's figure also
holds the kernels it is first to need (the earlier laws' shared ones are compiled by then).

Usage: ``.venv/bin/python benchmarks/speed.py [--repeats 5]`` (also ``make speed``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import visp_cpp

from ibvs_gym import baselines
from ibvs_gym._io import measuring_parser, print_and_record
from ibvs_gym.controllers import IBVS
from ibvs_gym.geometry import se3
from ibvs_gym.sim import KinematicSim, desired_features, square_target

TARGET = square_target(0.2)
T_CD_O = se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0])
T_C_O = se3.from_translation_thetau([0.15, -0.1, 1.0], np.radians([10.0, -10.0, 50.0]))
DT = 0.04


def best_time(make_step: Callable[[], Callable[[], None]], iterations: int, repeats: int) -> float:
    """Best seconds per call of a freshly made step function over ``repeats`` runs."""
    best = np.inf
    for _ in range(repeats):
        step = make_step()
        step()  # warm-up (and compilation)
        t0 = time.perf_counter()
        for _ in range(iterations):
            step()
        best = min(best, (time.perf_counter() - t0) / iterations)
    return best


def ibvs_gym_loop(batch: int) -> Callable[[], None]:
    sim = KinematicSim(TARGET, dt=DT)
    sim.reset(np.broadcast_to(T_C_O, (batch, 4, 4)))
    xys, zs = desired_features(TARGET, T_CD_O)
    ctrl = IBVS("current", 0.5)
    if batch == 1:

        def step() -> None:
            xy, z = sim.observe()
            sim.step(ctrl.control(xy[0], z[0], xys, zs)[None])
    else:

        def step() -> None:
            xy, z = sim.observe()
            sim.step(ctrl.control(xy, z, xys, zs))

    return step


# --- the plain numpy reference: the textbook loop written directly ---------------------------
def _np_skew(w: np.ndarray) -> np.ndarray:
    z = np.zeros(w.shape[:-1])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def _np_se3_exp(xi: np.ndarray) -> np.ndarray:
    w, v = xi[..., 3:], xi[..., :3]
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    W = _np_skew(w)
    W2 = W @ W
    a = np.where(th > 1e-8, np.sin(th) / np.where(th > 0, th, 1), 1.0)
    b = np.where(th > 1e-8, (1 - np.cos(th)) / np.where(th > 0, th**2, 1), 0.5)
    c = np.where(th > 1e-8, (th - np.sin(th)) / np.where(th > 0, th**3, 1), 1 / 6)
    eye = np.eye(3)
    T = np.zeros((*xi.shape[:-1], 4, 4))
    T[..., :3, :3] = eye + a * W + b * W2
    T[..., :3, 3] = ((eye + b * W + c * W2) @ v[..., None])[..., 0]
    T[..., 3, 3] = 1
    return T


def numpy_reference_loop(batch: int) -> Callable[[], None]:
    P = np.c_[TARGET, np.ones(4)].T  # (4, N) homogeneous
    s_star = desired_features(TARGET, T_CD_O)[0].reshape(-1)
    T_w_o = np.broadcast_to(T_C_O, (batch, 4, 4)).copy()
    state = {"T_w_c": np.broadcast_to(np.eye(4), (batch, 4, 4)).copy()}

    def step() -> None:
        T_c_o = np.linalg.inv(state["T_w_c"]) @ T_w_o
        Pc = T_c_o @ P
        Z = Pc[:, 2]
        x, y = Pc[:, 0] / Z, Pc[:, 1] / Z
        zero = np.zeros_like(x)
        Lx = np.stack([-1 / Z, zero, x / Z, x * y, -(1 + x * x), y], -1)
        Ly = np.stack([zero, -1 / Z, y / Z, 1 + y * y, -x * y, -x], -1)
        L = np.stack([Lx, Ly], -2).reshape(batch, -1, 6)
        e = np.stack([x, y], -1).reshape(batch, -1) - s_star
        v = -0.5 * (np.linalg.pinv(L, rcond=1e-6) @ e[..., None])[..., 0]
        scale = np.minimum(
            1.0, np.min(np.r_[1.0, np.pi / 2] / np.maximum(np.abs(v).reshape(batch, 2, 3).max(-1), 1e-300), axis=-1)
        )
        state["T_w_c"] = state["T_w_c"] @ _np_se3_exp(v * scale[:, None] * DT)

    return step


def mvtb_loop() -> Callable[[], None]:
    from machinevisiontoolbox import IBVS as MvtbIBVS
    from machinevisiontoolbox import CentralCamera
    from spatialmath import SE3

    camera = CentralCamera(f=0.008, rho=1e-5, imagesize=(640, 480), pose=SE3(se3.inverse(T_C_O), check=False))
    ibvs = MvtbIBVS(
        camera, P=TARGET.T, pose_d=SE3(se3.inverse(T_CD_O), check=False), lmbda=0.5, graphics=False, eterm=0.0
    )
    ibvs.init()
    t = {"k": 0}

    def step() -> None:
        ibvs.step(t["k"])
        t["k"] += 1
        if t["k"] % 100 == 0:  # keep it near the start of the servo, where the work is the same
            ibvs.init()

    return step


#: Why a controller may cost more than 10x plain IBVS's step (issue 11 asks for the reason); none does today.
SLOW_REASONS: dict[str, str] = {}


def controller_steps(repeats: int, batch: int = 1024) -> list[tuple[str, float]]:
    """(baseline name, seconds per camera) of ``control`` alone on ``batch`` cameras around the goal."""
    rng = np.random.default_rng(0)
    starts = [
        se3.from_translation_thetau(
            [*rng.uniform(-0.1, 0.1, 2), rng.uniform(0.6, 1.2)], [*rng.uniform(-0.2, 0.2, 2), rng.uniform(-2, 2)]
        )
        for _ in range(batch)
    ]
    views = [desired_features(TARGET, T) for T in starts]
    xy, z = np.stack([v[0] for v in views]), np.stack([v[1] for v in views])
    xys, zs = desired_features(TARGET, T_CD_O)
    out = []
    for name in [n for n, b in baselines.BASELINES.items() if b.law.controller is not None]:
        ctrl = baselines.controller(name, TARGET)

        def make(ctrl=ctrl) -> Callable[[], None]:
            return lambda: ctrl.control(xy, z, np.broadcast_to(xys, xy.shape), zs, t=0.0)

        out.append((name, best_time(make, 5, repeats) / batch))
    return out


def first_calls() -> dict[str, float]:
    """Seconds of each controller's first ``control`` call (B = 64), then of PointServo's first vector reset
    and step: in a process with an empty numba cache, its compile time (``compile_times``)."""
    import ibvs_gym.envs as envs

    rng = np.random.default_rng(0)
    starts = [se3.from_translation_thetau([*rng.uniform(-0.1, 0.1, 2), 0.9], [0.1, -0.1, 1.0]) for _ in range(64)]
    views = [desired_features(TARGET, T) for T in starts]
    xy, z = np.stack([v[0] for v in views]), np.stack([v[1] for v in views])
    xys, zs = desired_features(TARGET, T_CD_O)
    out = {}
    for name in [n for n, b in baselines.BASELINES.items() if b.law.controller is not None]:
        ctrl = baselines.controller(name, TARGET)
        t0 = time.perf_counter()
        ctrl.control(xy, z, np.broadcast_to(xys, xy.shape), zs, t=0.0)
        out[name] = time.perf_counter() - t0
    t0 = time.perf_counter()
    venv = envs.PointServoVectorEnv(64, tier="noisy")
    venv.reset(seed=0)
    venv.step(np.zeros((64, 6)))
    out["PointServo-v0 vector env: reset + step"] = time.perf_counter() - t0
    return out


def compile_times() -> dict[str, float]:
    """``first_calls`` in a new process with an empty numba cache (NUMBA_CACHE_DIR a new folder)."""
    with tempfile.TemporaryDirectory() as cache:
        proc = subprocess.run(
            [sys.executable, __file__, "--first-calls"],
            env={**os.environ, "NUMBA_CACHE_DIR": cache},
            capture_output=True,
            text=True,
            check=False,
        )
    if proc.returncode != 0:
        raise SystemExit(f"the first-call run failed:\n{proc.stderr}")
    times: dict[str, float] = json.loads(proc.stdout.strip().splitlines()[-1])
    return times


def main() -> None:
    if sys.argv[1:] == ["--first-calls"]:  # the child of compile_times
        print(json.dumps(first_calls()))
        return
    parser = measuring_parser(__doc__, "speed:core")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print_and_record(lambda: run(args), args.readme, "speed:core")


def run(args: argparse.Namespace) -> None:
    """Measure and print (see the module docstring)."""
    r = args.repeats
    rows = []
    # the single loop and ViSP's take turns, five rounds: the machine's slow spells (seconds long, on a
    # shared VM) fall on both, and each side's best over all rounds is kept
    visp_missing = visp_cpp.available()
    singles, visps = [], []
    for _ in range(5):
        singles.append(best_time(lambda: ibvs_gym_loop(1), 3000, r))
        if not visp_missing:
            visps.append(visp_cpp.seconds_per_iteration(3000, r))
    single, visp = min(singles), (min(visps) if visps else None)
    batched = best_time(lambda: ibvs_gym_loop(1024), 30, r) / 1024
    ref_single = best_time(lambda: numpy_reference_loop(1), 1000, r)
    ref_batched = best_time(lambda: numpy_reference_loop(1024), 10, r) / 1024
    try:
        mvtb = best_time(mvtb_loop, 300, r)
    except ImportError as exc:  # the bench extra is installed by `make`; say so rather than guess
        raise SystemExit(f"machinevision-toolbox-python is needed for the side-by-side: {exc}") from exc
    rows = [
        ("ibvs-gym single (B=1)", single),
        ("ibvs-gym batched (B=1024), per camera", batched),
        ("numpy reference single", ref_single),
        ("numpy reference batched (B=1024), per camera", ref_batched),
        ("machinevision-toolbox IBVS.step()", mvtb),
    ]
    if visp is not None:
        rows.append(("ViSP 3.5.0 C++ (benchmarks/visp/ibvs_loop.cpp)", visp))
    print(f"one closed-loop IBVS iteration, 4 points, best of {r} repeats\n")
    print(f"| {'loop':46} | {'us/iteration':>12} | {'iterations/s':>13} |")
    print(f"|{'-' * 48}|{'-' * 14}|{'-' * 15}|")
    for name, sec in rows:
        print(f"| {name:46} | {sec * 1e6:12.2f} | {1 / sec:13,.0f} |")
    print()
    if visp is None:
        print(f"single vs ViSP 3.5.0 C++:         not measured ({visp_missing})")
    else:
        print(f"single vs ViSP 3.5.0 C++:         {single / visp:6.2f}x ViSP's time   (target <= 1.00)")
    print(f"single vs machinevision-toolbox:  {mvtb / single:6.1f}x faster   (target >= 10x)")
    print(f"single vs numpy reference:        {ref_single / single:6.1f}x faster")
    print(f"batched vs numpy reference:       {ref_batched / batched:6.1f}x faster")
    print(f"batched throughput:               {1 / batched:,.0f} iterations/s   (target >= 300,000)")
    steps = controller_steps(r)
    ibvs = dict(steps)["IBVS current"]
    print(f"\nthe control step alone, B = 1024 cameras, per camera, best of {r} repeats\n")
    print(f"| {'controller':26} | {'us/camera':>9} | {'x IBVS current':>14} | reason if > 10x |")
    print(f"|{'-' * 28}|{'-' * 11}|{'-' * 16}|-----------------|")
    for name, sec in steps:
        ratio = sec / ibvs
        reason = next((why for key, why in SLOW_REASONS.items() if name.startswith(key)), "") if ratio > 10 else ""
        print(f"| {name:26} | {sec * 1e6:9.2f} | {ratio:14.1f} | {reason or '-'} |")
    first = compile_times()
    print("\nfirst call in a new process with an empty numba cache (a fresh clone's one-time compile), B = 64\n")
    print(f"| {'call':40} | {'s':>6} |")
    print(f"|{'-' * 42}|{'-' * 8}|")
    for name, sec in first.items():
        print(f"| {name:40} | {sec:6.2f} |")
    print(f"| {'total':40} | {sum(first.values()):6.2f} |")


if __name__ == "__main__":
    main()
