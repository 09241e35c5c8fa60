"""The feature-agnostic control law: least squares over any (e, L), and twist saturation.

A new feature type (lines, moments, ...) supplies only its error e = s - s* and interaction matrix L
(and L* at the desired features); ``servo_law`` does the rest, with every interaction choice, gain
and limit of ``IBVS``. ``IBVS`` itself uses a fused kernel for points that builds L in the same pass
as its input checks (the fast path); ``tests/test_law.py`` checks that both give the same twist.

Conventions: twists (vx, vy, vz, wx, wy, wz) in the camera frame, m/s and rad/s; batched inputs have
a leading axis B; a single (unbatched) input gives a single output.

References:
    Chaumette & Hutchinson, "Visual servo control, Part I: Basic approaches", IEEE RAM 2006, eqs. 3-5.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ibvs_gym._checks import as_array, check_last, check_limit, check_rcond_damping
from ibvs_gym.controllers import kernels
from ibvs_gym.controllers.gains import Gain, check_gain, gain_parameters


def _matrices(L: ArrayLike, name: str) -> tuple[np.ndarray, bool]:
    a = as_array(L, name)
    single = a.ndim == 2
    a = a[None] if single else a
    if a.ndim != 3 or a.shape[1] < 1 or a.shape[2] < 1:
        raise ValueError(f"{name} must have shape (m, k) or (B, m, k), got {np.shape(L)}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return np.ascontiguousarray(a), single


def lstsq(L: ArrayLike, e: ArrayLike, rcond: float = 1e-6, damping: float = 0.0) -> np.ndarray:
    """x = L^+ e, or the damped least-squares (L^T L + damping^2 I)^-1 L^T e, per batch row.

    Singular values below ``rcond * s_max`` are dropped (ViSP's vpMatrix::pseudoInverse). A 6x6
    Cholesky solve is used when a trace bound certifies full column rank, the SVD otherwise.

    Args:
        L: (m, k) or (B, m, k) matrices.
        e: (m,) or (B, m) right-hand sides.
        rcond: relative singular-value threshold, in [0, 1).
        damping: mu >= 0 of the damped least squares (0: the pseudo-inverse).

    Returns:
        (k,) or (B, k) solutions.
    """
    check_rcond_damping(rcond, damping)
    mats, single = _matrices(L, "L")
    rhs = as_array(e, "e")
    rhs = rhs[None] if single else rhs
    if rhs.shape != mats.shape[:2]:
        want = f"({mats.shape[1]},)" if single else str(mats.shape[:2])
        raise ValueError(f"e must have shape {want} to match L, got {np.shape(e)}")
    if not np.isfinite(rhs).all():
        raise ValueError("e must be finite")
    x, _ = kernels.lstsq(mats, np.ascontiguousarray(rhs), float(damping), float(rcond))
    return x[0] if single else x


def servo_law(
    e: ArrayLike,
    L: ArrayLike | None,
    L_star: ArrayLike | None = None,
    *,
    interaction: str = "current",
    gain: Gain = 0.5,
    rcond: float = 1e-6,
    damping: float = 0.0,
    max_linear: float | None = None,
    max_angular: float | None = None,
) -> np.ndarray:
    """The camera twist -lambda(||e1||_inf) e1 for any features, e1 chosen by ``interaction``.

    Args:
        e: (m,) or (B, m) feature errors s - s*.
        L: (m, 6) or (B, m, 6) interaction matrices at the current features (None for "desired").
        L_star: the same at the desired features (None for "current"); one (m, 6) serves every row.
        interaction: "current" (e1 = L^+ e), "desired" (L*^+ e), "mean" (((L + L*)/2)^+ e) or "mpj"
            ((L^+ e + L*^+ e)/2).
        gain: lambda, a positive float (1/s) or an AdaptiveGain evaluated on ||e1||_inf.
        rcond, damping: as in ``lstsq``.
        max_linear, max_angular: optional limits (m/s, rad/s), applied by one common factor.

    Returns:
        (6,) or (B, 6) twists in the camera frame.
    """
    if not isinstance(interaction, str) or interaction not in kernels.INTERACTIONS:
        raise ValueError(f"interaction must be one of {sorted(kernels.INTERACTIONS)}, got {interaction!r}")
    mode = kernels.INTERACTIONS.index(interaction)
    check_rcond_damping(rcond, damping)
    params = gain_parameters(check_gain(gain))
    lin, ang = check_limit(max_linear, "max_linear"), check_limit(max_angular, "max_angular")
    err = as_array(e, "e")
    single = err.ndim == 1
    err = np.ascontiguousarray(err[None] if single else err)
    if err.ndim != 2:
        raise ValueError(f"e must have shape (m,) or (B, m), got {np.shape(e)}")
    b, m = err.shape
    mats = []
    for name, value, needed in (
        ("L", L, mode != kernels.MODE_DESIRED),
        ("L_star", L_star, mode != kernels.MODE_CURRENT),
    ):
        if value is None:
            if needed:
                raise ValueError(f"{name} is required for interaction={interaction!r}")
            mats.append(np.zeros((1, m, 6)))
            continue
        a, _ = _matrices(value, name)
        if a.shape[1:] != (m, 6) or a.shape[0] not in (1, b):
            raise ValueError(f"{name} must have shape ({m}, 6) or ({b}, {m}, 6), got {np.shape(value)}")
        mats.append(a)
    twist, _, _, row = kernels.servo_law(err, mats[0], mats[1], mode, float(damping), float(rcond), *params, lin, ang)
    if row >= 0:
        raise ValueError("e must be finite" + ("" if single else f" (batch row {row})"))
    return twist[0] if single else twist


def saturate_twist(twist: np.ndarray, max_linear: float, max_angular: float) -> np.ndarray:
    """Scale twists (..., 6) by one common factor so that every |v_i| <= max_linear [m/s] and every
    |w_i| <= max_angular [rad/s]; the direction is kept (ViSP's vpRobot::saturateVelocities)."""
    a = check_last(twist, 6, "twist")
    lin = check_limit(max_linear, "max_linear")
    ang = check_limit(max_angular, "max_angular")
    return kernels.saturate(np.ascontiguousarray(a.reshape(-1, 6)), lin, ang).reshape(a.shape)
