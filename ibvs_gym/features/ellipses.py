"""Ellipse features of circles: s = (x_g, y_g, n20, n11, n02), the centre and the normalized centred
second-order moments n_ij = mu_ij / a of the image ellipse (as ViSP's ``vpFeatureEllipse``).

A circle of radius r in a plane projects to an ellipse (a conic); ``circle_ellipse`` computes it
exactly: the plane's homography to the image carries the circle's conic Q = diag(1, 1, -r^2) to
C = H^-T Q H^-1, whose centre is the ellipse's and whose shape matrix M ((x - c)^T M (x - c) <= 1)
gives the moments per unit area, [[n20, n11], [n11, n02]] = M^-1 / 4.

The interaction matrix follows from the moments' (``features.moments.moment_interaction_matrix``,
Chaumette 2004, for a planar object 1/Z = A x + B y + C: the circle's plane) by the chain rule,
n20 = m20 / m00 - x_g^2, n11 = m11 / m00 - x_g y_g, n02 = m02 / m00 - y_g^2, with the ellipse's raw
moments up to order 3 in closed form (an ellipse's third-order centred moments vanish).
``tests/test_ellipses.py`` checks the moments against a dense polygon and the matrix against finite
differences of the conic projection.

Degenerate cases raise: a circle seen edge-on (its plane through the optical centre: the conic has no
interior), or not in front of the camera.
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import as_array
from ibvs_gym.features.moments import moment_interaction_matrix


def circle_ellipse(T_c_o: np.ndarray, radius: float) -> np.ndarray:
    """s (..., 5) of the image of the circle of ``radius`` (m) about the origin of the plane z_o = 0 of
    the frames T_c_o (..., 4, 4) (normalized image coordinates).

    Raises:
        ValueError: if a circle is seen edge-on or is not wholly in front of the camera.
    """
    T = as_array(T_c_o, "T_c_o")
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius!r}")
    # the plane's homography: (X, Y) on z_o = 0 -> x ~ [r1 r2 t] (X, Y, 1)
    H = np.stack([T[..., :3, 0], T[..., :3, 1], T[..., :3, 3]], axis=-1)
    det = np.linalg.det(H)
    if (np.abs(det) < 1e-12).any():
        raise ValueError("T_c_o: a circle is seen edge-on (its plane passes through the optical centre)")
    Hi = np.linalg.inv(H)
    Q = np.diag([1.0, 1.0, -(float(radius) ** 2)])
    C = np.swapaxes(Hi, -1, -2) @ Q @ Hi
    A, b, c = C[..., :2, :2], C[..., :2, 2], C[..., 2, 2]
    if (np.linalg.det(A) <= 0).any():
        raise ValueError("T_c_o: a circle is not wholly in front of the camera (its image is no ellipse)")
    centre = -np.linalg.solve(A, b[..., None])[..., 0]
    k = (b * centre).sum(axis=-1) + c  # C(x) at the centre = -(b^T A^-1 b) + c
    M = A / -k[..., None, None]
    N = np.linalg.inv(M) / 4.0
    return np.stack([centre[..., 0], centre[..., 1], N[..., 0, 0], N[..., 0, 1], N[..., 1, 1]], axis=-1)


def _check(s: np.ndarray) -> np.ndarray:
    a = as_array(s, "s")
    if a.shape[-1:] != (5,):
        raise ValueError(f"s must have shape (..., 5) (x_g, y_g, n20, n11, n02), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("s must be finite")
    if ((a[..., 2] * a[..., 4] - a[..., 3] ** 2) <= 0).any() or (a[..., 2] <= 0).any():
        raise ValueError("s: (n20, n11, n02) must be a positive definite second-moment matrix (an ellipse)")
    return a


def ellipse_moments(s: np.ndarray) -> np.ndarray:
    """Raw moments M (..., 4, 4) (M[..., p, q] = m_pq, p + q <= 3) of the elliptical regions s (..., 5)."""
    a = _check(s)
    xg, yg, n20, n11, n02 = (a[..., k] for k in range(5))
    area = 4.0 * np.pi * np.sqrt(n20 * n02 - n11 * n11)  # semi-axes 2 sqrt(eigenvalues)
    M = np.zeros((*a.shape[:-1], 4, 4))
    M[..., 0, 0] = area
    M[..., 1, 0], M[..., 0, 1] = area * xg, area * yg
    M[..., 2, 0], M[..., 1, 1], M[..., 0, 2] = area * (n20 + xg * xg), area * (n11 + xg * yg), area * (n02 + yg * yg)
    M[..., 3, 0] = area * (xg**3 + 3 * xg * n20)
    M[..., 2, 1] = area * (xg * xg * yg + yg * n20 + 2 * xg * n11)
    M[..., 1, 2] = area * (xg * yg * yg + xg * n02 + 2 * yg * n11)
    M[..., 0, 3] = area * (yg**3 + 3 * yg * n02)
    return M


def ellipse_interaction_matrix(s: np.ndarray, abc: np.ndarray) -> np.ndarray:
    """L (..., 5, 6) of the ellipse features s (..., 5) of a circle whose plane has 1/Z = A x + B y + C
    (abc (..., 3), ``features.moments.inverse_depth_plane``)."""
    a = _check(s)
    M = ellipse_moments(a)
    Lm = moment_interaction_matrix(M, abc)
    m00 = M[..., 0, 0][..., None]
    xg, yg = a[..., 0][..., None], a[..., 1][..., None]
    L00, L10, L01, L20, L11, L02 = (Lm[..., p, q, :] for p, q in ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)))
    d_xg = (L10 - xg * L00) / m00
    d_yg = (L01 - yg * L00) / m00
    d_n20 = (L20 - (M[..., 2, 0][..., None] / m00) * L00) / m00 - 2 * xg * d_xg
    d_n11 = (L11 - (M[..., 1, 1][..., None] / m00) * L00) / m00 - xg * d_yg - yg * d_xg
    d_n02 = (L02 - (M[..., 0, 2][..., None] / m00) * L00) / m00 - 2 * yg * d_yg
    return np.stack([d_xg, d_yg, d_n20, d_n11, d_n02], axis=-2)
