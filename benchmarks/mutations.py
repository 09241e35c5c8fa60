"""Mutation check of the oracle tests: each deliberate bug must fail a test.

Each mutation is applied to a fresh copy of the package, and the tests it names run against the copy (a
test file, optionally narrowed with ``-k``); a mutation is caught when they fail. The unmutated copy must
pass every named test first. The catalogue covers the env's sensor, plant and task (the seams issue's
eight), the feature types, the controllers and the arm (the house issue's: the seven mutations an audit
found surviving, and more written the same way: one plausible slip in a formula, a sign, a transpose, a
missing factor or state). Prints one line per mutation and ``caught K/N``; exits 1 below ``--require``.

Usage: ``.venv/bin/python benchmarks/mutations.py [--jobs 2] [--require 0.9]`` (also run by the slow tests).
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
ENV_TESTS = ("tests/test_sensor_task.py", "tests/test_plant.py")

#: (name, file, original text, mutated text, tests, -k expression or ""): a mutation replaces the text (found
#: exactly once) and is caught when the tests fail.
MUTATIONS = [
    # the env's sensor, plant and task
    ("latency ignored", "ibvs_gym/plants/actuator.py", "        if lat > 0:\n", "        if False:\n", ENV_TESTS, ""),
    ("pixel noise x10", "ibvs_gym/envs/sensor.py", "u += pixel_noise * normal(s, idx)", "u += 10.0 * pixel_noise * normal(s, idx)", ENV_TESTS, ""),
    ("intrinsics error dropped", "ibvs_gym/envs/sensor.py", "self.k_true * (1.0 + e * (2 * u[:, :4] - 1))", "self.k_true * (1.0 + 0.0 * e * (2 * u[:, :4] - 1))", ENV_TESTS, ""),
    ("dropout writes zeros instead of holding", "ibvs_gym/envs/sensor.py", "< dropout:\n                visible[b, k] = 0.0\n                continue\n",
     "< dropout:\n                visible[b, k] = 0.0\n                held_xy[b, k, 0] = 0.0\n                held_xy[b, k, 1] = 0.0\n                continue\n", ENV_TESTS, ""),
    # the assumption tiers' sensor sources (tests/test_assumption_tiers.py)
    ("lens distortion sign flipped", "ibvs_gym/envs/sensor.py", "f = 1.0 + k1 * (x * x + y * y)", "f = 1.0 - k1 * (x * x + y * y)",
     ("tests/test_assumption_tiers.py",), ""),
    ("occluder half as wide", "ibvs_gym/envs/sensor.py", "(v - oy) ** 2 < radius * radius", "(v - oy) ** 2 < 0.25 * radius * radius",
     ("tests/test_assumption_tiers.py",), ""),
    ("wrong correspondences never swap points", "ibvs_gym/envs/sensor.py", "< 0.5 and seen[other]", "< 0.0 and seen[other]",
     ("tests/test_assumption_tiers.py",), ""),
    ("measured Z* without the depth bias", "ibvs_gym/envs/sensor.py", "z_star[k] * (1.0 + depth_bias[b, k]) * (1.0 + noise)",
     "z_star[k] * (1.0 + noise)", ("tests/test_assumption_tiers.py",), ""),
    ("2 1/2 D on the model: L_vw's sign flipped", "ibvs_gym/controllers/pbvs.py", "r = e_v - np.stack(", "r = e_v + np.stack(",
     ("tests/test_hybrid.py",), "model_based"),
    ("depth bias x2", "ibvs_gym/envs/sensor.py", "z_est = Z * (1.0 + depth_bias[b, k])", "z_est = Z * (1.0 + 2.0 * depth_bias[b, k])", ENV_TESTS, ""),
    ("sin -> cos in the target motion", "ibvs_gym/plants/camera.py", "twist_amp[b, j] * math.sin(phase)", "twist_amp[b, j] * math.cos(phase)", ENV_TESTS, ""),
    ("action-cost sign flipped", "ibvs_gym/envs/task.py", "terms[b, 3] = -action_cost * a2", "terms[b, 3] = action_cost * a2", ENV_TESTS, ""),
    ("fov_critical upper border removed", "ibvs_gym/envs/scenarios.py",
     "ok &= (border >= self.border_px[0]) & (border <= self.border_px[1])", "ok &= border >= self.border_px[0]", ENV_TESTS, ""),
    # the feature types
    ("point matrix: -x -> x in the y row", "ibvs_gym/features/kernels.py", "vals1 = (0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x)",
     "vals1 = (0.0, -iz, y * iz, 1.0 + y * y, -x * y, x)", ("tests/test_features.py",), ""),
    ("line matrix: lambda_theta sign", "ibvs_gym/features/lines.py", "lam_theta = (A * si - B * co) / D", "lam_theta = (A * si + B * co) / D",
     ("tests/test_lines.py",), ""),
    ("ellipse: the negative-definite check dropped", "ibvs_gym/features/ellipses.py",
     "if ((a[..., 2] * a[..., 4] - a[..., 3] ** 2) <= 0).any() or (a[..., 2] <= 0).any():",
     "if ((a[..., 2] * a[..., 4] - a[..., 3] ** 2) <= 0).any():", ("tests/test_ellipses.py",), ""),
    ("moments: s_x, s_y normalised by a, not sqrt(a)", "ibvs_gym/features/moments.py",
     "K = (c1 * c1 + s1 * s1) * i3 * np.sqrt(i3) / np.sqrt(m[..., 0, 0])", "K = (c1 * c1 + s1 * s1) * i3 * np.sqrt(i3) / m[..., 0, 0]",
     ("tests/test_moments.py",), ""),
    ("moments: alpha without its half", "ibvs_gym/features/moments.py", "alpha = 0.5 * np.arctan2(2 * mu11, mu20 - mu02)",
     "alpha = np.arctan2(2 * mu11, mu20 - mu02)", ("tests/test_moments.py",), ""),
    ("luminance matrix: w_z term sign", "ibvs_gym/features/photometric.py", "(1 + x * x) * Ix + Iy * x * y, Iy * x - Ix * y], axis=-1)",
     "(1 + x * x) * Ix + Iy * x * y, Ix * y - Iy * x], axis=-1)", ("tests/test_photometric.py",), ""),
    ("stereo: the rig transform inverted", "ibvs_gym/features/stereo.py", 'point_interaction_matrix(p, z) @ se3.adjoint(as_array(T, "T_c_b"))',
     'point_interaction_matrix(p, z) @ se3.adjoint(se3.inverse(as_array(T, "T_c_b")))', ("tests/test_stereo.py",), ""),
    # the controllers
    ("adaptive gain: slope not divided by a", "ibvs_gym/controllers/kernels.py", "return a * math.exp(-slope0 * x / a) + gain_inf",
     "return a * math.exp(-slope0 * x) + gain_inf", ("tests/test_ibvs.py",), ""),
    ("least squares: damping not squared", "ibvs_gym/controllers/kernels.py", "    mu2 = damping * damping\n", "    mu2 = damping\n",
     ("tests/test_law.py", "tests/test_ibvs.py"), ""),
    ("PBVS: R t instead of R^T t", "ibvs_gym/controllers/pbvs.py", 'v = np.einsum("bji,bj->bi", T_cd_c[:, :3, :3], t)  # R^T t',
     'v = np.einsum("bij,bj->bi", T_cd_c[:, :3, :3], t)  # R^T t', ("tests/test_pbvs_sim.py",), ""),
    ("PnP: IPPE's orthogonality sign rule flipped", "ibvs_gym/controllers/pnp_kernels.py", "    if -c00 * c01 - c10 * c11 < 0.0:\n",
     "    if -c00 * c01 - c10 * c11 > 0.0:\n", ("tests/test_pnp_kernels.py",), ""),
    ("PnP: Gauss-Newton's rotation Jacobian sign", "ibvs_gym/controllers/pnp_kernels.py", "jac[k, 3] = qy * a2 - qz * a1",
     "jac[k, 3] = qz * a1 - qy * a2", ("tests/test_pnp_kernels.py",), ""),
    ("arm: a collision reported as a singularity", "ibvs_gym/arm/kernels.py", "    if contacts > 0:\n        return reasons[1]\n",
     "    if contacts > 0:\n        return reasons[2]\n", ("tests/test_arm.py",), "bit_for_bit"),
    ("QP: a constraint dropped at a positive multiplier", "ibvs_gym/controllers/qp_kernels.py",
     "if lam[w] < worst and lam[w] < -TOL * max(gs, 1e-300):", "if lam[w] > -worst and lam[w] > TOL * max(gs, 1e-300):",
     ("tests/test_qp_kernels.py",), ""),
    ("2 1/2 D: reference depth from the mean desired depth", "ibvs_gym/controllers/homography_kernels.py",
     "        z_ref = 1.0 / (coef[0] * mx + coef[1] * my + coef[2])\n", "        z_ref = z_star[b].mean()\n",
     ("tests/test_hybrid.py",), ""),
    ("homography law: e_w's first entry transposed", "ibvs_gym/controllers/homography.py",
     "e = np.r_[(H - np.eye(3)) @ m_star, A[2, 1], A[0, 2], A[1, 0]]", "e = np.r_[(H - np.eye(3)) @ m_star, A[1, 2], A[0, 2], A[1, 0]]",
     ("tests/test_homography_vs.py",), ""),
    ("partitioned: the mean matrix without its 1/2", "ibvs_gym/controllers/partitioned.py",
     "        return 0.5 * (point_interaction_matrix(pts, np.broadcast_to(z, (b, n))) + L_star)",
     "        return (point_interaction_matrix(pts, np.broadcast_to(z, (b, n))) + L_star)", ("tests/test_partitioned.py",), ""),
    ("QP: the x bounds divided by fy", "ibvs_gym/controllers/qp.py", "[[(m - c.cx) / c.fx, (c.width - m - c.cx) / c.fx],",
     "[[(m - c.cx) / c.fy, (c.width - m - c.cx) / c.fy],", ("tests/test_qp.py",), ""),
    ("tracking: the integral term without the gain", "ibvs_gym/controllers/tracking.py",
     'st["d"][seen & near] += self.integral_gain * self.gain * e[seen & near]', 'st["d"][seen & near] += self.integral_gain * e[seen & near]',
     ("tests/test_tracking.py",), ""),
    ("tracking: reset(mask) keeps the Kalman covariance", "ibvs_gym/controllers/tracking.py", '        st["P"][rows] = np.eye(2)\n', "",
     ("tests/test_tracking.py",), ""),
    ("second order: Kd = sqrt(Kp), under-damped", "ibvs_gym/controllers/second_order.py",
     "self.kd = 2.0 * math.sqrt(self.kp) if kd is None", "self.kd = math.sqrt(self.kp) if kd is None", ("tests/test_second_order.py",), ""),
    ("boundary: the margins' fx and fy swapped", "ibvs_gym/controllers/boundary.py",
     "self.d0 = np.array([self.margin_px / c.fx, self.margin_px / c.fy])", "self.d0 = np.array([self.margin_px / c.fy, self.margin_px / c.fx])",
     ("tests/test_boundary.py",), ""),
    # the arm
    ("eye-to-hand: T_o_e not inverted", "ibvs_gym/envs/arm_servo.py", "config = dataclasses.replace(config, T_o_e=se3.inverse(T_F_O))",
     "config = dataclasses.replace(config, T_o_e=T_F_O)", ("tests/test_arm.py",), "eye_to_hand"),
    ("arm DLS: damping not squared", "ibvs_gym/arm/kernels.py", "if not _cholesky_gram(J, damping * damping, L):",
     "if not _cholesky_gram(J, damping, L):", ("tests/test_arm.py",), "least_squares"),
    ("arm camera: principal point sign", "ibvs_gym/arm/scene.py", "eye.principal_pixel = [w / 2 - camera.cx, h / 2 - camera.cy]",
     "eye.principal_pixel = [camera.cx - w / 2, camera.cy - h / 2]", ("tests/test_arm.py",), "marker_centroids"),
    ("mink: the joint angles bounded, not the set points", "ibvs_gym/arm/plant.py",
     'self._mink.solve(d, twist_c, d.act if self.mode == "physics" else None)', "self._mink.solve(d, twist_c, None)",
     ("tests/test_arm.py",), "physics_mode and set_point"),
]  # fmt: skip


def _copy(dest: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc")
    for part in ("ibvs_gym", "tests"):
        shutil.copytree(ROOT / part, dest / part, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    for data in ("checkpoints", "configs"):  # read by the tests, never mutated: linked, not copied
        (dest / data).symlink_to(ROOT / data, target_is_directory=True)


def run(mutation: tuple[str, str, str, str, tuple[str, ...], str] | None, base: Path) -> tuple[str, bool, str]:
    """Apply one mutation (None: none, running every test the catalogue names) to a copy and run its tests;
    (name, tests passed, last line)."""
    name = "unmutated" if mutation is None else mutation[0]
    dest = Path(tempfile.mkdtemp(dir=base))
    _copy(dest)
    if mutation is None:
        tests = sorted({t for m in MUTATIONS for t in m[4]})
        select: list[str] = []
    else:
        path = dest / mutation[1]
        text = path.read_text()
        if text.count(mutation[2]) != 1:
            raise SystemExit(f"mutation {name!r}: its text is not found once in {mutation[1]} (update the script)")
        path.write_text(text.replace(mutation[2], mutation[3]))
        tests, select = list(mutation[4]), (["-k", mutation[5]] if mutation[5] else [])
    env = {**os.environ, "PYTHONPATH": str(dest), "NUMBA_CACHE_DIR": str(dest / ".numba")}
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-m", "not slow", *select, *tests],
        cwd=dest,
        env=env,
        capture_output=True,
        text=True,
    )
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    return name, proc.returncode == 0, lines[-1] if lines else proc.stderr[-200:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2, help="mutations tested at once (default 2)")
    parser.add_argument("--require", type=float, default=0.9, help="the share that must be caught (default 0.9)")
    parser.add_argument("--only", default="", help="run the mutations whose name contains this text")
    args = parser.parse_args(argv)
    chosen = [m for m in MUTATIONS if args.only in m[0]]
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        name, ok, last = run(None, base)
        print(f"{name:55s} {'pass' if ok else 'FAIL'}: {last}", flush=True)
        if not ok:
            print("the unmutated copy must pass the tests first")
            return 1
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            results = list(pool.map(lambda m: run(m, base), chosen))
    caught = 0
    for name, passed, last in results:
        caught += not passed
        print(f"{name:55s} {'SURVIVED' if passed else 'caught'}: {last}")
    print(f"caught {caught}/{len(chosen)}")
    return 0 if caught >= args.require * len(chosen) else 1


if __name__ == "__main__":
    raise SystemExit(main())
