"""Line features: (rho, theta) of image lines and their interaction matrix.

An image line is x cos(theta) + y sin(theta) = rho in normalized coordinates. It is the projection of
a 3-D line lying in a plane A X + B Y + C Z + D = 0 of the camera frame that does not pass through the
optical centre (D != 0); under the camera twist (v, w) its parameters move as (rho_dot, theta_dot) =
L (v, w) with (Espiau, Chaumette & Rives 1992, as ViSP's ``vpFeatureLine::interaction``)

    lambda_rho   = (A rho cos(theta) + B rho sin(theta) + C) / D,
    lambda_theta = (A sin(theta) - B cos(theta)) / D,
    L_rho   = [lambda_rho cos, lambda_rho sin, -lambda_rho rho, (1 + rho^2) sin, -(1 + rho^2) cos, 0],
    L_theta = [lambda_theta cos, lambda_theta sin, -lambda_theta rho, -rho cos, -rho sin, -1].

(lambda_rho is -1/Z at the line's foot (rho cos, rho sin): on the plane 1/Z = -(A x + B y + C) / D.
``tests/test_lines.py`` checks L against finite differences of the projection.)

Representation and wrap-around: (rho, theta) and (-rho, theta + pi) are the same line, and L holds for
either. ``line_features`` gives theta in (-pi, pi] from the oriented segment (its normal is the
direction rotated by +90 deg); ``line_error`` first takes, per line, the representation whose theta is
within pi/2 of the desired one, then wraps the angle difference into (-pi, pi], so that a line turning
through theta = +-pi (or its sign flipping as it crosses the principal point) gives a small error, not
2 pi. Degenerate cases raise: a segment whose ends project to one point (the line seen end-on through
the optical centre), and a plane through the optical centre (the target seen edge-on, D = 0).

References:
    B. Espiau, F. Chaumette, P. Rives, "A new approach to visual servoing in robotics", IEEE T-RA 8(3),
    1992, sec. 4.3.
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import as_array

#: Image segments shorter than this (normalized units) have no direction.
MIN_SEGMENT = 1e-9
#: Planes whose distance to the optical centre, |D| / ||(A, B, C)||, is below this (m) are refused.
MIN_PLANE_DISTANCE = 1e-6


def _finite(a: np.ndarray, name: str) -> None:
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")


def line_features(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """(rho, theta) (..., 2) of the lines through normalized image points p1 and p2 (..., 2).

    Raises:
        ValueError: on mismatched shapes, non-finite values, or coincident points.
    """
    a, b = as_array(p1, "p1"), as_array(p2, "p2")
    if a.shape != b.shape or a.ndim < 1 or a.shape[-1] != 2:
        raise ValueError(f"p1 and p2 must have the same shape (..., 2), got {a.shape} and {b.shape}")
    _finite(a, "p1")
    _finite(b, "p2")
    d = b - a
    length = np.hypot(d[..., 0], d[..., 1])
    if (length < MIN_SEGMENT).any():
        raise ValueError("p1, p2: a segment projects to a point (a line seen end-on); its line is undefined")
    nx, ny = -d[..., 1] / length, d[..., 0] / length
    theta = np.arctan2(ny, nx)
    rho = nx * a[..., 0] + ny * a[..., 1]
    return np.stack([rho, theta], axis=-1)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into (-pi, pi]."""
    out = np.asarray(np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi))
    return out


def align_lines(s: np.ndarray, s_star: np.ndarray) -> np.ndarray:
    """s (..., N, 2) with each line in the representation, (rho, theta) or (-rho, theta + pi), whose theta
    is within pi/2 of the desired line's (s_star, broadcast against s); theta wrapped into (-pi, pi]."""
    a, d = as_array(s, "s"), as_array(s_star, "s_star")
    _finite(a, "s")
    _finite(d, "s_star")
    flip = np.abs(wrap_angle(a[..., 1] - d[..., 1])) > np.pi / 2
    rho = np.where(flip, -a[..., 0], a[..., 0])
    theta = wrap_angle(np.where(flip, a[..., 1] + np.pi, a[..., 1]))
    return np.stack([rho, theta], axis=-1)


def line_error(s: np.ndarray, s_star: np.ndarray) -> np.ndarray:
    """e (..., 2N) = (rho - rho*, wrap(theta - theta*)) per line, s aligned to s_star (``align_lines``).

    Args:
        s: (..., N, 2) current lines (rho, theta).
        s_star: (..., N, 2) or (N, 2) desired lines.
    """
    a = align_lines(s, s_star)
    d = np.broadcast_to(as_array(s_star, "s_star"), a.shape)
    e = np.stack([a[..., 0] - d[..., 0], wrap_angle(a[..., 1] - d[..., 1])], axis=-1)
    return e.reshape((*e.shape[:-2], -1))


def line_interaction_matrix(s: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Stacked interaction matrices (..., 2N, 6) of lines s (..., N, 2) = (rho, theta), rows rho0, theta0,
    rho1, ...; planes (..., N, 4) = (A, B, C, D), each line's plane A X + B Y + C Z + D = 0 in the camera
    frame (any plane containing the 3-D line and not the optical centre; for a planar target, its plane).

    Raises:
        ValueError: on mismatched shapes, non-finite values, or a plane through the optical centre.
    """
    a, p = as_array(s, "s"), as_array(planes, "planes")
    if a.ndim < 2 or a.shape[-1] != 2:
        raise ValueError(f"s must have shape (..., N, 2), got {a.shape}")
    if p.shape != (*a.shape[:-1], 4):
        raise ValueError(f"planes must have shape {(*a.shape[:-1], 4)} to match s, got {p.shape}")
    _finite(a, "s")
    _finite(p, "planes")
    A, B, C, D = (p[..., k] for k in range(4))
    norm = np.sqrt(A * A + B * B + C * C)
    if (~(np.abs(D) >= MIN_PLANE_DISTANCE * norm) | (norm == 0)).any():
        raise ValueError("planes: a plane passes through the optical centre (the target seen edge-on, D = 0)")
    rho, theta = a[..., 0], a[..., 1]
    co, si = np.cos(theta), np.sin(theta)
    lam_rho = (A * rho * co + B * rho * si + C) / D
    lam_theta = (A * si - B * co) / D
    r2 = 1.0 + rho * rho
    zero = np.zeros_like(rho)
    L_rho = np.stack([lam_rho * co, lam_rho * si, -lam_rho * rho, r2 * si, -r2 * co, zero], axis=-1)
    L_theta = np.stack([lam_theta * co, lam_theta * si, -lam_theta * rho, -rho * co, -rho * si, zero - 1.0], axis=-1)
    L = np.stack([L_rho, L_theta], axis=-2)  # (..., N, 2, 6)
    return L.reshape((*L.shape[:-3], -1, 6))


def plane_in_camera(T_c_o: np.ndarray) -> np.ndarray:
    """(A, B, C, D) (..., 4) of the target's plane z_o = 0 in the camera frames T_c_o (..., 4, 4): the
    normal n = R e_z and D = -n . t."""
    T = as_array(T_c_o, "T_c_o")
    n = T[..., :3, 2]
    return np.concatenate([n, -(n * T[..., :3, 3]).sum(axis=-1, keepdims=True)], axis=-1)
