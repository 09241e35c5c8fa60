"""Compiled kernels of the homography laws: the homography of four points, its Euclidean decomposition
(Malis & Vargas 2007, as OpenCV's ``decomposeHomographyMat`` computes it), the choice of solution, and
the 2 1/2 D law (``ibvs_gym.controllers.hybrid``), batched over cameras.

Why by hand: OpenCV's ``findHomography``, ``decomposeHomographyMat`` and
``filterHomographyDecompByVisibleRefpoints`` take one camera per call, and the Python around them cost
about 300 times plain IBVS's batched step per camera (``make speed``). Here one compiled pass serves the
whole batch; ``tests/test_homography_kernels.py`` holds it equal to OpenCV's calls on 10^4 random views,
degenerate ones included.

Four points fix the homography exactly, so no least squares is needed: with A the projective map that
sends the canonical basis and (1, 1, 1) to the desired points and B the one to the current points,
H = B A^-1 (Heckbert 1989, "Fundamentals of texture mapping", sec. 2.2.3). OpenCV solves the same
equations through a 9x9 eigenproblem after converting the points to float32, so the two agree to that
precision (~1e-7 relative), not to the last bit.

References:
    Malis & Vargas, "Deeper understanding of the homography decomposition for vision-based control",
    INRIA RR-6303, 2007, sec. 3 (the analytic decomposition; OpenCV's ``HomographyDecompInria``).
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym._numba import njit
from ibvs_gym.controllers.mat3 import all_finite, det3, gram3, inverse3, matvec3, mul3, solve3

#: OpenCV's ``HomographyDecompInria``: H is taken for a rotation when every entry of H^T H - I is below this.
ROTATION_EPSILON = 0.001


#: Three of the four points count as collinear (no homography) when their triangle's area is below this
#: fraction of the largest squared distance between the points. OpenCV, which rounds the points to
#: float32 first, may instead return a homography of the rounding.
COLLINEAR = 1e-9


@njit
def _basis_map(p: np.ndarray, out: np.ndarray) -> bool:
    """out (3, 3): the projective map of e1, e2, e3, (1, 1, 1) to the four points p (4, 2); False when
    three of them are collinear (no such map; see COLLINEAR)."""
    # [p1 p2 p3] lam = p4 by Cramer's rule (each determinant twice a triangle's area), then lam_i p_i
    a00, a01, a02 = p[0, 0], p[1, 0], p[2, 0]
    a10, a11, a12 = p[0, 1], p[1, 1], p[2, 1]
    x, y = p[3, 0], p[3, 1]
    det = a00 * (a11 - a12) + a01 * (a12 - a10) + a02 * (a10 - a11)
    d0 = x * (a11 - a12) + a01 * (a12 - y) + a02 * (y - a11)
    d1 = a00 * (y - a12) + x * (a12 - a10) + a02 * (a10 - y)
    d2 = a00 * (a11 - y) + a01 * (y - a10) + x * (a10 - a11)
    far = 0.0
    for i in range(4):
        for j in range(i + 1, 4):
            far = max(far, (p[i, 0] - p[j, 0]) ** 2 + (p[i, 1] - p[j, 1]) ** 2)
    small = COLLINEAR * far
    if not (abs(det) > small and abs(d0) > small and abs(d1) > small and abs(d2) > small):
        return False  # NaN too
    lam = (d0 / det, d1 / det, d2 / det)
    for j in range(3):
        out[0, j] = lam[j] * p[j, 0]
        out[1, j] = lam[j] * p[j, 1]
        out[2, j] = lam[j]
    return True


@njit
def four_point_homography(xy_star: np.ndarray, xy: np.ndarray, out: np.ndarray) -> bool:
    """out (3, 3), xy ~ out xy*, of four point pairs (4, 2), scaled so that out[2, 2] = 1 (OpenCV's
    ``findHomography``); False when there is none (three points collinear in either view)."""
    a = np.empty((3, 3))
    b = np.empty((3, 3))
    a_inv = np.empty((3, 3))
    if not (_basis_map(xy_star, a) and _basis_map(xy, b) and inverse3(a, a_inv)):
        return False
    for i in range(3):
        for j in range(3):
            out[i, j] = b[i, 0] * a_inv[0, j] + b[i, 1] * a_inv[1, j] + b[i, 2] * a_inv[2, j]
    h22 = out[2, 2]
    if h22 == 0.0 or not math.isfinite(h22):
        return False
    for i in range(3):
        for j in range(3):
            out[i, j] /= h22
    for i in range(3):
        for j in range(3):
            if not math.isfinite(out[i, j]):
                return False
    return True


@njit
def middle_singular_value(h: np.ndarray) -> float:
    """The middle singular value of a 3x3 matrix: the square root of the middle eigenvalue of H^T H, by
    cyclic Jacobi rotations. Accurate where two singular values meet (a translation along the optical
    axis, a pure rotation), where the closed form of a cubic's roots loses half the digits and the
    decomposition's branches then follow the rounding (it failed Gans et al.'s second task)."""
    a = gram3(h)
    for _ in range(16):
        off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
        if off <= 1e-40 * (a[0, 0] * a[0, 0] + a[1, 1] * a[1, 1] + a[2, 2] * a[2, 2]):
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            apq = a[p, q]
            if apq == 0.0:
                continue
            # the rotation that zeroes a[p, q], applied in place (Golub & Van Loan, alg. 8.4.1)
            theta = (a[q, q] - a[p, p]) / (2.0 * apq)
            t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            sn = t * c
            a[p, p] -= t * apq
            a[q, q] += t * apq
            a[p, q] = a[q, p] = 0.0
            r = 3 - p - q  # the third index
            arp, arq = a[r, p], a[r, q]
            a[r, p] = a[p, r] = c * arp - sn * arq
            a[r, q] = a[q, r] = sn * arp + c * arq
    e0, e1, e2 = a[0, 0], a[1, 1], a[2, 2]
    middle = max(min(e0, e1), min(max(e0, e1), e2))
    return math.sqrt(max(middle, 0.0))


@njit
def _minor(s: np.ndarray, row: int, col: int) -> float:
    """OpenCV's ``oppositeOfMinor``: minus the (row, col) minor of S."""
    x1 = 1 if col == 0 else 0
    x2 = 1 if col == 2 else 2
    y1 = 1 if row == 0 else 0
    y2 = 1 if row == 2 else 2
    return s[y1, x2] * s[y2, x1] - s[y1, x1] * s[y2, x2]


@njit
def _sign(x: float) -> float:
    return 1.0 if x >= 0 else -1.0


@njit
def _rotation_of(hn: np.ndarray, ts: np.ndarray, n: np.ndarray, v: float, out: np.ndarray) -> None:
    """out = Hn (I - (2 / v) t* n^T), its sign flipped if its determinant is negative (OpenCV's
    ``findRmatFrom_tstar_n``)."""
    m = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            m[i, j] = (1.0 if i == j else 0.0) - 2.0 / v * ts[i] * n[j]
    r = mul3(hn, m)
    sign = -1.0 if det3(r) < 0 else 1.0
    for i in range(3):
        for j in range(3):
            out[i, j] = sign * r[i, j]


@njit
def decompose(hn: np.ndarray, rs: np.ndarray, ts: np.ndarray, ns: np.ndarray) -> int:
    """The solutions (R, t, n) of a Euclidean homography Hn (3, 3), scaled to a middle singular value of
    1, into rs (4, 3, 3), ts (4, 3), ns (4, 3); returns how many (4, or 1 when Hn is a rotation within
    ROTATION_EPSILON: R = Hn, t = n = 0). OpenCV's ``HomographyDecompInria::decompose``, step by step,
    but for the clamps below (where OpenCV's result is not finite)."""
    s = gram3(hn)
    for i in range(3):
        s[i, i] -= 1.0
    big = 0.0  # OpenCV's norm(S, NORM_INF): the largest entry (its norms of a Mat are entrywise)
    for i in range(3):
        for j in range(3):
            big = max(big, abs(s[i, j]))
    if big < ROTATION_EPSILON:
        for i in range(3):
            for j in range(3):
                rs[0, i, j] = hn[i, j]
            ts[0, i] = ns[0, i] = 0.0
        return 1
    # The minors, v^2 / 4 and n_t^2 are never negative in exact arithmetic (Malis & Vargas 2007, sec. 3.1);
    # OpenCV takes their square roots as they come, so a rounding below zero there gives NaN (where two
    # singular values of H meet: a small translation, seen from a camera turned about its centre). Here
    # they are clamped at zero, which keeps the solution instead.
    minors = np.empty(6)
    where = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
    for k in range(6):  # runtime indices: constant ones compile _minor once per (row, col) literal
        minors[k] = _minor(s, where[k][0], where[k][1])
    m00, m11, m22 = max(minors[0], 0.0), max(minors[1], 0.0), max(minors[2], 0.0)
    rt00, rt11, rt22 = math.sqrt(m00), math.sqrt(m11), math.sqrt(m22)
    e12, e02, e01 = _sign(minors[3]), _sign(minors[4]), _sign(minors[5])
    n00, n11, n22 = abs(s[0, 0]), abs(s[1, 1]), abs(s[2, 2])
    indx = 0
    if n00 < n11:
        indx = 1
        if n11 < n22:
            indx = 2
    elif n00 < n22:
        indx = 2
    npa = np.empty(3)
    npb = np.empty(3)
    if indx == 0:
        npa[0], npb[0] = s[0, 0], s[0, 0]
        npa[1], npb[1] = s[0, 1] + rt22, s[0, 1] - rt22
        npa[2], npb[2] = s[0, 2] + e12 * rt11, s[0, 2] - e12 * rt11
    elif indx == 1:
        npa[0], npb[0] = s[0, 1] + rt22, s[0, 1] - rt22
        npa[1], npb[1] = s[1, 1], s[1, 1]
        npa[2], npb[2] = s[1, 2] - e02 * rt00, s[1, 2] + e02 * rt00
    else:
        npa[0], npb[0] = s[0, 2] + e01 * rt11, s[0, 2] - e01 * rt11
        npa[1], npb[1] = s[1, 2] + rt00, s[1, 2] - rt00
        npa[2], npb[2] = s[2, 2], s[2, 2]
    trace = s[0, 0] + s[1, 1] + s[2, 2]
    v = 2.0 * math.sqrt(max(1.0 + trace - m00 - m11 - m22, 0.0))
    esii = _sign(s[indx, indx])
    r = math.sqrt(max(2.0 + trace + v, 0.0))
    n_t = math.sqrt(max(2.0 + trace - v, 0.0))
    norm_a = math.sqrt(npa[0] ** 2 + npa[1] ** 2 + npa[2] ** 2)
    norm_b = math.sqrt(npb[0] ** 2 + npb[1] ** 2 + npb[2] ** 2)
    na, nb = np.empty(3), np.empty(3)
    ta_star, tb_star = np.empty(3), np.empty(3)
    half = 0.5 * n_t
    for i in range(3):  # scalar loops: an array expression compiles a ufunc each (``make speed``'s first-call table)
        na[i] = npa[i] / norm_a
        nb[i] = npb[i] / norm_b
    for i in range(3):
        ta_star[i] = half * (esii * r * nb[i] - n_t * na[i])
        tb_star[i] = half * (esii * r * na[i] - n_t * nb[i])
    t = np.empty(3)
    for k, t_star, nk in ((0, ta_star, na), (2, tb_star, nb)):
        _rotation_of(hn, t_star, nk, v, rs[k])
        matvec3(rs[k], t_star, t)
        for i in range(3):
            for j in range(3):
                rs[k + 1, i, j] = rs[k, i, j]
            ts[k, i], ts[k + 1, i] = t[i], -t[i]
            ns[k, i], ns[k + 1, i] = nk[i], -nk[i]
    return 4


@njit
def _nearest_rotation(h: np.ndarray) -> np.ndarray:
    """U diag(1, 1, det(U V^T)) V^T of H = U S V^T."""
    u, _, vt = np.linalg.svd(h)
    uvt = mul3(u, vt)
    if det3(uvt) >= 0:
        return uvt
    for i in range(3):
        u[i, 2] = -u[i, 2]
    return mul3(u, vt)


@njit
def homography_motion_into(xy: np.ndarray, xy_star: np.ndarray, r_cd_c: np.ndarray, h_e: np.ndarray) -> bool:
    """c*Rc and the Euclidean homography H (x ~ H x*) of one camera's four point pairs (4, 2), chosen as
    ``hybrid.homography_motion`` chooses among OpenCV's solutions: the finite ones, those that keep every
    point in front of both cameras (OpenCV's ``filterHomographyDecompByVisibleRefpoints``, on the points
    rounded to float32 as OpenCV takes them; all of them when none does), of those the ones that keep every
    desired point in front of the current camera in float64 (all when none does), and of those the normal
    nearest the desired optical axis. False when the points give no homography."""
    h = np.empty((3, 3))
    if not four_point_homography(xy_star, xy, h):
        return False
    sigma = middle_singular_value(h)
    hn = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            hn[i, j] = h[i, j] / sigma
    rs = np.empty((4, 3, 3))
    ts = np.empty((4, 3))
    ns = np.empty((4, 3))
    count = decompose(hn, rs, ts, ns)
    finite = np.zeros(4, dtype=np.bool_)
    any_finite = False
    for k in range(count):
        finite[k] = all_finite(rs[k]) and all_finite(ts[k]) and all_finite(ns[k])
        any_finite = any_finite or finite[k]
    if not any_finite:
        # as hybrid.homography_motion: a pure rotation, R the nearest rotation to H, t = 0
        rot = _nearest_rotation(h)
        for i in range(3):
            for j in range(3):
                r_cd_c[i, j] = rot[j, i]
                h_e[i, j] = rot[i, j]
        return True
    keep = np.zeros(4, dtype=np.bool_)
    any_keep = False
    rn = np.empty(3)
    for k in range(count):
        if not finite[k]:
            continue
        matvec3(rs[k], ns[k], rn)
        ok = True
        for j in range(xy.shape[0]):
            px, py = np.float32(xy_star[j, 0]), np.float32(xy_star[j, 1])
            cx, cy = np.float32(xy[j, 0]), np.float32(xy[j, 1])
            prev = ns[k, 0] * px + ns[k, 1] * py + ns[k, 2]
            curr = rn[0] * cx + rn[1] * cy + rn[2]
            if prev <= 0 or curr <= 0:
                ok = False
        keep[k] = ok
        any_keep = any_keep or ok
    if not any_keep:
        for k in range(4):
            keep[k] = finite[k]
    front = np.zeros(4, dtype=np.bool_)
    any_front = False
    for k in range(count):
        if keep[k]:  # the third row of H_k = R_k + t_k n_k^T
            h20 = rs[k, 2, 0] + ts[k, 2] * ns[k, 0]
            h21 = rs[k, 2, 1] + ts[k, 2] * ns[k, 1]
            h22 = rs[k, 2, 2] + ts[k, 2] * ns[k, 2]
            low = math.inf
            for j in range(xy_star.shape[0]):
                low = min(low, h20 * xy_star[j, 0] + h21 * xy_star[j, 1] + h22)
            front[k] = low > 0
            any_front = any_front or front[k]
    if not any_front:
        for k in range(4):
            front[k] = keep[k]
    best = -1
    for k in range(count):
        if front[k] and (best < 0 or ns[k, 2] > ns[best, 2]):
            best = k
    for i in range(3):
        for j in range(3):
            r_cd_c[i, j] = rs[best, j, i]
            h_e[i, j] = rs[best, i, j] + ts[best, i] * ns[best, j]
    return True


@njit
def opencv_thetau(rot: np.ndarray) -> tuple[float, float, float]:
    """theta u of a 3x3 matrix as OpenCV's ``cv2.Rodrigues`` computes it, step by step: the matrix made
    orthonormal (U V^T of its SVD), theta = acos of the trace's cosine, and within sin(theta) < 1e-5 of pi
    OpenCV's choice of the axis's signs (which decides the direction of a half-turn's rotation)."""
    r = rot
    gram = gram3(rot)
    off = 0.0
    for i in range(3):
        for j in range(3):
            off = max(off, abs(gram[i, j] - (1.0 if i == j else 0.0)))
    if off > 1e-12:  # orthonormal already (every decomposed solution, to rounding): OpenCV's SVD changes nothing
        u, _, vt = np.linalg.svd(rot)
        r = mul3(u, vt)
    rx, ry, rz = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    s = math.sqrt((rx * rx + ry * ry + rz * rz) * 0.25)
    c = min(1.0, max(-1.0, (r[0, 0] + r[1, 1] + r[2, 2] - 1.0) * 0.5))
    theta = math.acos(c)
    if s >= 1e-5:
        k = theta / (2.0 * s)
        return rx * k, ry * k, rz * k
    if c > 0:
        return 0.0, 0.0, 0.0
    rx = math.sqrt(max((r[0, 0] + 1.0) * 0.5, 0.0))
    ry = math.sqrt(max((r[1, 1] + 1.0) * 0.5, 0.0)) * (-1.0 if r[0, 1] < 0 else 1.0)
    rz = math.sqrt(max((r[2, 2] + 1.0) * 0.5, 0.0)) * (-1.0 if r[0, 2] < 0 else 1.0)
    if abs(rx) < abs(ry) and abs(rx) < abs(rz) and (r[1, 2] > 0) != (ry * rz > 0):
        rz = -rz
    k = theta / math.sqrt(rx * rx + ry * ry + rz * rz)
    return rx * k, ry * k, rz * k


@njit
def hybrid_law(
    xy: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray, gain: float, twist: np.ndarray, err: np.ndarray
) -> np.ndarray:
    """The 2 1/2 D twists (B, 6) and errors (B, 6) of ``hybrid.HybridVS`` for four-point views: xy (B, 4, 2),
    xy_star and z_star (B, 4, 2) and (B, 4). Returns (B,) which cameras failed (no homography, or the
    reference point behind the camera): their twist and error are left at zero."""
    nb_, n = xy.shape[0], xy.shape[1]
    failed = np.zeros(nb_, dtype=np.bool_)
    r_cd_c = np.empty((3, 3))
    h = np.empty((3, 3))
    normal, rhs, coef = np.empty((3, 3)), np.empty(3), np.empty(3)
    lw, lv, lvw = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    e, v, w = np.empty(6), np.empty(3), np.empty(3)
    for b in range(nb_):
        for i in range(6):
            twist[b, i] = err[b, i] = 0.0
        if not homography_motion_into(xy[b], xy_star[b], r_cd_c, h):
            failed[b] = True
            continue
        mx, my = 0.0, 0.0
        for j in range(n):
            mx += xy_star[b, j, 0] / n
            my += xy_star[b, j, 1] / n
        rho = h[2, 0] * mx + h[2, 1] * my + h[2, 2]  # Z_r / Z_r*
        if not rho > 0:
            failed[b] = True
            continue
        x = (h[0, 0] * mx + h[0, 1] * my + h[0, 2]) / rho
        y = (h[1, 0] * mx + h[1, 1] * my + h[1, 2]) / rho
        # the desired depth at the reference point, on the plane 1/Z = a x + b y + c through the desired
        # points (least squares, by its normal equations: rows (x_j, y_j, 1))
        normal.fill(0.0)
        rhs.fill(0.0)
        for j in range(n):
            row = (xy_star[b, j, 0], xy_star[b, j, 1], 1.0)
            for i in range(3):
                rhs[i] += row[i] * (1.0 / z_star[b, j])
                for k in range(3):
                    normal[i, k] += row[i] * row[k]
        if not solve3(normal, rhs, coef):
            failed[b] = True
            continue
        z_ref = 1.0 / (coef[0] * mx + coef[1] * my + coef[2])
        wx, wy, wz = opencv_thetau(r_cd_c)  # r_cd_c is finite: homography_motion_into chose a finite solution
        e[0], e[1], e[2], e[3], e[4], e[5] = x - mx, y - my, math.log(rho), wx, wy, wz
        _l_thetau(wx, wy, wz, lw)
        if not solve3(lw, e[3:], w):
            failed[b] = True
            continue
        for i in range(3):
            w[i] *= -gain
        lvw[0, 0], lvw[0, 1], lvw[0, 2] = x * y, -(1 + x * x), y
        lvw[1, 0], lvw[1, 1], lvw[1, 2] = 1 + y * y, -x * y, -x
        lvw[2, 0], lvw[2, 1], lvw[2, 2] = -y, x, 0.0
        scale = rho * z_ref
        lv[0, 0], lv[0, 1], lv[0, 2] = -1.0 / scale, 0.0, x / scale
        lv[1, 0], lv[1, 1], lv[1, 2] = 0.0, -1.0 / scale, y / scale
        lv[2, 0], lv[2, 1], lv[2, 2] = 0.0, 0.0, -1.0 / scale
        matvec3(lvw, w, rhs)
        for i in range(3):
            rhs[i] = -gain * e[i] - rhs[i]
        if not (solve3(lv, rhs, v) and all_finite(v) and all_finite(w)):
            failed[b] = True
            continue
        # element by element: a slice assignment compiles numpy's shape-mismatch message (``make speed``)
        for i in range(3):
            twist[b, i], twist[b, 3 + i] = v[i], w[i]
        for i in range(6):
            err[b, i] = e[i]
    return failed


@njit
def _l_thetau(wx: float, wy: float, wz: float, out: np.ndarray) -> None:
    """out (3, 3): the interaction matrix of theta u (``hybrid.l_thetau``), I - theta/2 [u]x + (1 - sinc
    theta / sinc^2 (theta/2)) [u]x^2."""
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    for i in range(3):
        for j in range(3):
            out[i, j] = 1.0 if i == j else 0.0
    if theta < 1e-12:
        return
    ux, uy, uz = wx / theta, wy / theta, wz / theta
    u = np.empty((3, 3))
    u[0, 0], u[0, 1], u[0, 2] = 0.0, -uz, uy
    u[1, 0], u[1, 1], u[1, 2] = uz, 0.0, -ux
    u[2, 0], u[2, 1], u[2, 2] = -uy, ux, 0.0
    uu = mul3(u, u)
    sinc = math.sin(theta) / theta
    half = 0.5 * theta
    sinc_half = math.sin(half) / half
    c = 1.0 - sinc / sinc_half**2
    for i in range(3):
        for j in range(3):
            out[i, j] += -half * u[i, j] + c * uu[i, j]
