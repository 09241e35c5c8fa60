"""Image moments of a planar region: raw moments of a polygon, their interaction matrix, and the
normalized features of Tahri & Chaumette (x_n, y_n, a_n, alpha) with theirs.

Raw moments m_pq = integral over the region of x^p y^q dx dy (normalized image coordinates). For a
polygon with vertices (x_i, y_i) they are exact by Green's theorem (Steger 1996):

    m_pq = 1 / ((p+q+2)(p+q+1) C(p+q, p)) sum_i (x_{i-1} y_i - x_i y_{i-1})
           sum_{k<=p, l<=q} C(k+l, l) C(p+q-k-l, q-l) x_i^k x_{i-1}^(p-k) y_i^l y_{i-1}^(q-l),

signed by the vertex order; ``polygon_moments`` returns those of the region (the sign of m00 taken out).

For a planar object whose points satisfy 1/Z = A x + B y + C, the moments move under the camera twist
(v, w) as m_pq_dot = L_pq (v, w) with (Chaumette, IEEE T-RO 20(4), 2004, eq. 14)

    L_vx = -p (A m_pq + B m_{p-1,q+1} + C m_{p-1,q}) - A m_pq
    L_vy = -q (A m_{p+1,q-1} + B m_pq + C m_{p,q-1}) - B m_pq
    L_vz = (p+q+3)(A m_{p+1,q} + B m_{p,q+1} + C m_pq) - C m_pq
    L_wx = (p+q+3) m_{p,q+1} + q m_{p,q-1}
    L_wy = -(p+q+3) m_{p+1,q} - p m_{p-1,q}
    L_wz = p m_{p-1,q+1} - q m_{p+1,q-1}

(a moment with a negative index is zero), so ``moment_interaction_matrix`` needs the moments up to one
order more than the ones it differentiates. The normalized features (Tahri & Chaumette, IEEE T-RO 21(6),
2005) are a_n = Z* sqrt(a* / a), x_n = a_n x_g, y_n = a_n y_g (a = m00, x_g = m10 / m00, y_g = m01 /
m00, a* and Z* the area and depth at the desired pose) and alpha = atan2(2 mu11, mu20 - mu02) / 2 (the
orientation of the region's principal axis, from its centred moments); their interaction matrices
follow by the chain rule from the moments' (``feature_interaction_matrix``). At a desired pose parallel
to the target, the translational block of (x_n, y_n, a_n) is -I: translation and rotation decouple.
For the rotations about x and y of a centrally symmetric target, ``symmetric_invariants`` gives
(s_x, s_y) from the centred moments of orders 2 and 3 (ViSP's ``vpMomentCInvariant`` Sx, Sy);
``moment_features`` stacks the six (x_n, y_n, a_n, s_x, s_y, alpha) of ViSP's moment-polygon example.
Their interaction matrix is the chain rule again, the derivatives in the moments by the complex step.
``tests/test_moments.py`` checks the moments against quadrature, every matrix against finite
differences of the projection, and servoes ViSP's moment-polygon case (a 0.4 x 0.2 m rectangle, start
(-0.1, -0.1, 1.5 m, theta u (-20, -20, -30) deg), goal 1 m parallel, lambda = 0.4, dt = 0.04 s: L
current converges in 553 iterations to ||e||^2 < 1e-8, a camera path of 0.905 m against the 0.809 m
straight line; L desired 561 and 0.815 m; the mean 554 and 0.823 m). At that desired pose the
matrix is block triangular: (x_n, y_n, a_n) answer the translations with -I (and x_n, y_n the
rotations about y and x), s_x, s_y only those rotations, alpha only the rotation about z.

Degenerate cases raise: a region of zero area (the target seen edge-on); alpha is undefined for a
region whose second-order centred moments are isotropic (mu11 = 0, mu20 = mu02: a square or a disc) and
``feature_interaction_matrix`` refuses it.
"""

from __future__ import annotations

from math import comb
from typing import Any

import numpy as np

from ibvs_gym._checks import as_array

#: Regions of smaller area (normalized units) are refused.
MIN_AREA = 1e-12
#: alpha's denominator (2 mu11)^2 + (mu20 - mu02)^2 below this, relative to mu20^2 + mu02^2, is isotropic.
ISOTROPIC = 1e-10


def polygon_moments(xy: np.ndarray, order: int) -> np.ndarray:
    """Raw moments M (..., order + 1, order + 1) of polygons xy (..., N, 2), M[..., p, q] = m_pq for
    p + q <= order (0 above), of the region (either vertex order).

    Raises:
        ValueError: on a bad shape, non-finite vertices or a region of zero area.
    """
    v = as_array(xy, "xy")
    if v.ndim < 2 or v.shape[-1] != 2 or v.shape[-2] < 3:
        raise ValueError(f"xy must have shape (..., N, 2) with N >= 3, got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError("xy must be finite")
    if not isinstance(order, int) or not 0 <= order <= 10:
        raise ValueError(f"order must be an integer in [0, 10], got {order!r}")
    x, y = v[..., 0], v[..., 1]
    xp, yp = np.roll(x, 1, axis=-1), np.roll(y, 1, axis=-1)  # vertex i - 1
    cross = xp * y - x * yp
    M = np.zeros((*v.shape[:-2], order + 1, order + 1))
    # the powers once (the same values as x**k in the sum: the moments are unchanged, bitwise)
    px, pxp, py, pyp = ([a**k for k in range(order + 1)] for a in (x, xp, y, yp))
    for p in range(order + 1):
        for q in range(order + 1 - p):
            inner = np.zeros_like(x)
            for k in range(p + 1):
                for ll in range(q + 1):
                    c = comb(k + ll, ll) * comb(p + q - k - ll, q - ll)
                    inner += c * px[k] * pxp[p - k] * py[ll] * pyp[q - ll]
            M[..., p, q] = (cross * inner).sum(axis=-1) / ((p + q + 2) * (p + q + 1) * comb(p + q, p))
    sign = np.sign(M[..., 0, 0])
    if (np.abs(M[..., 0, 0]) < MIN_AREA).any():
        raise ValueError("xy: the region has zero area (the target seen edge-on)")
    return M * sign[..., None, None]


def image_moments(mask: np.ndarray, K: np.ndarray, order: int) -> np.ndarray:
    """Raw moments M (order + 1, order + 1) of the region of a binary image ``mask`` (H, W), as
    ``polygon_moments``'s: each pixel of the region (pixel (i, j) at u = j, v = i) counts as its
    footprint 1 / (fx fy) at its centre's normalized coordinates ((u - cx) / fx, (v - cy) / fy).

    The discrete sums approximate the region's integrals to within its boundary's pixels: for a
    rectangle 240 x 120 px, m00 to about 0.3 % (tests/test_photometric_mujoco.py).

    Raises:
        ValueError: on a bad shape or order, or an empty region.
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be a binary image (H, W), got shape {m.shape}")
    if not isinstance(order, int) or not 0 <= order <= 10:
        raise ValueError(f"order must be an integer in [0, 10], got {order!r}")
    Kf = as_array(K, "K")
    v, u = np.nonzero(m)
    if v.size == 0:
        raise ValueError("mask: the region is empty (the target is not in the image)")
    fx, fy, cx, cy = Kf[0, 0], Kf[1, 1], Kf[0, 2], Kf[1, 2]
    x, y = (u - cx) / fx, (v - cy) / fy
    xp, yp = np.vander(x, order + 1, increasing=True), np.vander(y, order + 1, increasing=True)
    M = (xp.T @ yp) / (fx * fy)
    return np.where(np.add.outer(np.arange(order + 1), np.arange(order + 1)) <= order, M, 0.0)


def inverse_depth_plane(plane: np.ndarray) -> np.ndarray:
    """(A, B, C) (..., 3) with 1/Z = A x + B y + C on the plane n . X + D = 0 (..., 4): -(n) / D."""
    p = as_array(plane, "plane")
    if p.shape[-1] != 4:
        raise ValueError(f"plane must have shape (..., 4), got {p.shape}")
    if (np.abs(p[..., 3]) < 1e-9).any():
        raise ValueError("plane: the plane passes through the optical centre (the target seen edge-on)")
    return -p[..., :3] / p[..., 3:]


def moment_interaction_matrix(M: np.ndarray, abc: np.ndarray) -> np.ndarray:
    """L (..., K, K, 6): L[..., p, q] is the interaction row of m_pq for p + q < K = M.shape[-1] - 1 (zero
    elsewhere), from the moments M (..., K + 1, K + 1) (``polygon_moments``, one order more) and the
    plane's (A, B, C) (..., 3) (``inverse_depth_plane``)."""
    m = as_array(M, "M")
    n = m.shape[-1] - 1
    A, B, C = (as_array(abc, "abc")[..., k] for k in range(3))

    def g(p: int, q: int) -> np.ndarray:
        return m[..., p, q] if p >= 0 and q >= 0 else np.zeros(m.shape[:-2])

    L = np.zeros((*m.shape[:-2], n, n, 6))
    for p in range(n):
        for q in range(n - p):
            s = p + q + 3
            L[..., p, q, 0] = -p * (A * g(p, q) + B * g(p - 1, q + 1) + C * g(p - 1, q)) - A * g(p, q)
            L[..., p, q, 1] = -q * (A * g(p + 1, q - 1) + B * g(p, q) + C * g(p, q - 1)) - B * g(p, q)
            L[..., p, q, 2] = s * (A * g(p + 1, q) + B * g(p, q + 1) + C * g(p, q)) - C * g(p, q)
            L[..., p, q, 3] = s * g(p, q + 1) + q * g(p, q - 1)
            L[..., p, q, 4] = -s * g(p + 1, q) - p * g(p - 1, q)
            L[..., p, q, 5] = p * g(p - 1, q + 1) - q * g(p + 1, q - 1)
    return L


def _central(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """mu20, mu11, mu02 of raw moments M."""
    m00, m10, m01 = M[..., 0, 0], M[..., 1, 0], M[..., 0, 1]
    return M[..., 2, 0] - m10 * m10 / m00, M[..., 1, 1] - m10 * m01 / m00, M[..., 0, 2] - m01 * m01 / m00


def normalized_features(M: np.ndarray, area_star: float | np.ndarray, depth_star: float | np.ndarray) -> np.ndarray:
    """(x_n, y_n, a_n, alpha) (..., 4) of raw moments M (..., >= 3, >= 3); area_star a* and depth_star
    Z* the area and depth of the desired view (a_n = Z* there)."""
    m = as_array(M, "M")
    m00 = m[..., 0, 0]
    an = depth_star * np.sqrt(area_star / m00)
    mu20, mu11, mu02 = _central(m)
    alpha = 0.5 * np.arctan2(2 * mu11, mu20 - mu02)
    return np.stack([an * m[..., 1, 0] / m00, an * m[..., 0, 1] / m00, an, alpha], axis=-1)


def feature_interaction_matrix(
    M: np.ndarray, abc: np.ndarray, area_star: float | np.ndarray, depth_star: float | np.ndarray
) -> np.ndarray:
    """L (..., 4, 6) of (x_n, y_n, a_n, alpha) by the chain rule on the moments' interaction matrices
    (M up to order 3 at least, abc the plane's (A, B, C)).

    Raises:
        ValueError: if alpha is undefined (isotropic second-order moments, ``ISOTROPIC``).
    """
    m = as_array(M, "M")
    if m.shape[-1] < 4:
        raise ValueError(f"M must hold the moments up to order 3 (shape (..., 4, 4) or more), got {m.shape}")
    Lm = moment_interaction_matrix(m[..., :4, :4], abc)
    m00, m10, m01 = m[..., 0, 0], m[..., 1, 0], m[..., 0, 1]
    L00, L10, L01, L20, L11, L02 = (Lm[..., p, q, :] for p, q in ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)))
    an = depth_star * np.sqrt(area_star / m00)
    d_an = (-0.5 * an / m00)[..., None] * L00
    xg, yg = m10 / m00, m01 / m00
    d_xg = (L10 - xg[..., None] * L00) / m00[..., None]
    d_yg = (L01 - yg[..., None] * L00) / m00[..., None]
    d_xn = an[..., None] * d_xg + xg[..., None] * d_an
    d_yn = an[..., None] * d_yg + yg[..., None] * d_an
    mu20, mu11, mu02 = _central(m)
    # mu20 = m20 - m10^2 / m00, mu11 = m11 - m10 m01 / m00, mu02 = m02 - m01^2 / m00
    d_mu20 = L20 - (2 * xg)[..., None] * L10 + (xg * xg)[..., None] * L00
    d_mu11 = L11 - yg[..., None] * L10 - xg[..., None] * L01 + (xg * yg)[..., None] * L00
    d_mu02 = L02 - (2 * yg)[..., None] * L01 + (yg * yg)[..., None] * L00
    u, w = 2 * mu11, mu20 - mu02
    den = u * u + w * w
    if (den <= ISOTROPIC * (mu20 * mu20 + mu02 * mu02)).any():
        raise ValueError("M: alpha is undefined for isotropic second-order moments (mu11 = 0, mu20 = mu02)")
    d_alpha = (0.5 / den)[..., None] * (w[..., None] * 2 * d_mu11 - u[..., None] * (d_mu20 - d_mu02))
    return np.stack([d_xn, d_yn, d_an, d_alpha], axis=-2)


def central_moments(M: np.ndarray, order: int) -> np.ndarray:
    """Centred moments mu (..., order + 1, order + 1) of raw moments M (``polygon_moments`` up to
    ``order``): mu_pq = sum_{k, l} C(p, k) C(q, l) (-x_g)^(p-k) (-y_g)^(q-l) m_kl (any float or complex
    dtype, for the complex-step derivative)."""
    m = np.asarray(M)
    xg, yg = m[..., 1, 0] / m[..., 0, 0], m[..., 0, 1] / m[..., 0, 0]
    mu = np.zeros((*m.shape[:-2], order + 1, order + 1), dtype=m.dtype)
    # the powers and the moments as contiguous arrays once, each sum in a contiguous accumulator (the
    # same terms in the same order: bitwise the loop over strided views it replaces, 3x faster at B = 1024)
    px, py = [(-xg) ** j for j in range(order + 1)], [(-yg) ** j for j in range(order + 1)]
    mkl = {(k, ll): m[..., k, ll].copy() for k in range(order + 1) for ll in range(order + 1 - k)}
    for p in range(order + 1):
        for q in range(order + 1 - p):
            acc = np.zeros(m.shape[:-2], dtype=m.dtype)
            for k in range(p + 1):
                for ll in range(q + 1):
                    acc += comb(p, k) * comb(q, ll) * px[p - k] * py[q - ll] * mkl[k, ll]
            mu[..., p, q] = acc
    return mu


def symmetric_invariants(M: np.ndarray) -> np.ndarray:
    """(s_x, s_y) (..., 2) of raw moments M (up to order 3), the two features that control the rotations
    about x and y for a centrally symmetric target (Tahri & Chaumette 2005; ViSP's
    ``vpMomentCInvariant`` Sx, Sy): with c1 = mu20 - mu02, s1 = 2 mu11, c2 = mu03 - 3 mu21, s2 = mu30 -
    3 mu12, c3 = c1^2 - s1^2, s3 = 2 s1 c1 and K = (c1^2 + s1^2) (mu20 + mu02)^(3/2) / sqrt(a),
    s_x = (c2 c3 + s2 s3) / K and s_y = (s2 c3 - c2 s3) / K. They vanish where the third-order centred
    moments do (the symmetric target seen parallel); a translation and a scaling of the image leave them
    unchanged, and a rotation of the image by theta turns the vector (s_x, s_y) by -theta (its norm is
    invariant; alpha carries the rotation)."""
    m = np.asarray(M)
    mu = central_moments(m, 3)
    c1, s1 = mu[..., 2, 0] - mu[..., 0, 2], 2 * mu[..., 1, 1]
    c2, s2 = mu[..., 0, 3] - 3 * mu[..., 2, 1], mu[..., 3, 0] - 3 * mu[..., 1, 2]
    c3, s3 = c1 * c1 - s1 * s1, 2 * s1 * c1
    i3 = mu[..., 2, 0] + mu[..., 0, 2]
    K = (c1 * c1 + s1 * s1) * i3 * np.sqrt(i3) / np.sqrt(m[..., 0, 0])
    return np.stack([(c2 * c3 + s2 * s3) / K, (s2 * c3 - c2 * s3) / K], axis=-1)


def _complex_step(f: Any, M: np.ndarray, order: int) -> np.ndarray:
    """d f / d m_pq (..., F, order + 1, order + 1) of f(M) (..., F) at real M by the complex step
    (f(M + i h e_pq).imag / h: exact to rounding, no cancellation; Squire & Trapp, SIAM Review 1998)."""
    h = 1e-30
    pq = [(p, q) for p in range(order + 1) for q in range(order + 1 - p)]
    # every step in one call of f: a new axis of len(pq) perturbed copies (one call instead of len(pq))
    step = np.repeat(M[..., None, : order + 1, : order + 1].astype(np.complex128), len(pq), axis=-3)
    for k, (p, q) in enumerate(pq):
        step[..., k, p, q] += 1j * h
    d = f(step).imag / h  # (..., len(pq), F)
    out = np.zeros((*M.shape[:-2], d.shape[-1], order + 1, order + 1))
    for k, (p, q) in enumerate(pq):
        out[..., p, q] = d[..., k, :]
    return out


def symmetric_interaction_matrix(M: np.ndarray, abc: np.ndarray) -> np.ndarray:
    """L (..., 2, 6) of (s_x, s_y): their derivatives in the raw moments up to order 3 (``_complex_step``)
    times the moments' interaction rows (``moment_interaction_matrix``; M up to order 4)."""
    m = as_array(M, "M")
    if m.shape[-1] < 5:
        raise ValueError(f"M must hold the moments up to order 4 (shape (..., 5, 5) or more), got {m.shape}")
    Lm = moment_interaction_matrix(m[..., :5, :5], abc)  # rows of the moments up to order 3
    d = _complex_step(symmetric_invariants, m[..., :4, :4], 3)
    return np.einsum("...fpq,...pqk->...fk", d, Lm)


def moment_features(M: np.ndarray, area_star: float | np.ndarray, depth_star: float | np.ndarray) -> np.ndarray:
    """(x_n, y_n, a_n, s_x, s_y, alpha) (..., 6): Tahri & Chaumette's six features of a centrally
    symmetric planar target (those of ViSP's moment-polygon example), from raw moments up to order 3."""
    f4 = normalized_features(M, area_star, depth_star)
    return np.concatenate([f4[..., :3], symmetric_invariants(np.asarray(M)[..., :4, :4]), f4[..., 3:]], axis=-1)


def moment_error(s: np.ndarray, s_star: np.ndarray) -> np.ndarray:
    """e = s - s* (..., 6) of ``moment_features``, alpha's difference wrapped into [-pi/2, pi/2): alpha is
    an axis's angle, defined modulo pi, so s and s* a half turn apart are the same view."""
    e = np.asarray(s, dtype=np.float64) - np.asarray(s_star, dtype=np.float64)
    e[..., 5] = (e[..., 5] + np.pi / 2) % np.pi - np.pi / 2
    return e


def moment_features_interaction_matrix(
    M: np.ndarray, abc: np.ndarray, area_star: float | np.ndarray, depth_star: float | np.ndarray
) -> np.ndarray:
    """L (..., 6, 6) of ``moment_features`` (M up to order 4)."""
    L4 = feature_interaction_matrix(M, abc, area_star, depth_star)
    return np.concatenate([L4[..., :3, :], symmetric_interaction_matrix(M, abc), L4[..., 3:, :]], axis=-2)
