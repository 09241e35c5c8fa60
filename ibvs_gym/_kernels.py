"""Compiled kernels behind the math layers (private; the public API validates, then calls these).

Every kernel works on a flat batch: leading axes are reshaped to one axis ``B`` by the caller, arrays
are float64 and C-contiguous. Each piece of math is written once, here, and the public numpy-facing
functions (``geometry``, ``features``, ``controllers``, ``sim``) are thin wrappers around it.

Why hand-written loops under numba instead of plain numpy: one closed-loop servo iteration on four
points is a handful of 3x3 and 8x6 operations, where numpy spends its time in per-call overhead
(``np.linalg.pinv`` alone costs about 30 us single and 7.5 ms for a batch of 1024 on this machine),
and LAPACK's SVD costs about 8.5 us per 8x6 matrix even when compiled. The least-squares kernel below
solves the normal equations with a 6x6 Cholesky factorisation and falls back to the SVD only when a
rigorous bound cannot certify that L has full column rank. ``benchmarks/speed.py`` measures the gain
against a plain numpy reference loop in the same run.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_OPTS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}

# Below this rotation angle the trigonometric coefficients use their Taylor series (error < 1e-21).
_SMALL_ANGLE = 1e-2


# --------------------------------------------------------------------------------------------
# SO(3) and SE(3)
# --------------------------------------------------------------------------------------------
@nb.njit(**_OPTS)
def _exp_coefficients(theta2: float) -> tuple[float, float, float]:
    """A = sin(t)/t, B = (1 - cos t)/t^2, C = (t - sin t)/t^3 for t^2 = theta2."""
    theta = math.sqrt(theta2)
    if theta < _SMALL_ANGLE:
        t4 = theta2 * theta2
        t6 = t4 * theta2
        a = 1.0 - theta2 / 6.0 + t4 / 120.0 - t6 / 5040.0
        b = 0.5 - theta2 / 24.0 + t4 / 720.0 - t6 / 40320.0
        c = 1.0 / 6.0 - theta2 / 120.0 + t4 / 5040.0 - t6 / 362880.0
    else:
        s = math.sin(theta)
        h = math.sin(0.5 * theta)
        a = s / theta
        b = 2.0 * h * h / theta2  # 1 - cos t = 2 sin^2(t/2), free of cancellation
        c = (theta - s) / (theta2 * theta)
    return a, b, c


@nb.njit(**_OPTS)
def _rodrigues(wx: float, wy: float, wz: float, a: float, b: float, out: np.ndarray) -> None:
    """out[:3, :3] = I + a [w]x + b [w]x^2."""
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    xy, xz, yz = wx * wy, wx * wz, wy * wz
    out[0, 0] = 1.0 - b * (yy + zz)
    out[0, 1] = b * xy - a * wz
    out[0, 2] = b * xz + a * wy
    out[1, 0] = b * xy + a * wz
    out[1, 1] = 1.0 - b * (xx + zz)
    out[1, 2] = b * yz - a * wx
    out[2, 0] = b * xz - a * wy
    out[2, 1] = b * yz + a * wx
    out[2, 2] = 1.0 - b * (xx + yy)


@nb.njit(**_OPTS)
def so3_exp(w: np.ndarray) -> np.ndarray:
    """(B, 3) rotation vectors -> (B, 3, 3) rotation matrices."""
    out = np.empty((w.shape[0], 3, 3))
    for i in range(w.shape[0]):
        wx, wy, wz = w[i, 0], w[i, 1], w[i, 2]
        a, b, _ = _exp_coefficients(wx * wx + wy * wy + wz * wz)
        _rodrigues(wx, wy, wz, a, b, out[i])
    return out


@nb.njit(**_OPTS)
def _so3_log_one(r: np.ndarray) -> tuple[float, float, float]:
    """Rotation vector of one rotation matrix, accurate near 0 and near pi."""
    c = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    vx = r[2, 1] - r[1, 2]
    vy = r[0, 2] - r[2, 0]
    vz = r[1, 0] - r[0, 1]
    s = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)  # sin(theta)
    theta = math.atan2(s, c)
    if c > -0.9:
        # w = theta / (2 sin theta) * vee(R - R^T)
        if theta < _SMALL_ANGLE:
            t2 = theta * theta
            f = 0.5 * (1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0)
        else:
            f = 0.5 * theta / s
        return f * vx, f * vy, f * vz
    # Near pi, vee(R - R^T) vanishes: read the axis off the symmetric part instead,
    # (R + R^T)/2 - cos(theta) I = (1 - cos theta) u u^T, using its largest diagonal entry.
    one_minus_c = 1.0 - c
    b00 = r[0, 0] - c
    b11 = r[1, 1] - c
    b22 = r[2, 2] - c
    if b00 >= b11 and b00 >= b22:
        d = math.sqrt(b00 * one_minus_c)
        ux, uy, uz = b00 / d, 0.5 * (r[0, 1] + r[1, 0]) / d, 0.5 * (r[0, 2] + r[2, 0]) / d
    elif b11 >= b22:
        d = math.sqrt(b11 * one_minus_c)
        ux, uy, uz = 0.5 * (r[0, 1] + r[1, 0]) / d, b11 / d, 0.5 * (r[1, 2] + r[2, 1]) / d
    else:
        d = math.sqrt(b22 * one_minus_c)
        ux, uy, uz = 0.5 * (r[0, 2] + r[2, 0]) / d, 0.5 * (r[1, 2] + r[2, 1]) / d, b22 / d
    if ux * vx + uy * vy + uz * vz < 0.0:  # vee(R - R^T) = 2 sin(theta) u fixes the sign
        ux, uy, uz = -ux, -uy, -uz
    return theta * ux, theta * uy, theta * uz


@nb.njit(**_OPTS)
def so3_log(r: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotation matrices -> (B, 3) rotation vectors with norm in [0, pi]."""
    out = np.empty((r.shape[0], 3))
    for i in range(r.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _so3_log_one(r[i])
    return out


@nb.njit(**_OPTS)
def _se3_exp_into(xi: np.ndarray, out: np.ndarray) -> None:
    """out (4, 4) = exp of the twist xi = (v, w), the closed form with V = I + B[w]x + C[w]x^2."""
    vx, vy, vz, wx, wy, wz = xi[0], xi[1], xi[2], xi[3], xi[4], xi[5]
    a, b, c = _exp_coefficients(wx * wx + wy * wy + wz * wz)
    _rodrigues(wx, wy, wz, a, b, out)
    # V v = v + b (w x v) + c (w x (w x v))
    cx = wy * vz - wz * vy
    cy = wz * vx - wx * vz
    cz = wx * vy - wy * vx
    ccx = wy * cz - wz * cy
    ccy = wz * cx - wx * cz
    ccz = wx * cy - wy * cx
    out[0, 3] = vx + b * cx + c * ccx
    out[1, 3] = vy + b * cy + c * ccy
    out[2, 3] = vz + b * cz + c * ccz
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@nb.njit(**_OPTS)
def se3_exp(xi: np.ndarray) -> np.ndarray:
    """(B, 6) twists (v, w) -> (B, 4, 4) homogeneous transforms."""
    out = np.empty((xi.shape[0], 4, 4))
    for i in range(xi.shape[0]):
        _se3_exp_into(xi[i], out[i])
    return out


@nb.njit(**_OPTS)
def se3_log(t: np.ndarray) -> np.ndarray:
    """(B, 4, 4) homogeneous transforms -> (B, 6) twists (v, w)."""
    out = np.empty((t.shape[0], 6))
    for i in range(t.shape[0]):
        wx, wy, wz = _so3_log_one(t[i, :3, :3])
        theta2 = wx * wx + wy * wy + wz * wz
        theta = math.sqrt(theta2)
        # V^-1 = I - 1/2 [w]x + d [w]x^2, d = (1 - (t/2) cot(t/2)) / t^2
        if theta < _SMALL_ANGLE:
            d = 1.0 / 12.0 + theta2 / 720.0 + theta2 * theta2 / 30240.0
        else:
            half = 0.5 * theta
            d = (1.0 - half * math.cos(half) / math.sin(half)) / theta2
        px, py, pz = t[i, 0, 3], t[i, 1, 3], t[i, 2, 3]
        cx = wy * pz - wz * py
        cy = wz * px - wx * pz
        cz = wx * py - wy * px
        ccx = wy * cz - wz * cy
        ccy = wz * cx - wx * cz
        ccz = wx * cy - wy * cx
        out[i, 0] = px - 0.5 * cx + d * ccx
        out[i, 1] = py - 0.5 * cy + d * ccy
        out[i, 2] = pz - 0.5 * cz + d * ccz
        out[i, 3], out[i, 4], out[i, 5] = wx, wy, wz
    return out


# --------------------------------------------------------------------------------------------
# Projection and interaction matrix
# --------------------------------------------------------------------------------------------
@nb.njit(**_OPTS)
def relative_pose(wc: np.ndarray, wo: np.ndarray, rco: np.ndarray, tco: np.ndarray) -> None:
    """R_c_o = R_w_c^T R_w_o and t_c_o = R_w_c^T (t_w_o - t_w_c) of two (4, 4) poses, into rco, tco."""
    for i in range(3):
        for j in range(3):
            rco[i, j] = wc[0, i] * wo[0, j] + wc[1, i] * wo[1, j] + wc[2, i] * wo[2, j]
        tco[i] = wc[0, i] * (wo[0, 3] - wc[0, 3]) + wc[1, i] * (wo[1, 3] - wc[1, 3]) + wc[2, i] * (wo[2, 3] - wc[2, 3])


@nb.njit(**_OPTS)
def project_points(t_w_c: np.ndarray, t_w_o: np.ndarray, p_o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized coordinates and depths of object points seen from the camera.

    t_w_c, t_w_o: (B, 4, 4); p_o: (B, N, 3). Returns xy (B, N, 2) and Z (B, N), with
    T_c_o = T_w_c^-1 T_w_o as ViSP's simulator computes it. Z <= 0 yields non-finite xy for the
    caller to reject.
    """
    nb_, n = p_o.shape[0], p_o.shape[1]
    xy = np.empty((nb_, n, 2))
    z = np.empty((nb_, n))
    rco = np.empty((3, 3))
    tco = np.empty(3)
    for b in range(nb_):
        relative_pose(t_w_c[b], t_w_o[b], rco, tco)
        for k in range(n):
            px, py, pz = p_o[b, k, 0], p_o[b, k, 1], p_o[b, k, 2]
            cx = rco[0, 0] * px + rco[0, 1] * py + rco[0, 2] * pz + tco[0]
            cy = rco[1, 0] * px + rco[1, 1] * py + rco[1, 2] * pz + tco[1]
            cz = rco[2, 0] * px + rco[2, 1] * py + rco[2, 2] * pz + tco[2]
            z[b, k] = cz
            xy[b, k, 0] = cx / cz
            xy[b, k, 1] = cy / cz
    return xy, z


@nb.njit(**_OPTS)
def _interaction_into(xy: np.ndarray, z: np.ndarray, out: np.ndarray, scale: float, add: bool) -> None:
    """out (2N, 6) (+)= scale * L(xy (N, 2), Z (N,))."""
    for k in range(xy.shape[0]):
        x, y = xy[k, 0], xy[k, 1]
        iz = 1.0 / z[k]
        r0 = 2 * k
        r1 = r0 + 1
        vals0 = (-iz, 0.0, x * iz, x * y, -(1.0 + x * x), y)
        vals1 = (0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x)
        for j in range(6):
            if add:
                out[r0, j] += scale * vals0[j]
                out[r1, j] += scale * vals1[j]
            else:
                out[r0, j] = scale * vals0[j]
                out[r1, j] = scale * vals1[j]


@nb.njit(**_OPTS)
def interaction_matrix(xy: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(B, N, 2), (B, N) -> (B, 2N, 6) stacked point interaction matrices."""
    out = np.empty((xy.shape[0], 2 * xy.shape[1], 6))
    for b in range(xy.shape[0]):
        _interaction_into(xy[b], z[b], out[b], 1.0, False)
    return out


# --------------------------------------------------------------------------------------------
# Least squares: x = L^+ e, or the damped (L^T L + mu^2 I)^-1 L^T e
# --------------------------------------------------------------------------------------------
@nb.njit(**_OPTS)
def _cholesky6(a: np.ndarray, c: np.ndarray) -> bool:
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


@nb.njit(**_OPTS)
def _lstsq_one(l: np.ndarray, e: np.ndarray, damping: float, rcond: float, out: np.ndarray) -> bool:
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
    ok = m >= n and _cholesky6(a, c)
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
        # forward then backward substitution: C C^T x = rhs
        y = np.empty(n)
        for i in range(n):
            s = rhs[i]
            for k in range(i):
                s -= c[i, k] * y[k]
            y[i] = s / c[i, i]
        for i in range(n - 1, -1, -1):
            s = y[i]
            for k in range(i + 1, n):
                s -= c[k, i] * out[k]
            out[i] = s / c[i, i]
        return False
    # Rank-deficient or ill-conditioned: the SVD, as ViSP's vpMatrix::pseudoInverse does.
    if damping > 0.0:
        # damped least squares on the augmented system [L; mu I] x = [e; 0]
        aug = np.zeros((m + n, n))
        aug[:m] = l
        for i in range(n):
            aug[m + i, i] = damping
        rhs_aug = np.zeros(m + n)
        rhs_aug[:m] = e
        u, sv, vt = np.linalg.svd(aug, full_matrices=False)
        coef = u.T @ rhs_aug
        tol = 0.0
    else:
        u, sv, vt = np.linalg.svd(l, full_matrices=False)
        coef = u.T @ e
        tol = rcond * sv[0]
    for i in range(n):
        out[i] = 0.0
    for k in range(sv.shape[0]):
        if sv[k] > tol:
            f = coef[k] / sv[k]
            for i in range(n):
                out[i] += f * vt[k, i]
    return True


# --------------------------------------------------------------------------------------------
# IBVS control law, fused (the hot path of the simulator and the vector env)
# --------------------------------------------------------------------------------------------
MODE_CURRENT, MODE_DESIRED, MODE_MEAN, MODE_MPJ = 0, 1, 2, 3


# Status codes of the fused kernels (0 = ok); the Python wrappers turn them into ValueErrors.
OK, BAD_XY, BAD_XY_STAR, BAD_Z, BAD_Z_STAR, Z_BEHIND, Z_STAR_BEHIND, Z_CLOSE, Z_STAR_CLOSE, BAD_TWIST = range(10)


@nb.njit(**_OPTS)
def _check_row(xy: np.ndarray, z: np.ndarray, use_z: bool, min_depth: float, star: bool) -> int:
    for k in range(xy.shape[0]):
        if not (math.isfinite(xy[k, 0]) and math.isfinite(xy[k, 1])):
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


@nb.njit(**_OPTS)
def _saturate_row(twist: np.ndarray, max_linear: float, max_angular: float) -> None:
    scale = 1.0
    for j in range(6):
        lim = max_linear if j < 3 else max_angular
        a = abs(twist[j])
        if a > lim and lim / a < scale:
            scale = lim / a
    if scale < 1.0:
        for j in range(6):
            twist[j] *= scale


@nb.njit(**_OPTS)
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """The IBVS twist -lambda(||e1||_inf) e1, e1 = L^+ (s - s*), saturated, for each batch row.

    xy: (B, N, 2); z: (B, N) or (1, N); xy_star: (B, N, 2) or (1, N, 2); z_star like z. mode:
    MODE_CURRENT (L(s, Z)), MODE_DESIRED (L(s*, Z*)), MODE_MEAN (L = (L + L*)/2) or MODE_MPJ
    (e1 = (L^+ e + L*^+ e)/2). The gain is ViSP's adaptive law (gain0 - gain_inf) exp(-slope0 x /
    (gain0 - gain_inf)) + gain_inf, a constant when gain0 == gain_inf. Inputs are checked here, in the
    same pass: the returned (status, row) is (OK, -1) or the first failing check.

    Returns:
        twist (B, 6), e1 (B, 6), gain (B,), feature error e (B, 2N), status, row.
    """
    nb_, n = xy.shape[0], xy.shape[1]
    twist = np.empty((nb_, 6))
    e1 = np.empty((nb_, 6))
    lam = np.empty(nb_)
    err = np.empty((nb_, 2 * n))
    l = np.empty((2 * n, 6))
    tmp = np.empty(6)
    use_z = mode != MODE_DESIRED
    use_zs = mode != MODE_CURRENT
    a = gain0 - gain_inf
    for b in range(nb_):
        bs = b if xy_star.shape[0] > 1 else 0
        bz = b if z.shape[0] > 1 else 0
        bzs = b if z_star.shape[0] > 1 else 0
        status = _check_row(xy[b], z[bz], use_z, min_depth, False)
        if status == OK:
            status = _check_row(xy_star[bs], z_star[bzs], use_zs, min_depth, True)
        if status != OK:
            return twist, e1, lam, err, status, b
        for k in range(n):
            err[b, 2 * k] = xy[b, k, 0] - xy_star[bs, k, 0]
            err[b, 2 * k + 1] = xy[b, k, 1] - xy_star[bs, k, 1]
        if mode == MODE_DESIRED:
            _interaction_into(xy_star[bs], z_star[bzs], l, 1.0, False)
        elif mode == MODE_MEAN:
            _interaction_into(xy[b], z[bz], l, 0.5, False)
            _interaction_into(xy_star[bs], z_star[bzs], l, 0.5, True)
        else:
            _interaction_into(xy[b], z[bz], l, 1.0, False)
        _lstsq_one(l, err[b], damping, rcond, e1[b])
        if mode == MODE_MPJ:
            _interaction_into(xy_star[bs], z_star[bzs], l, 1.0, False)
            _lstsq_one(l, err[b], damping, rcond, tmp)
            for j in range(6):
                e1[b, j] = 0.5 * (e1[b, j] + tmp[j])
        if a == 0.0:
            lam[b] = gain_inf
        else:
            x = 0.0
            for j in range(6):
                x = max(x, abs(e1[b, j]))
            lam[b] = a * math.exp(-slope0 * x / a) + gain_inf
        for j in range(6):
            twist[b, j] = -lam[b] * e1[b, j]
        _saturate_row(twist[b], max_linear, max_angular)
    return twist, e1, lam, err, OK, -1


@nb.njit(**_OPTS)
def saturate(twist: np.ndarray, max_linear: float, max_angular: float) -> np.ndarray:
    """Scale each (B, 6) twist by one factor so that |v_i| <= max_linear and |w_i| <= max_angular.

    ViSP's vpRobot::saturateVelocities: the direction of the twist is kept.
    """
    out = twist.copy()
    for b in range(twist.shape[0]):
        _saturate_row(out[b], max_linear, max_angular)
    return out


@nb.njit(**_OPTS)
def integrate_body(t_w_c: np.ndarray, twist: np.ndarray, dt: float) -> np.ndarray:
    """(B, 4, 4) poses moved in their own frame: T_w_c @ exp(twist * dt)."""
    out = np.empty_like(t_w_c)
    step = np.empty((4, 4))
    xi = np.empty(6)
    for b in range(t_w_c.shape[0]):
        for j in range(6):
            xi[j] = twist[b, j] * dt
        _se3_exp_into(xi, step)
        for i in range(4):
            for j in range(4):
                out[b, i, j] = (
                    t_w_c[b, i, 0] * step[0, j]
                    + t_w_c[b, i, 1] * step[1, j]
                    + t_w_c[b, i, 2] * step[2, j]
                    + t_w_c[b, i, 3] * step[3, j]
                )
    return out


@nb.njit(**_OPTS)
def step_cameras(
    t_w_c: np.ndarray, twist: np.ndarray, dt: float, max_linear: float, max_angular: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Saturate the (B, 6) twists and integrate them in the body frame; (new poses, applied, status).

    status is OK, or BAD_TWIST (poses unchanged) when a twist is not finite.
    """
    for b in range(twist.shape[0]):
        for j in range(6):
            if not math.isfinite(twist[b, j]):
                return t_w_c, twist, BAD_TWIST
    applied = saturate(twist, max_linear, max_angular)
    return integrate_body(t_w_c, applied, dt), applied, OK
