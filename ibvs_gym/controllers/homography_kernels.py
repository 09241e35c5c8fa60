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
def _det3(a: np.ndarray) -> float:
    return (
        a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
        - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
        + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0])
    )


@njit
def _mul3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b of 3x3 matrices (a loop: numba's BLAS call costs more than the product at this size)."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
    return out


@njit
def _inverse3(a: np.ndarray, out: np.ndarray) -> bool:
    """out = a^-1 (3, 3) by the adjugate; False when a is singular."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    if det == 0.0 or not math.isfinite(det):
        return False
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[1, 0] = c01 * inv
    out[2, 0] = c02 * inv
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * inv
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * inv
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv
    return True


@njit
def four_point_homography(xy_star: np.ndarray, xy: np.ndarray, out: np.ndarray) -> bool:
    """out (3, 3), xy ~ out xy*, of four point pairs (4, 2), scaled so that out[2, 2] = 1 (OpenCV's
    ``findHomography``); False when there is none (three points collinear in either view)."""
    a = np.empty((3, 3))
    b = np.empty((3, 3))
    a_inv = np.empty((3, 3))
    if not (_basis_map(xy_star, a) and _basis_map(xy, b) and _inverse3(a, a_inv)):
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
    a = _mul3(h.T, h)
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
    m = np.eye(3)
    for i in range(3):
        for j in range(3):
            m[i, j] -= 2.0 / v * ts[i] * n[j]
    r = _mul3(hn, m)
    if _det3(r) < 0:
        r = -r
    out[:, :] = r


@njit
def decompose(hn: np.ndarray, rs: np.ndarray, ts: np.ndarray, ns: np.ndarray) -> int:
    """The solutions (R, t, n) of a Euclidean homography Hn (3, 3), scaled to a middle singular value of
    1, into rs (4, 3, 3), ts (4, 3), ns (4, 3); returns how many (4, or 1 when Hn is a rotation within
    ROTATION_EPSILON: R = Hn, t = n = 0). OpenCV's ``HomographyDecompInria::decompose``, step by step,
    but for the clamps below (where OpenCV's result is not finite)."""
    s = _mul3(hn.T, hn)
    for i in range(3):
        s[i, i] -= 1.0
    big = 0.0  # OpenCV's norm(S, NORM_INF): the largest entry (its norms of a Mat are entrywise)
    for i in range(3):
        for j in range(3):
            big = max(big, abs(s[i, j]))
    if big < ROTATION_EPSILON:
        rs[0] = hn
        ts[0] = 0.0
        ns[0] = 0.0
        return 1
    # The minors, v^2 / 4 and n_t^2 are never negative in exact arithmetic (Malis & Vargas 2007, sec. 3.1);
    # OpenCV takes their square roots as they come, so a rounding below zero there gives NaN (where two
    # singular values of H meet: a small translation, seen from a camera turned about its centre). Here
    # they are clamped at zero, which keeps the solution instead.
    m00, m11, m22 = max(_minor(s, 0, 0), 0.0), max(_minor(s, 1, 1), 0.0), max(_minor(s, 2, 2), 0.0)
    rt00, rt11, rt22 = math.sqrt(m00), math.sqrt(m11), math.sqrt(m22)
    e12, e02, e01 = _sign(_minor(s, 1, 2)), _sign(_minor(s, 0, 2)), _sign(_minor(s, 0, 1))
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
    na = npa / math.sqrt(npa[0] ** 2 + npa[1] ** 2 + npa[2] ** 2)
    nb = npb / math.sqrt(npb[0] ** 2 + npb[1] ** 2 + npb[2] ** 2)
    half = 0.5 * n_t
    ta_star = half * (esii * r * nb - n_t * na)
    tb_star = half * (esii * r * na - n_t * nb)
    _rotation_of(hn, ta_star, na, v, rs[0])
    ta = rs[0] @ ta_star
    rs[1] = rs[0]
    ts[0], ts[1] = ta, -ta
    ns[0], ns[1] = na, -na
    _rotation_of(hn, tb_star, nb, v, rs[2])
    tb = rs[2] @ tb_star
    rs[3] = rs[2]
    ts[2], ts[3] = tb, -tb
    ns[2], ns[3] = nb, -nb
    return 4


@njit
def _nearest_rotation(h: np.ndarray) -> np.ndarray:
    """U diag(1, 1, det(U V^T)) V^T of H = U S V^T."""
    u, _, vt = np.linalg.svd(h)
    d = np.eye(3)
    d[2, 2] = np.linalg.det(u @ vt)
    return u @ d @ vt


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
    hn = h / middle_singular_value(h)
    rs = np.empty((4, 3, 3))
    ts = np.empty((4, 3))
    ns = np.empty((4, 3))
    count = decompose(hn, rs, ts, ns)
    finite = np.zeros(4, dtype=np.bool_)
    any_finite = False
    for k in range(count):
        finite[k] = np.isfinite(rs[k]).all() and np.isfinite(ts[k]).all() and np.isfinite(ns[k]).all()
        any_finite = any_finite or finite[k]
    if not any_finite:
        # as hybrid.homography_motion: a pure rotation, R the nearest rotation to H, t = 0
        rot = _nearest_rotation(h)
        r_cd_c[:, :] = rot.T
        h_e[:, :] = rot
        return True
    keep = np.zeros(4, dtype=np.bool_)
    any_keep = False
    for k in range(count):
        if not finite[k]:
            continue
        rn = rs[k] @ ns[k]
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
        keep[:] = finite
    front = np.zeros(4, dtype=np.bool_)
    any_front = False
    for k in range(count):
        if keep[k]:
            hk = rs[k] + np.outer(ts[k], ns[k])
            low = math.inf
            for j in range(xy_star.shape[0]):
                low = min(low, hk[2, 0] * xy_star[j, 0] + hk[2, 1] * xy_star[j, 1] + hk[2, 2])
            front[k] = low > 0
            any_front = any_front or front[k]
    if not any_front:
        front[:] = keep
    best = -1
    for k in range(count):
        if front[k] and (best < 0 or ns[k, 2] > ns[best, 2]):
            best = k
    r_cd_c[:, :] = rs[best].T
    h_e[:, :] = rs[best] + np.outer(ts[best], ns[best])
    return True


@njit
def opencv_thetau(rot: np.ndarray) -> tuple[float, float, float]:
    """theta u of a 3x3 matrix as OpenCV's ``cv2.Rodrigues`` computes it, step by step: the matrix made
    orthonormal (U V^T of its SVD), theta = acos of the trace's cosine, and within sin(theta) < 1e-5 of pi
    OpenCV's choice of the axis's signs (which decides the direction of a half-turn's rotation)."""
    r = rot
    gram = _mul3(rot.T, rot)
    off = 0.0
    for i in range(3):
        for j in range(3):
            off = max(off, abs(gram[i, j] - (1.0 if i == j else 0.0)))
    if off > 1e-12:  # orthonormal already (every decomposed solution, to rounding): OpenCV's SVD changes nothing
        u, _, vt = np.linalg.svd(rot)
        r = u @ vt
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
def _solve3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    inv = np.empty((3, 3))
    if not _inverse3(a, inv):
        return np.full(3, np.nan)
    return inv @ b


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
    plane = np.empty((n, 3))
    for b in range(nb_):
        twist[b] = 0.0
        err[b] = 0.0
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
        # the desired depth at the reference point, on the plane through the desired points (least squares)
        for j in range(n):
            plane[j, 0], plane[j, 1], plane[j, 2] = xy_star[b, j, 0], xy_star[b, j, 1], 1.0
        coef = _solve3(plane.T @ plane, plane.T @ (1.0 / z_star[b]))
        z_ref = 1.0 / (coef[0] * mx + coef[1] * my + coef[2])
        wx, wy, wz = opencv_thetau(r_cd_c)  # r_cd_c is finite: homography_motion_into chose a finite solution
        e = np.array([x - mx, y - my, math.log(rho), wx, wy, wz])
        lw = _l_thetau(wx, wy, wz)
        w = -gain * _solve3(lw, e[3:])
        lvw = np.array([[x * y, -(1 + x * x), y], [1 + y * y, -x * y, -x], [-y, x, 0.0]])
        lv = np.array([[-1.0, 0.0, x], [0.0, -1.0, y], [0.0, 0.0, -1.0]]) / (rho * z_ref)
        v = _solve3(lv, -gain * e[:3] - lvw @ w)
        if not (np.isfinite(v).all() and np.isfinite(w).all()):
            failed[b] = True
            continue
        twist[b, :3] = v
        twist[b, 3:] = w
        err[b] = e
    return failed


@njit
def _l_thetau(wx: float, wy: float, wz: float) -> np.ndarray:
    """The interaction matrix of theta u (``hybrid.l_thetau``)."""
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    out = np.eye(3)
    if theta < 1e-12:
        return out
    ux, uy, uz = wx / theta, wy / theta, wz / theta
    u = np.array([[0.0, -uz, uy], [uz, 0.0, -ux], [-uy, ux, 0.0]])
    sinc = math.sin(theta) / theta
    half = 0.5 * theta
    sinc_half = math.sin(half) / half
    return out - half * u + (1.0 - sinc / sinc_half**2) * (u @ u)
