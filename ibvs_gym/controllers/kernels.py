"""Compiled kernels of the control laws: least squares, gains, saturation and the IBVS law.

Flat batches, float64, C-contiguous. The numpy-facing API is ``ibvs_gym.controllers`` (``IBVS``,
``lstsq``, ``servo_law``, ``saturate_twist``, ``AdaptiveGain``); other layers' kernels may call these.

Why hand-written loops: LAPACK's SVD costs about 8.5 us per 8x6 matrix even when compiled, so the
least-squares kernel solves the normal equations with a 6x6 Cholesky factorisation and falls back to
the SVD only when a rigorous bound cannot certify that L has full column rank. The fused point law
(``ibvs_law``) builds L in the same pass as the input checks; ``servo_law`` takes any (e, L) and is
tested equal to it.
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym._checks import (
    BAD_XY,
    BAD_XY_STAR,
    BAD_Z,
    BAD_Z_STAR,
    OK,
    Z_BEHIND,
    Z_CLOSE,
    Z_STAR_BEHIND,
    Z_STAR_CLOSE,
)
from ibvs_gym._numba import njit
from ibvs_gym.features.kernels import interaction_into

#: The interaction-matrix choices of IBVS, by kernel mode number (see ``ibvs_gym.controllers.ibvs``).
INTERACTIONS = ("current", "desired", "mean", "mpj")
MODE_CURRENT, MODE_DESIRED, MODE_MEAN, MODE_MPJ = range(len(INTERACTIONS))


# --------------------------------------------------------------------------------------------
# Least squares: x = L^+ e, or the damped (L^T L + mu^2 I)^-1 L^T e
# --------------------------------------------------------------------------------------------
@njit
def cholesky6(a: np.ndarray, c: np.ndarray) -> bool:
    """Lower Cholesky factor c of the SPD matrix a (n x n); False if a pivot is not positive."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= c[j, k] * c[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        c[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= c[i, k] * c[j, k]
            c[i, j] = s / d
        for i in range(j):
            c[i, j] = 0.0
    return True


@njit
def cholesky_factor(a: np.ndarray, c: np.ndarray, rel_tol: float) -> bool:
    """Lower Cholesky factor c of the symmetric a (n, n) (c's upper triangle is not written); False when a
    pivot is not above rel_tol times a's largest diagonal entry: a is not positive definite to that
    precision. The small solvers of the batched laws (``pnp_kernels``, ``qp_kernels``) use it."""
    n = a.shape[0]
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(a[i, i]))
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= c[j, k] * c[j, k]
        if not (s > rel_tol * scale):
            return False
        c[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= c[i, k] * c[j, k]
            c[i, j] = s / c[j, j]
    return True


@njit
def cholesky_solve(c: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out (n,) = (c c^T)^-1 b for the lower Cholesky factor c (n, n): forward, then backward substitution
    (out may be b itself)."""
    n = c.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= c[i, k] * out[k]
        out[i] = s / c[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= c[k, i] * out[k]
        out[i] = s / c[i, i]


@njit
def lstsq_one(l: np.ndarray, e: np.ndarray, damping: float, rcond: float, out: np.ndarray) -> bool:
    """out = L^+ e (damping == 0, singular values below rcond * s_max dropped) or the damped solution.

    Returns True when the SVD fallback was used. The Cholesky path is taken only when it is the
    exact pseudo-inverse: with A = L^T L, lambda_min(A) >= 1 / tr(A^-1) and lambda_max(A) <= tr(A),
    so tr(A) tr(A^-1) < rcond^-2 certifies s_min / s_max > rcond (full column rank).
    """
    m, n = l.shape
    a = np.empty((n, n))
    rhs = np.empty(n)
    for i in range(n):
        s = 0.0
        for k in range(m):
            s += l[k, i] * e[k]
        rhs[i] = s
        for j in range(i, n):
            s = 0.0
            for k in range(m):
                s += l[k, i] * l[k, j]
            a[i, j] = s
            a[j, i] = s
    mu2 = damping * damping
    trace = 0.0
    for i in range(n):
        a[i, i] += mu2
        trace += a[i, i]
    c = np.empty((n, n))
    ok = m >= n and cholesky6(a, c)
    if ok and damping == 0.0:
        # tr(A^-1) = ||C^-1||_F^2: invert the triangular factor column by column
        inv_trace = 0.0
        col = np.empty(n)
        for j in range(n):
            for i in range(n):
                s = 1.0 if i == j else 0.0
                for k in range(i):
                    s -= c[i, k] * col[k]
                col[i] = s / c[i, i]
                inv_trace += col[i] * col[i]
        ok = trace * inv_trace * rcond * rcond < 1.0
    if ok:
        cholesky_solve(c, rhs, out)  # C C^T x = rhs
        return False
    # Rank-deficient or ill-conditioned: the SVD, as ViSP's vpMatrix::pseudoInverse does.
    if damping > 0.0:
        # damped least squares on the augmented system [L; mu I] x = [e; 0]
        # (element by element, as below: slices and @ compile numpy's shape checks and their messages)
        aug = np.zeros((m + n, n))
        for k in range(m):
            for i in range(n):
                aug[k, i] = l[k, i]
        for i in range(n):
            aug[m + i, i] = damping
        u, sv, vt = np.linalg.svd(aug, full_matrices=False)
        tol = 0.0
    else:
        u, sv, vt = np.linalg.svd(l, full_matrices=False)
        tol = rcond * sv[0]
    for i in range(n):
        out[i] = 0.0
    for k in range(sv.shape[0]):
        if sv[k] > tol:
            coef = 0.0  # U^T e, whose rows past m (the augmented system's zeros) add nothing
            for r in range(m):
                coef += u[r, k] * e[r]
            f = coef / sv[k]
            for i in range(n):
                out[i] += f * vt[k, i]
    return True


@njit
def lstsq(l: np.ndarray, e: np.ndarray, damping: float, rcond: float) -> tuple[np.ndarray, np.ndarray]:
    """x (B, n) = L^+ e per row for L (B, m, n) and e (B, m); also whether the SVD fallback ran (B,)."""
    out = np.empty((l.shape[0], l.shape[2]))
    svd = np.zeros(l.shape[0], dtype=np.bool_)
    for b in range(l.shape[0]):
        svd[b] = lstsq_one(l[b], e[b], damping, rcond, out[b])
    return out, svd


# --------------------------------------------------------------------------------------------
# Gains and saturation
# --------------------------------------------------------------------------------------------
@njit
def gain_value(a: float, gain_inf: float, slope0: float, x: float) -> float:
    """ViSP's adaptive gain (a e^(-slope0 x / a) + gain_inf), a = gain0 - gain_inf; gain_inf if a == 0."""
    if a == 0.0:
        return gain_inf
    return a * math.exp(-slope0 * x / a) + gain_inf


@njit
def gain_values(a: float, gain_inf: float, slope0: float, x: np.ndarray) -> np.ndarray:
    """gain_value for each entry of the flat array x."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i] = gain_value(a, gain_inf, slope0, x[i])
    return out


@njit
def check_row(xy: np.ndarray, z: np.ndarray, use_z: bool, min_depth: float, max_xy: float, star: bool) -> int:
    for k in range(xy.shape[0]):
        # abs() <= max_xy is false for NaN too: one comparison checks both
        if not (abs(xy[k, 0]) <= max_xy and abs(xy[k, 1]) <= max_xy):
            return BAD_XY_STAR if star else BAD_XY
        if use_z:
            zk = z[k]
            if not math.isfinite(zk):
                return BAD_Z_STAR if star else BAD_Z
            if zk <= 0.0:
                return Z_STAR_BEHIND if star else Z_BEHIND
            if zk < min_depth:
                return Z_STAR_CLOSE if star else Z_CLOSE
    return OK


@njit
def saturate_row(twist: np.ndarray, max_linear: float, max_angular: float) -> None:
    scale = 1.0
    for j in range(6):
        lim = max_linear if j < 3 else max_angular
        a = abs(twist[j])
        if a > lim and lim / a < scale:
            scale = lim / a
    if scale < 1.0:
        for j in range(6):
            twist[j] *= scale


@njit
def ibvs_law(
    xy: np.ndarray,
    z: np.ndarray,
    xy_star: np.ndarray,
    z_star: np.ndarray,
    mode: int,
    damping: float,
    rcond: float,
    gain0: float,
    gain_inf: float,
    slope0: float,
    max_linear: float,
    max_angular: float,
    min_depth: float,
    max_xy: float,
    twist: np.ndarray,
    e1: np.ndarray,
    lam: np.ndarray,
    err: np.ndarray,
) -> tuple[int, int]:
    """The IBVS twist -lambda(||e1||_inf) e1, e1 = L^+ (s - s*), saturated, for each batch row.

    xy: (B, N, 2); z: (B, N) or (1, N); xy_star: (B, N, 2) or (1, N, 2); z_star like z. mode:
    MODE_CURRENT (L(s, Z)), MODE_DESIRED (L(s*, Z*)), MODE_MEAN (L = (L + L*)/2) or MODE_MPJ
    (e1 = (L^+ e + L*^+ e)/2). The gain is ViSP's adaptive law (gain0 - gain_inf) exp(-slope0 x /
    (gain0 - gain_inf)) + gain_inf, a constant when gain0 == gain_inf. Inputs are checked here, in the
    same pass: the returned (status, row) is (OK, -1) or the first failing check.

    Writes twist (B, 6), e1 (B, 6), the gain lam (B,) and the feature error err (B, 2N), arrays the
    caller made (measured: boxing four arrays made here cost more than a third of a B = 1 call).
    """
    nb_, n = xy.shape[0], xy.shape[1]
    l = np.empty((2 * n, 6))
    tmp = np.empty(6)
    use_z = mode != MODE_DESIRED
    use_zs = mode != MODE_CURRENT
    a = gain0 - gain_inf
    for b in range(nb_):
        bs = b if xy_star.shape[0] > 1 else 0
        bz = b if z.shape[0] > 1 else 0
        bzs = b if z_star.shape[0] > 1 else 0
        status = check_row(xy[b], z[bz], use_z, min_depth, max_xy, False)
        if status == OK:
            status = check_row(xy_star[bs], z_star[bzs], use_zs, min_depth, max_xy, True)
        if status != OK:
            return status, b
        for k in range(n):
            err[b, 2 * k] = xy[b, k, 0] - xy_star[bs, k, 0]
            err[b, 2 * k + 1] = xy[b, k, 1] - xy_star[bs, k, 1]
        if mode == MODE_DESIRED:
            interaction_into(xy_star[bs], z_star[bzs], l, 1.0, False)
        elif mode == MODE_MEAN:
            interaction_into(xy[b], z[bz], l, 0.5, False)
            interaction_into(xy_star[bs], z_star[bzs], l, 0.5, True)
        else:
            interaction_into(xy[b], z[bz], l, 1.0, False)
        lstsq_one(l, err[b], damping, rcond, e1[b])
        if mode == MODE_MPJ:
            interaction_into(xy_star[bs], z_star[bzs], l, 1.0, False)
            lstsq_one(l, err[b], damping, rcond, tmp)
            for j in range(6):
                e1[b, j] = 0.5 * (e1[b, j] + tmp[j])
        _finish_row(e1, b, a, gain_inf, slope0, max_linear, max_angular, lam, twist)
    return OK, -1


@njit
def _finish_row(
    e1: np.ndarray,
    b: int,
    a: float,
    gain_inf: float,
    slope0: float,
    max_linear: float,
    max_angular: float,
    lam: np.ndarray,
    twist: np.ndarray,
) -> None:
    """Row b: lam[b] = lambda(||e1[b]||_inf), twist[b] = -lam[b] e1[b], saturated (whole arrays are
    passed with the row index: slicing a row per call measured 6 % slower on 1024 rows)."""
    x = 0.0
    if a != 0.0:
        for j in range(6):
            x = max(x, abs(e1[b, j]))
    lam[b] = gain_value(a, gain_inf, slope0, x)
    for j in range(6):
        twist[b, j] = -lam[b] * e1[b, j]
    saturate_row(twist[b], max_linear, max_angular)


@njit
def servo_law(
    e: np.ndarray,
    l: np.ndarray,
    l_star: np.ndarray,
    mode: int,
    damping: float,
    rcond: float,
    gain0: float,
    gain_inf: float,
    slope0: float,
    max_linear: float,
    max_angular: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The feature-agnostic law twist = -lambda(||e1||_inf) e1 for any features.

    e: (B, m) feature errors s - s*; l: (B, m, 6) or (1, m, 6) current interaction matrices; l_star
    likewise at the desired features. mode as in ``ibvs_law``: e1 = L^+ e (current), L*^+ e (desired),
    ((L + L*)/2)^+ e (mean) or (L^+ e + L*^+ e)/2 (mpj). Returns twist (B, 6), e1 (B, 6), gain (B,)
    and the first row with a non-finite input (-1 if none).
    """
    nb_, m = e.shape[0], e.shape[1]
    twist = np.empty((nb_, 6))
    e1 = np.empty((nb_, 6))
    lam = np.empty(nb_)
    lm = np.empty((m, 6))
    tmp = np.empty(6)
    a = gain0 - gain_inf
    for b in range(nb_):
        bl = b if l.shape[0] > 1 else 0
        bs = b if l_star.shape[0] > 1 else 0
        for i in range(m):
            if not math.isfinite(e[b, i]):
                return twist, e1, lam, b
            for j in range(6):
                if (mode != MODE_DESIRED and not math.isfinite(l[bl, i, j])) or (
                    mode != MODE_CURRENT and not math.isfinite(l_star[bs, i, j])
                ):
                    return twist, e1, lam, b
        if mode == MODE_DESIRED:
            lstsq_one(l_star[bs], e[b], damping, rcond, e1[b])
        elif mode == MODE_MEAN:
            for i in range(m):
                for j in range(6):
                    lm[i, j] = 0.5 * l[bl, i, j] + 0.5 * l_star[bs, i, j]
            lstsq_one(lm, e[b], damping, rcond, e1[b])
        else:
            lstsq_one(l[bl], e[b], damping, rcond, e1[b])
        if mode == MODE_MPJ:
            lstsq_one(l_star[bs], e[b], damping, rcond, tmp)
            for j in range(6):
                e1[b, j] = 0.5 * (e1[b, j] + tmp[j])
        _finish_row(e1, b, a, gain_inf, slope0, max_linear, max_angular, lam, twist)
    return twist, e1, lam, -1


@njit
def saturate(twist: np.ndarray, max_linear: float, max_angular: float) -> np.ndarray:
    """Scale each (B, 6) twist by one factor so that |v_i| <= max_linear and |w_i| <= max_angular.

    ViSP's vpRobot::saturateVelocities: the direction of the twist is kept.
    """
    out = twist.copy()
    for b in range(twist.shape[0]):
        saturate_row(out[b], max_linear, max_angular)
    return out
