"""Compiled pose estimation of a planar target from its normalized image points, batched over cameras:
the homography of the target plane and IPPE's two poses from it (Collins & Bartoli 2014), the one with
the lower reprojection error kept, optionally refined by Gauss-Newton on that error.

Why by hand: OpenCV's ``solvePnP`` takes one camera per call, and the Python loop around it cost about
50 times plain IBVS's batched step per camera (``make speed``). Here one compiled pass serves the whole
batch. Without refinement it computes what ``solvePnP(..., flags=SOLVEPNP_IPPE)`` computes: for four
points the homography is exact, so OpenCV's (Harker & O'Leary's) estimate and this one agree to
rounding, then the same closed form. With refinement both IPPE poses go to the least-squares
(maximum-likelihood under pixel noise) pose of their basin, as OpenCV's ``solvePnPRefineLM`` takes
them. ``tests/test_pnp_kernels.py`` holds both against OpenCV on 10^4 random views, degenerate ones
included.

Frames: the target's points p_i (N, 3) lie on a plane; ``planar_frame`` gives them coordinates (u_i, v_i)
on that plane, centred on their centroid, and T_k_o, the map from the target frame o to that canonical
frame k. The kernels estimate T_c_k; T_c_o = T_c_k T_k_o.

References:
    Collins & Bartoli, "Infinitesimal plane-based pose estimation", IJCV 109(3), 2014, sec. 4 (the
    two rotations from the homography's Jacobian at the origin) and sec. 5 (the translation).
    Hartley & Zisserman, "Multiple View Geometry", 2nd ed., alg. 4.2 (the normalized DLT, N > 4).
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym._numba import njit
from ibvs_gym.controllers.homography_kernels import four_point_homography
from ibvs_gym.controllers.kernels import cholesky_factor, cholesky_solve
from ibvs_gym.controllers.mat3 import mul3
from ibvs_gym.geometry.kernels import exp_coefficients, rodrigues

#: Gauss-Newton stops after this many iterations, or once a step's predicted decrease of the error is
#: below DECREASE_TOL of the error (it converges linearly on noisy views: about 0.1 a step measured)
MAX_ITERATIONS = 50
DECREASE_TOL = 1e-12

#: status codes of ``planar_pnp_into`` per camera
OK = 0
#: no homography (three points collinear, or the plane's origin maps to infinity)
NO_HOMOGRAPHY = 1
#: no pose with the target in front of the camera, or a non-finite one
NO_POSE = 2


def planar_frame(object_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The canonical plane coordinates of coplanar target points and the map into them.

    Args:
        object_points: (N, 3) coplanar target points in its frame o, m (N >= 4, spanning a plane).

    Returns:
        uv (N, 2), the points' coordinates on their plane about their centroid, m, and T_k_o (4, 4), which
        maps o's points to (u, v, 0).
    """
    p = np.asarray(object_points, dtype=float)
    centroid = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - centroid)
    rot = vt.copy()  # rows: the plane's two axes, then its normal
    if np.linalg.det(rot) < 0:
        rot[2] = -rot[2]
    T_k_o = np.eye(4)
    T_k_o[:3, :3] = rot
    T_k_o[:3, 3] = -rot @ centroid
    uv = ((p - centroid) @ rot.T)[:, :2]
    return np.ascontiguousarray(uv), T_k_o


@njit
def _dlt_homography(uv: np.ndarray, xy: np.ndarray, out: np.ndarray) -> bool:
    """out (3, 3) with out[2, 2] = 1, xy ~ out (uv, 1), by the normalized DLT of N > 4 point pairs (the
    eigenvector of A^T A of least eigenvalue, both point sets moved to zero mean and mean distance
    sqrt 2, Hartley & Zisserman alg. 4.2); False when it is degenerate."""
    n = uv.shape[0]
    tu = np.zeros(3)  # (mean x, mean y, scale) of each set
    tx = np.zeros(3)
    for i in range(n):
        tu[0] += uv[i, 0] / n
        tu[1] += uv[i, 1] / n
        tx[0] += xy[i, 0] / n
        tx[1] += xy[i, 1] / n
    for i in range(n):
        tu[2] += math.hypot(uv[i, 0] - tu[0], uv[i, 1] - tu[1]) / n
        tx[2] += math.hypot(xy[i, 0] - tx[0], xy[i, 1] - tx[1]) / n
    if not (tu[2] > 0.0 and tx[2] > 0.0):
        return False
    su, sx = math.sqrt(2.0) / tu[2], math.sqrt(2.0) / tx[2]
    ata = np.zeros((9, 9))
    row = np.empty(9)
    for i in range(n):
        a, b = (uv[i, 0] - tu[0]) * su, (uv[i, 1] - tu[1]) * su
        x, y = (xy[i, 0] - tx[0]) * sx, (xy[i, 1] - tx[1]) * sx
        for r in range(2):
            row[:] = 0.0
            if r == 0:
                row[0], row[1], row[2] = a, b, 1.0
                row[6], row[7], row[8] = -x * a, -x * b, -x
            else:
                row[3], row[4], row[5] = a, b, 1.0
                row[6], row[7], row[8] = -y * a, -y * b, -y
            for j in range(9):
                for k in range(9):
                    ata[j, k] += row[j] * row[k]
    w, v = np.linalg.eigh(ata)
    if not (w[1] > 1e-12 * max(w[8], 1e-300)):
        return False  # a null space of two or more dimensions: no unique homography
    hn = np.empty((3, 3))
    for i in range(3):  # entry by entry: numba's reshape of the eigenvector column read it in the wrong order
        for j in range(3):
            hn[i, j] = v[3 * i + j, 0]
    # undo the normalizations: H = Tx^-1 Hn Tu
    # (filled entry by entry: nested-list arrays compile far more than these nine entries; see mat3)
    tu_m = np.zeros((3, 3))
    tu_m[0, 0], tu_m[0, 2], tu_m[1, 1], tu_m[1, 2], tu_m[2, 2] = su, -su * tu[0], su, -su * tu[1], 1.0
    tx_inv = np.zeros((3, 3))
    tx_inv[0, 0], tx_inv[0, 2], tx_inv[1, 1], tx_inv[1, 2], tx_inv[2, 2] = 1.0 / sx, tx[0], 1.0 / sx, tx[1], 1.0
    h = mul3(tx_inv, mul3(hn, tu_m))
    h22 = h[2, 2]
    if h22 == 0.0 or not math.isfinite(h22):
        return False
    for i in range(3):
        for j in range(3):
            out[i, j] = h[i, j] / h22
            if not math.isfinite(out[i, j]):
                return False
    return True


@njit
def _ippe_rotations(h: np.ndarray, r1: np.ndarray, r2: np.ndarray) -> bool:
    """IPPE's two rotations R_c_k of the plane from its homography h (h[2, 2] = 1, the plane's origin at
    uv = 0): Collins & Bartoli 2014, eqs. 17-23. False when h's Jacobian there is degenerate."""
    p, q = h[0, 2], h[1, 2]  # the image of the plane's origin
    # the Jacobian of the homography at the origin
    j00, j01 = h[0, 0] - h[2, 0] * p, h[0, 1] - h[2, 1] * p
    j10, j11 = h[1, 0] - h[2, 0] * q, h[1, 1] - h[2, 1] * q
    # Rv: the rotation about (p, q, 1) x z that takes the optical axis z to the ray (p, q, 1)
    nrm = math.sqrt(p * p + q * q + 1.0)
    ax, ay, az = p / nrm, q / nrm, 1.0 / nrm
    d = 1.0 / (1.0 + az)  # az > 0: the ray is in front
    rv = np.empty((3, 3))
    rv[0, 0], rv[0, 1], rv[0, 2] = 1.0 - ax * ax * d, -ax * ay * d, ax
    rv[1, 0], rv[1, 1], rv[1, 2] = -ax * ay * d, 1.0 - ay * ay * d, ay
    rv[2, 0], rv[2, 1], rv[2, 2] = -ax, -ay, 1.0 - (ax * ax + ay * ay) * d
    # B = [I2 | -(p, q)] Rv[:, :2]; A = B^-1 J (eq. 19)
    b00, b01 = rv[0, 0] - p * rv[2, 0], rv[0, 1] - p * rv[2, 1]
    b10, b11 = rv[1, 0] - q * rv[2, 0], rv[1, 1] - q * rv[2, 1]
    det = b00 * b11 - b01 * b10
    if det == 0.0 or not math.isfinite(det):
        return False
    a00 = (b11 * j00 - b01 * j10) / det
    a01 = (b11 * j01 - b01 * j11) / det
    a10 = (-b10 * j00 + b00 * j10) / det
    a11 = (-b10 * j01 + b00 * j11) / det
    # gamma: A's largest singular value (eq. 20)
    s00, s01, s11 = a00 * a00 + a01 * a01, a00 * a10 + a01 * a11, a10 * a10 + a11 * a11
    gamma = math.sqrt(0.5 * (s00 + s11 + math.sqrt((s00 - s11) ** 2 + 4.0 * s01 * s01)))
    if not (gamma > 0.0 and math.isfinite(gamma)):
        return False
    c00, c01, c10, c11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
    # the third row of the 3x2 block completes both columns to unit length; its sign pair gives the two
    # solutions, the sign between its entries makes the columns orthogonal (eqs. 21-22)
    e0 = math.sqrt(max(0.0, 1.0 - c00 * c00 - c10 * c10))
    e1 = math.sqrt(max(0.0, 1.0 - c01 * c01 - c11 * c11))
    if -c00 * c01 - c10 * c11 < 0.0:
        e1 = -e1
    for sol in range(2):
        out = r1 if sol == 0 else r2
        s = 1.0 if sol == 0 else -1.0
        m = np.empty((3, 3))
        m[0, 0], m[0, 1] = c00, c01
        m[1, 0], m[1, 1] = c10, c11
        m[2, 0], m[2, 1] = s * e0, s * e1
        m[0, 2] = m[1, 0] * m[2, 1] - m[2, 0] * m[1, 1]
        m[1, 2] = m[2, 0] * m[0, 1] - m[0, 0] * m[2, 1]
        m[2, 2] = m[0, 0] * m[1, 1] - m[1, 0] * m[0, 1]
        for i in range(3):
            for j in range(3):
                out[i, j] = rv[i, 0] * m[0, j] + rv[i, 1] * m[1, j] + rv[i, 2] * m[2, j]
    return True


@njit
def _translation(uv: np.ndarray, xy: np.ndarray, r: np.ndarray, t: np.ndarray) -> bool:
    """t (3,) minimizing the algebraic error of X_i = R (u_i, v_i, 0) + t against x_i X_i,z = X_i,x and
    y_i X_i,z = X_i,y, the linear least squares of Collins & Bartoli 2014, sec. 5; False if singular."""
    m = np.zeros((3, 3))
    rhs = np.zeros(3)
    for i in range(uv.shape[0]):
        px = r[0, 0] * uv[i, 0] + r[0, 1] * uv[i, 1]
        py = r[1, 0] * uv[i, 0] + r[1, 1] * uv[i, 1]
        pz = r[2, 0] * uv[i, 0] + r[2, 1] * uv[i, 1]
        x, y = xy[i, 0], xy[i, 1]
        # rows (1, 0, -x) t = x pz - px and (0, 1, -y) t = y pz - py
        bx, by = x * pz - px, y * pz - py
        m[0, 0] += 1.0
        m[0, 2] -= x
        m[1, 1] += 1.0
        m[1, 2] -= y
        m[2, 2] += x * x + y * y
        rhs[0] += bx
        rhs[1] += by
        rhs[2] -= x * bx + y * by
    m[2, 0], m[2, 1] = m[0, 2], m[1, 2]
    return _solve_spd(m, rhs, t)


@njit
def _solve_spd(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> bool:
    """out = a^-1 b for a symmetric positive definite a (n, n), by Cholesky; False when a is not positive
    definite to working precision."""
    c = np.empty_like(a)
    if not cholesky_factor(a, c, 1e-14):
        return False
    cholesky_solve(c, b, out)
    return True


@njit
def reprojection_error(uv: np.ndarray, xy: np.ndarray, r: np.ndarray, t: np.ndarray) -> float:
    """The sum of squared normalized reprojection errors of the plane points uv (N, 2) seen at xy (N, 2)
    with pose R_c_k, t_c_k; inf when a point is not in front of the camera."""
    err = 0.0
    for i in range(uv.shape[0]):
        z = r[2, 0] * uv[i, 0] + r[2, 1] * uv[i, 1] + t[2]
        if not (z > 0.0):
            return math.inf
        dx = (r[0, 0] * uv[i, 0] + r[0, 1] * uv[i, 1] + t[0]) / z - xy[i, 0]
        dy = (r[1, 0] * uv[i, 0] + r[1, 1] * uv[i, 1] + t[1]) / z - xy[i, 1]
        err += dx * dx + dy * dy
    return err


@njit
def refine(uv: np.ndarray, xy: np.ndarray, r: np.ndarray, t: np.ndarray) -> float:
    """Gauss-Newton on the reprojection error from the pose (r, t), updated in place: R <- exp([w]x) R,
    t <- t + dt, each step kept only if it lowers the error (so the error never rises). Returns the
    final error (``reprojection_error``)."""
    err = reprojection_error(uv, xy, r, t)
    if not math.isfinite(err):
        return err
    jtj = np.empty((6, 6))
    jtr = np.empty(6)
    step = np.empty(6)
    jac = np.empty((2, 6))
    r_new = np.empty((3, 3))
    t_new = np.empty(3)
    dr = np.empty((3, 3))
    for _ in range(MAX_ITERATIONS):
        jtj[:] = 0.0
        jtr[:] = 0.0
        for i in range(uv.shape[0]):
            # q = R (u, v, 0), X = q + t; dX = dt + w x q = dt - [q]x w
            qx = r[0, 0] * uv[i, 0] + r[0, 1] * uv[i, 1]
            qy = r[1, 0] * uv[i, 0] + r[1, 1] * uv[i, 1]
            qz = r[2, 0] * uv[i, 0] + r[2, 1] * uv[i, 1]
            x, y, z = qx + t[0], qy + t[1], qz + t[2]
            iz = 1.0 / z
            px, py = x * iz, y * iz
            res0, res1 = px - xy[i, 0], py - xy[i, 1]
            # d(x/z, y/z)/dX = [[1/z, 0, -x/z^2], [0, 1/z, -y/z^2]], times [I | -[q]x]
            jac[0, 0], jac[0, 1], jac[0, 2] = iz, 0.0, -px * iz
            jac[1, 0], jac[1, 1], jac[1, 2] = 0.0, iz, -py * iz
            for k in range(2):
                a0, a1, a2 = jac[k, 0], jac[k, 1], jac[k, 2]
                # (a^T (-[q]x))_j = (q x a)_j
                jac[k, 3] = qy * a2 - qz * a1
                jac[k, 4] = qz * a0 - qx * a2
                jac[k, 5] = qx * a1 - qy * a0
            for j in range(6):
                jtr[j] += jac[0, j] * res0 + jac[1, j] * res1
                for k in range(j, 6):
                    jtj[j, k] += jac[0, j] * jac[0, k] + jac[1, j] * jac[1, k]
        for j in range(6):
            jtr[j] = -jtr[j]
            for k in range(j):
                jtj[j, k] = jtj[k, j]
        if not _solve_spd(jtj, jtr, step):
            break
        predicted = 0.0  # the decrease the linear model promises, step^T (-J^T r)
        for j in range(6):
            predicted += step[j] * jtr[j]
        wx, wy, wz = step[3], step[4], step[5]
        a, b, _ = exp_coefficients(wx * wx + wy * wy + wz * wz)
        rodrigues(wx, wy, wz, a, b, dr)
        for i in range(3):
            t_new[i] = t[i] + step[i]
            for j in range(3):
                r_new[i, j] = dr[i, 0] * r[0, j] + dr[i, 1] * r[1, j] + dr[i, 2] * r[2, j]
        new = reprojection_error(uv, xy, r_new, t_new)
        if not (new <= err):
            break
        err = new
        for i in range(3):  # element by element: a slice copy compiles numpy's shape-mismatch message
            t[i] = t_new[i]
            for j in range(3):
                r[i, j] = r_new[i, j]
        if predicted <= DECREASE_TOL * err:
            break
    return err


@njit
def planar_pnp_into(uv: np.ndarray, xy: np.ndarray, t_c_k: np.ndarray, status: np.ndarray, refined: bool) -> None:
    """T_c_k (B, 4, 4) of the plane points uv (N, 2) (``planar_frame``) from B views xy (B, N, 2), in
    place; status (B,) int8 gets OK, NO_HOMOGRAPHY or NO_POSE per view (a failed view's pose is left
    untouched). Of IPPE's two poses the one of lower reprojection error is kept; with ``refined`` both
    are refined first (``refine``)."""
    h = np.empty((3, 3))
    rots = np.empty((2, 3, 3))
    ts = np.empty((2, 3))
    for b in range(xy.shape[0]):
        v = xy[b]
        found = four_point_homography(uv, v, h) if uv.shape[0] == 4 else _dlt_homography(uv, v, h)
        if not found or not _ippe_rotations(h, rots[0], rots[1]):
            status[b] = NO_HOMOGRAPHY
            continue
        best, best_err = -1, math.inf
        for s in range(2):
            if _translation(uv, v, rots[s], ts[s]):
                e = refine(uv, v, rots[s], ts[s]) if refined else reprojection_error(uv, v, rots[s], ts[s])
                if e < best_err:
                    best, best_err = s, e
        if best < 0:
            status[b] = NO_POSE
            continue
        out = t_c_k[b]
        for i in range(3):
            for j in range(3):
                out[i, j] = rots[best, i, j]
            out[i, 3] = ts[best, i]
            out[3, i] = 0.0
        out[3, 3] = 1.0
        status[b] = OK
