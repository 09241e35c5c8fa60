"""Multi-camera point features: the interaction matrices of rigidly mounted cameras stacked for the
twist of one body frame, and depth from a rectified stereo pair's disparity.

Camera i, at pose T_b_ci in the body frame b, sees its points move as s_i_dot = L_i xi_i, where xi_i
is the rig's motion expressed in camera i: xi_i = Ad(T_ci_b) xi_b (``geometry.se3.adjoint``, ViSP's
vpVelocityTwistMatrix). So the stacked L = [L_1 Ad(T_c1_b); L_2 Ad(T_c2_b); ...] maps the body's twist
to every camera's features (Malis, Chaumette & Boudet, "Multi-cameras visual servoing", ICRA 2000).
``tests/test_stereo.py`` checks it against finite differences of the cameras' projections.

For a rectified pair (the right camera ``baseline`` m along the left one's x axis, same orientation
and intrinsics), a point's depth is Z = baseline / (x_l - x_r) in normalized coordinates, in both.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ibvs_gym._checks import as_array
from ibvs_gym.features.points import point_interaction_matrix
from ibvs_gym.geometry import se3


def stacked_interaction_matrix(
    xy: Sequence[np.ndarray], Z: Sequence[np.ndarray], T_c_b: Sequence[np.ndarray]
) -> np.ndarray:
    """L (..., sum 2 N_i, 6) for the body's twist, from each camera's points xy[i] (..., N_i, 2), depths
    Z[i] (..., N_i) and the body frame in that camera T_c_b[i] (4, 4)."""
    if not len(xy) == len(Z) == len(T_c_b) or not xy:
        raise ValueError("xy, Z and T_c_b must have one entry per camera (at least one)")
    blocks = [
        point_interaction_matrix(p, z) @ se3.adjoint(as_array(T, "T_c_b")) for p, z, T in zip(xy, Z, T_c_b, strict=True)
    ]
    return np.concatenate(blocks, axis=-2)


def stereo_depth(xy_l: np.ndarray, xy_r: np.ndarray, baseline: float) -> np.ndarray:
    """Z (..., N) = baseline / (x_l - x_r) of a rectified pair (normalized coordinates).

    Raises:
        ValueError: if a disparity is not positive (a point at infinity or a mismatched pair).
    """
    d = as_array(xy_l, "xy_l")[..., 0] - as_array(xy_r, "xy_r")[..., 0]
    if not (d > 0).all():
        raise ValueError("xy_l, xy_r: a disparity x_l - x_r is not positive (the right camera is +x of the left)")
    return float(baseline) / d
