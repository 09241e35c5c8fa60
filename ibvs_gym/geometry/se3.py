"""SE(3): rigid transforms as 4x4 homogeneous matrices and twists, batched over leading axes.

Conventions: a twist is (vx, vy, vz, wx, wy, wz), translation first (ViSP, mink, spatialmath;
pytransform3d uses the opposite order). ``T_a_b`` maps points of frame b into frame a. A camera with
body-frame twist ``xi`` held for ``dt`` moves as ``T_w_c @ exp(xi * dt)``. ``exp`` is the full closed
form (ViSP's ``vpExponentialMap::direct``), not a first-order approximation.

References:
    Barfoot, "State Estimation for Robotics", 2017, sec. 7.1.3 (eqs. 7.85-7.86 for exp and the
    left Jacobian used as V here); Murray, Li & Sastry 1994, sec. 2.4 (the adjoint, eq. 2.58).
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import MAX_METRIC, as_batch, as_read_only, check_poses, check_rotations
from ibvs_gym.geometry import kernels, so3


def exp(xi: np.ndarray) -> np.ndarray:
    """Homogeneous transforms of twists.

    Args:
        xi: (..., 6) twists (v [m], w [rad]), translation first.

    Returns:
        (..., 4, 4) homogeneous transforms.
    """
    a = as_read_only(xi, "xi")  # the kernel reads it and checks its values in the same pass
    if a.ndim < 1 or a.shape[-1] != 6:
        raise ValueError(f"xi must have shape (..., 6), got {a.shape}")
    out, status = kernels.se3_exp_checked(np.ascontiguousarray(a).reshape(-1, 6), MAX_METRIC, so3.MAX_ANGLE)
    if status:
        raise ValueError(_EXP_ERRORS[status])
    return out.reshape((*a.shape[:-1], 4, 4))


#: The errors of ``exp``, by the status of ``kernels.se3_exp_checked``.
_EXP_ERRORS = {
    1: "xi must be finite",
    2: f"xi: translations must be within +-{MAX_METRIC:g} m",
    3: f"xi: rotation angles must be at most {so3.MAX_ANGLE:g} rad",
}


def log(T: np.ndarray) -> np.ndarray:
    """Twists of homogeneous transforms (the inverse of ``exp`` for rotation angles in [0, pi]).

    Args:
        T: (..., 4, 4) homogeneous transforms.

    Returns:
        (..., 6) twists (v, w).
    """
    flat, lead = as_batch(T, (4, 4), "T")
    check_poses(flat, "T")
    out = kernels.se3_log(flat)
    return out.reshape(lead + out.shape[1:])


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse transforms: (R, t) -> (R^T, -R^T t). T: (..., 4, 4)."""
    flat, lead = as_batch(T, (4, 4), "T")
    check_poses(flat, "T")
    out = np.zeros_like(flat)
    rt = np.swapaxes(flat[:, :3, :3], -1, -2)
    out[:, :3, :3] = rt
    out[:, :3, 3] = -np.einsum("bij,bj->bi", rt, flat[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out.reshape((*lead, 4, 4))


def adjoint(T: np.ndarray) -> np.ndarray:
    """Twist transform of T_a_b in (v, w) order: [[R, [t]x R], [0, R]] (ViSP's vpVelocityTwistMatrix).

    It maps a twist expressed in frame b to the same motion expressed in frame a.

    Args:
        T: (..., 4, 4) homogeneous transforms.

    Returns:
        (..., 6, 6) adjoint matrices.
    """
    flat, lead = as_batch(T, (4, 4), "T")
    check_poses(flat, "T")
    r = flat[:, :3, :3]
    out = np.zeros((flat.shape[0], 6, 6))
    out[:, :3, :3] = r
    out[:, 3:, 3:] = r
    out[:, :3, 3:] = so3.skew(flat[:, :3, 3]) @ r
    return out.reshape((*lead, 6, 6))


def from_rt(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Homogeneous transforms from rotations (..., 3, 3) and translations (..., 3)."""
    r, lead = as_batch(R, (3, 3), "R")
    tt, lead_t = as_batch(t, (3,), "t")
    if lead != lead_t:
        raise ValueError(f"R and t must have the same leading shape, got {lead} and {lead_t}")
    check_rotations(r, "R")
    out = np.zeros((r.shape[0], 4, 4))
    out[:, :3, :3] = r
    out[:, :3, 3] = tt
    out[:, 3, 3] = 1.0
    return out.reshape((*lead, 4, 4))


def from_translation_thetau(t: np.ndarray, thetau: np.ndarray) -> np.ndarray:
    """Transforms from a translation (..., 3) [m] and a rotation vector (..., 3) [rad].

    The same as ViSP's ``vpHomogeneousMatrix(tx, ty, tz, tux, tuy, tuz)``.
    """
    tu, lead = as_batch(thetau, (3,), "thetau")
    tt, lead_t = as_batch(t, (3,), "t")
    if lead != lead_t:
        raise ValueError(f"t and thetau must have the same leading shape, got {lead_t} and {lead}")
    so3.check_angle(tu, "thetau")
    return from_rt(so3.exp(tu).reshape((*lead, 3, 3)), tt.reshape((*lead, 3)))
