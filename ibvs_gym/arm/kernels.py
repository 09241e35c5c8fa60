"""Compiled kernels of the arm plant: the damped least-squares joint velocities and the site poses.

Written by hand (numba) because the arm's step is many small calls per row: numpy's ``np.r_``,
``np.linalg.solve`` and ``se3.from_rt``'s checks on 6x6 and 4x4 arrays cost more than the MuJoCo work
(measured: ``benchmarks/env_speed.py``, native vector ArmServo in kinematic mode, 3.2 k env-steps/s with
the numpy versions, where ``mj_kinematics`` and ``mj_jacSite`` took under 5 % of the step). The numpy
model they are tested against is ``tests/test_arm.py``'s.
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym._numba import njit


@njit
def _cholesky_gram(J: np.ndarray, shift: float, L: np.ndarray) -> bool:
    """L (6, 6) = the lower Cholesky factor of J J^T + shift I; False (L unfinished) if that matrix is not
    positive definite."""
    nv = J.shape[1]
    for i in range(6):
        for j in range(i + 1):
            s = 0.0
            for k in range(nv):
                s += J[i, k] * J[j, k]
            if i == j:
                s += shift
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    return True


@njit
def singular_below(J: np.ndarray, sv: float) -> bool:
    """Whether the smallest singular value of J (6, nv) is below sv: J J^T - sv^2 I is then not positive
    definite (one Cholesky factorization instead of an SVD)."""
    L = np.empty((6, 6))
    return not _cholesky_gram(J, -sv * sv, L)


@njit
def dls_joint_velocities(
    J: np.ndarray, R: np.ndarray, twist: np.ndarray, damping: float, speed: float, out: np.ndarray
) -> None:
    """out (nv,) = J^T (J J^T + mu^2 I)^-1 xi, xi = (R v, R w) the site's twist (6,) rotated from its own
    frame by R (3, 3) into the world of J (6, nv); then scaled by a common factor so that no joint exceeds
    ``speed``. The 6x6 system is solved by Cholesky (it is symmetric positive definite for mu > 0).

    Raises:
        ValueError: if J J^T + mu^2 I is not positive definite (a singular Jacobian with zero damping).
    """
    nv = J.shape[1]
    xi = np.empty(6)
    for i in range(3):
        a = 0.0
        b = 0.0
        for k in range(3):
            a += R[i, k] * twist[k]
            b += R[i, k] * twist[3 + k]
        xi[i] = a
        xi[3 + i] = b
    L = np.empty((6, 6))
    if not _cholesky_gram(J, damping * damping, L):
        raise ValueError("damping: the camera Jacobian is singular; give a positive damping")
    y = np.empty(6)
    for i in range(6):  # L y = xi
        s = xi[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(5, -1, -1):  # L^T z = y, in place
        s = y[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * y[k]
        y[i] = s / L[i, i]
    peak = 0.0
    for k in range(nv):
        s = 0.0
        for i in range(6):
            s += J[i, k] * y[i]
        out[k] = s
        peak = max(peak, abs(s))
    if peak > speed:
        scale = speed / peak
        for k in range(nv):
            out[k] *= scale


@njit
def outside(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether any q[i] (n,) lies below lo[i] or above hi[i] (NaN counts as inside, as numpy's q < lo)."""
    for i in range(q.shape[0]):
        if q[i] < lo[i] or q[i] > hi[i]:
            return True
    return False


@njit
def site_pose_in(T_inv: np.ndarray, xmat: np.ndarray, xpos: np.ndarray, out: np.ndarray) -> None:
    """out (4, 4) = T_inv [[xmat, xpos], [0, 1]]: a site's world pose (MuJoCo's row-major ``site_xmat``
    (9,) and ``site_xpos`` (3,)) in the frame whose inverse pose is T_inv (4, 4)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = T_inv[i, 0] * xmat[j] + T_inv[i, 1] * xmat[3 + j] + T_inv[i, 2] * xmat[6 + j]
        out[i, 3] = T_inv[i, 0] * xpos[0] + T_inv[i, 1] * xpos[1] + T_inv[i, 2] * xpos[2] + T_inv[i, 3]
        out[3, i] = 0.0
    out[3, 3] = 1.0


@njit
def end_of_step(
    T_inv: np.ndarray,
    cam_xmat: np.ndarray,
    cam_xpos: np.ndarray,
    target_xmat: np.ndarray,
    target_xpos: np.ndarray,
    T_w_c: np.ndarray,
    T_w_o: np.ndarray,
    q: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    contacts: int,
    J: np.ndarray,
    sv: float,
    reasons: np.ndarray,
) -> int:
    """A row's work after its step, in one call: the camera's and target's poses (``site_pose_in`` into
    T_w_c and T_w_o), then its failure reason, the first that holds of reasons (3,) = (joint limit: q
    outside [lo, hi]; collision: contacts > 0; singular: ``singular_below(J, sv)``), 0 if none."""
    site_pose_in(T_inv, cam_xmat, cam_xpos, T_w_c)
    site_pose_in(T_inv, target_xmat, target_xpos, T_w_o)
    if outside(q, lo, hi):
        return reasons[0]
    if contacts > 0:
        return reasons[1]
    if singular_below(J, sv):
        return reasons[2]
    return 0
