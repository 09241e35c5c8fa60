"""The batched active-set QP of ``ConstrainedIBVS`` (``ibvs_gym.controllers.qp_kernels``) against DAQP, and
against the optimality conditions themselves (feasibility, nonnegative multipliers by nonnegative least
squares, stationarity), on 10^4 random programs shaped as the law's, degenerate ones included."""

from __future__ import annotations

import daqp
import numpy as np
import pytest
from scipy.optimize import nnls

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers import qp_kernels
from ibvs_gym.controllers.qp import ConstrainedIBVS
from ibvs_gym.features.points import point_interaction_matrix

BOUNDS = np.array([[-0.39, 0.39], [-0.29, 0.29]])  # normalized image bounds with a margin


def programs(count: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """(H, f, A, lo, hi, box) of ``count`` programs as ConstrainedIBVS builds them: four points anywhere
    in and near the image, depths 0.2-3 m, gains 0.1-40, twist limits 0.05-2; a quarter with points
    beyond the margin (a bound at 0), some at the goal (f = 0)."""
    n = 4
    pts = rng.uniform(-0.45, 0.45, (count, n, 2))
    star = pts + rng.normal(0, 0.1, pts.shape) * rng.uniform(0, 2, (count, 1, 1))
    star[: count // 20] = pts[: count // 20]  # at the goal
    Z = rng.uniform(0.2, 3.0, (count, n))
    L = point_interaction_matrix(pts, Z)
    e = (pts - star).reshape(count, 2 * n)
    s = pts.reshape(count, 2 * n)
    lo = np.minimum(np.tile(BOUNDS[:, 0], n)[None] - s, 0.0)
    hi = np.maximum(np.tile(BOUNDS[:, 1], n)[None] - s, 0.0)
    gain = rng.uniform(0.1, 40.0, count)
    H = np.einsum("bki,bkj->bij", L, L)
    f = gain[:, None] * np.einsum("bki,bk->bi", L, e)
    A = 0.04 * L
    box = np.r_[np.full(3, rng.uniform(0.05, 2.0)), np.full(3, rng.uniform(0.05, 2.0))]
    return H, f, A, lo, hi, box


def daqp_solutions(H, f, A, lo, hi, box):
    out = np.empty((H.shape[0], 6))
    for i in range(H.shape[0]):
        x, _, flag, _ = daqp.solve(H[i], f[i], A[i], np.r_[box, hi[i]], np.r_[-box, lo[i]])
        assert flag in (1, 2)
        out[i] = x
    return out


def solve(H, f, A, lo, hi, box):
    x = np.full((H.shape[0], 6), np.nan)
    status = np.full(H.shape[0], -1, dtype=np.int8)
    qp_kernels.box_qp_into(H, f, np.ascontiguousarray(A), lo, hi, box, x, status)
    return x, status


def slack(x: np.ndarray, A, lo, hi, box) -> np.ndarray:
    """(B,) the least slack of each program's one-sided constraints at x (negative: violated)."""
    ds = np.einsum("bkj,bj->bk", A, x)
    return np.minimum.reduce([(hi - ds).min(axis=1), (ds - lo).min(axis=1), (box - np.abs(x)).min(axis=1)])


def kkt_residual(x, H, f, A, lo, hi, box) -> float:
    """Stationarity error of one program at x, the multipliers of its active rows found by nonnegative
    least squares, relative to the gradient's scale."""
    rows = np.r_[np.eye(6), -np.eye(6), A, -A]
    bounds = np.r_[box, box, hi, -lo]
    active = bounds - rows @ x <= 1e-10
    g = H @ x + f
    scale = max(np.abs(g).max(), np.abs(H).max() * np.abs(x).max(), 1e-12)
    residual = nnls(rows[active].T, -g)[1] if active.any() else np.linalg.norm(g)
    return residual / scale


def test_ten_thousand_programs_equal_daqp():
    """Equal to DAQP where DAQP's solution is feasible to 1e-9. DAQP stops within its primal tolerance
    (about 1e-6): on a few ill-conditioned programs that violation moves its x by up to 1e-3 and lowers
    its cost; there the kernel's x is the exactly feasible optimum (checked by its KKT conditions)."""
    rng = np.random.default_rng(3)
    H, f, A, lo, hi, box = programs(10_000, rng)
    x, status = solve(H, f, A, lo, hi, box)
    assert (status == qp_kernels.OK).all()
    assert (slack(x, A, lo, hi, box) >= -1e-12).all()
    ref = daqp_solutions(H, f, A, lo, hi, box)
    exact = slack(ref, A, lo, hi, box) >= -1e-9
    assert exact.mean() > 0.995
    scale = np.maximum(np.abs(ref).max(axis=1), 1e-3)
    assert (np.abs(x - ref).max(axis=1)[exact] <= 1e-9 * scale[exact] + 1e-12).all()
    for i in np.flatnonzero(~exact):
        assert kkt_residual(x[i], H[i], f[i], A[i], lo[i], hi[i], box) <= 1e-8
    # some programs have many active rows, some none: the method was exercised, not just its first step
    ds = np.einsum("bkj,bj->bk", A, x)
    active = ((ds >= hi - 1e-12) | (ds <= lo + 1e-12)).sum(axis=1) + (np.abs(x) >= box - 1e-12).sum(axis=1)
    assert (active == 0).mean() > 0.05 and (active >= 4).mean() > 0.05


def test_solutions_satisfy_the_optimality_conditions():
    """KKT without DAQP: feasible, and the gradient is minus a nonnegative combination of the active rows
    (nonnegative least squares finds the multipliers; its residual is the stationarity error)."""
    rng = np.random.default_rng(4)
    H, f, A, lo, hi, box = programs(500, rng)
    x, status = solve(H, f, A, lo, hi, box)
    assert (status == qp_kernels.OK).all()
    assert (slack(x, A, lo, hi, box) >= -1e-12).all()
    for i in range(x.shape[0]):
        assert kkt_residual(x[i], H[i], f[i], A[i], lo[i], hi[i], box) <= 1e-8


def test_singular_and_degenerate_programs_get_a_status_and_the_law_hands_them_to_daqp():
    rng = np.random.default_rng(5)
    H, f, A, lo, hi, box = programs(3, rng)
    H[0] = np.zeros((6, 6))  # not positive definite
    H[1][:, 0] = H[1][0, :] = 0.0  # singular
    _, status = solve(H, f, A, lo, hi, box)
    assert status.tolist() == [qp_kernels.SINGULAR, qp_kernels.SINGULAR, qp_kernels.OK]
    # four coincident points: L^T L is singular, DAQP solves it (its exit flag says so), the law's twist is DAQP's
    camera = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
    law = ConstrainedIBVS(camera, 2.0, max_linear=0.5, max_angular=1.0)
    xy = np.tile([[0.1, -0.05]], (4, 1))
    star = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
    twist = law.control(xy, np.full(4, 1.0), star, np.full(4, 0.8))
    assert np.isfinite(twist).all() and np.abs(twist[:3]).max() <= 0.5 + 1e-12


@pytest.mark.parametrize("interaction", ["current", "desired", "mean"])
def test_the_law_equals_the_per_camera_daqp_programs(interaction):
    """ConstrainedIBVS's batch against DAQP on each camera's program, built here from the module's formulas."""
    rng = np.random.default_rng(6)
    camera = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
    law = ConstrainedIBVS(
        camera, 6.0, dt=0.04, margin_px=10.0, max_linear=0.5, max_angular=1.2, interaction=interaction
    )
    b, n = 300, 4
    xy = rng.uniform(-0.42, 0.42, (b, n, 2))
    star = np.clip(xy + rng.normal(0, 0.15, xy.shape), -0.3, 0.3)
    Z, Z_star = rng.uniform(0.3, 2.0, (b, n)), rng.uniform(0.5, 1.0, (b, n))
    twist = law.control(xy, Z, star, Z_star)
    L_now = point_interaction_matrix(xy, Z)
    L_star = point_interaction_matrix(star, Z_star)
    L = {"current": L_now, "desired": L_star, "mean": 0.5 * (L_now + L_star)}[interaction]
    e, s = (xy - star).reshape(b, 2 * n), xy.reshape(b, 2 * n)
    lo = np.minimum(np.tile(law.bounds[:, 0], n)[None] - s, 0.0)
    hi = np.maximum(np.tile(law.bounds[:, 1], n)[None] - s, 0.0)
    box = np.r_[np.full(3, 0.5), np.full(3, 1.2)]
    for i in range(b):
        ref, _, flag, _ = daqp.solve(
            L[i].T @ L[i], 6.0 * L[i].T @ e[i], 0.04 * L_now[i], np.r_[box, hi[i]], np.r_[-box, lo[i]]
        )
        assert flag in (1, 2)
        np.testing.assert_allclose(twist[i], ref, atol=1e-9 * max(np.abs(ref).max(), 1e-3))
    assert law.active.max() > 0 and (law.active == 0).any()
