"""Point features: the interaction matrix of normalized image points.

For a point (x, y) at depth Z, the feature velocity under the camera twist (v, w) is
(xdot, ydot) = L (v, w) with

    L = [[-1/Z,    0, x/Z,     x y, -(1 + x^2),  y],
         [   0, -1/Z, y/Z, 1 + y^2,       -x y, -x]].

N points stack to (2N, 6) with rows ordered x0, y0, x1, y1, ...

References:
    Chaumette & Hutchinson, "Visual servo control, Part I: Basic approaches", IEEE RAM 2006, eq. 11.
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import MAX_XY, as_array, check_bounded, check_depth, check_last
from ibvs_gym.features import kernels


def point_interaction_matrix(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Stacked interaction matrices of normalized points.

    Args:
        xy: (..., N, 2) normalized coordinates.
        Z: (..., N) depths, m (> 0).

    Returns:
        (..., 2N, 6) interaction matrices, columns (vx, vy, vz, wx, wy, wz).

    Raises:
        ValueError: on mismatched shapes, non-finite values, or a point behind or too close to
            the camera.
    """
    xy_a = as_array(xy, "xy")
    z_a = as_array(Z, "Z")
    if xy_a.ndim < 2 or xy_a.shape[-1] != 2:
        raise ValueError(f"xy must have shape (..., N, 2), got {xy_a.shape}")
    if z_a.shape != xy_a.shape[:-1]:
        raise ValueError(f"Z must have shape {xy_a.shape[:-1]} to match xy, got {z_a.shape}")
    check_bounded(xy_a, "xy", MAX_XY, "(normalized coordinates)")
    check_depth(z_a, "Z")
    lead, n = xy_a.shape[:-2], xy_a.shape[-2]
    out = kernels.interaction_matrix(
        np.ascontiguousarray(xy_a.reshape(-1, n, 2)), np.ascontiguousarray(z_a.reshape(-1, n))
    )
    return out.reshape((*lead, 2 * n, 6))


def stack_features(xy: np.ndarray) -> np.ndarray:
    """The feature vector s (..., 2N) = (x0, y0, x1, y1, ...) of points (..., N, 2)."""
    a = check_last(xy, 2, "xy")
    if a.ndim < 2:
        raise ValueError(f"xy must have shape (..., N, 2), got {a.shape}")
    return a.reshape((*a.shape[:-2], -1))
