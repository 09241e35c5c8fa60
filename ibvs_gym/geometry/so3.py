"""SO(3): rotations as 3x3 matrices and rotation vectors (theta u), batched over leading axes.

Conventions: ``exp(w)`` is Rodrigues' formula R = I + sin(t)/t [w]x + (1 - cos t)/t^2 [w]x^2 with
t = |w| (ViSP's ``vpThetaUVector`` / ``vpRotationMatrix``); ``log`` returns the rotation vector with
angle in [0, pi], accurate near 0 and near pi.

References:
    Barfoot, "State Estimation for Robotics", 2017, sec. 7.1.3 (eq. 7.14 for the exponential).
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import as_batch, check_last, check_rotations
from ibvs_gym.geometry import kernels

#: Rotation vectors longer than this are refused: their angle has lost all precision (and |w|^2 would
#: overflow near 1e154), so exp would return noise or NaN.
MAX_ANGLE = 1e8


def check_angle(w: np.ndarray, name: str) -> None:
    """Refuse rotation vectors (B, 3) with |w| > MAX_ANGLE rad."""
    if (np.abs(w) > MAX_ANGLE).any():
        raise ValueError(f"{name}: rotation angles must be at most {MAX_ANGLE:g} rad")


def skew(w: np.ndarray) -> np.ndarray:
    """The cross-product matrix [w]x, so that skew(w) @ p == cross(w, p).

    Args:
        w: (..., 3) vectors.

    Returns:
        (..., 3, 3) skew-symmetric matrices.
    """
    a = check_last(w, 3, "w")
    out = np.zeros((*a.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -a[..., 2], a[..., 1]
    out[..., 1, 0], out[..., 1, 2] = a[..., 2], -a[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -a[..., 1], a[..., 0]
    return out


def exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors.

    Args:
        w: (..., 3) rotation vectors theta * u, rad.

    Returns:
        (..., 3, 3) rotation matrices.
    """
    flat, lead = as_batch(w, (3,), "w")
    check_angle(flat, "w")
    out = kernels.so3_exp(flat)
    return out.reshape(lead + out.shape[1:])


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices (the inverse of ``exp`` for angles in [0, pi]).

    Args:
        R: (..., 3, 3) rotation matrices.

    Returns:
        (..., 3) rotation vectors, rad, with norm in [0, pi].
    """
    flat, lead = as_batch(R, (3, 3), "R")
    check_rotations(flat, "R")
    out = kernels.so3_log(flat)
    return out.reshape(lead + out.shape[1:])


def inverse(R: np.ndarray) -> np.ndarray:
    """Inverse rotations (the transposes). R: (..., 3, 3)."""
    flat, lead = as_batch(R, (3, 3), "R")
    check_rotations(flat, "R")
    return np.swapaxes(flat, -1, -2).reshape((*lead, 3, 3)).copy()


def adjoint(R: np.ndarray) -> np.ndarray:
    """Adjoint of SO(3): Ad_R = R, so that R [w]x R^T = [R w]x. R: (..., 3, 3)."""
    flat, lead = as_batch(R, (3, 3), "R")
    check_rotations(flat, "R")
    return flat.reshape((*lead, 3, 3)).copy()
