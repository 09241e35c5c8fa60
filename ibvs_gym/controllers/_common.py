"""Input checks and twist saturation shared by the controllers."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ibvs_gym import _kernels
from ibvs_gym.camera import MIN_DEPTH
from ibvs_gym.geometry._batch import as_batch


def check_points(xy: ArrayLike, name: str) -> tuple[np.ndarray, bool]:
    """(N, 2) or (B, N, 2) finite normalized points -> ((B, N, 2) float64, was_single)."""
    a = np.asarray(xy, dtype=np.float64)
    if a.ndim not in (2, 3) or a.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) or (B, N, 2), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    single = a.ndim == 2
    return np.ascontiguousarray(a[None] if single else a), single


def as_points(xy: ArrayLike, name: str) -> tuple[np.ndarray, bool]:
    """(N, 2) or (B, N, 2) points -> ((B, N, 2) C-contiguous float64, was_single), shape-checked only.

    The values are checked by the compiled kernel that consumes them (see raise_status).
    """
    a = np.asarray(xy, dtype=np.float64)
    single = a.ndim == 2
    if single:
        a = a[None]
    if a.ndim != 3 or a.shape[2] != 2 or a.shape[1] < 1:
        raise ValueError(f"{name} must have shape (N, 2) or (B, N, 2), got {np.shape(xy)}")
    return (a if a.flags.c_contiguous else np.ascontiguousarray(a)), single


def as_depths(Z: ArrayLike, b: int, n: int, name: str) -> np.ndarray:
    """A scalar, (N,), (1, N) or (B, N) depths -> (1, N) or (B, N) C-contiguous float64, shape-checked."""
    a = np.asarray(Z, dtype=np.float64)
    if a.ndim == 0:
        a = np.full((1, n), float(a))
    elif a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != n or a.shape[0] not in (1, b):
        raise ValueError(f"{name} must be a scalar or have shape ({n},) or ({b}, {n}), got {np.shape(Z)}")
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


_STATUS = {
    _kernels.BAD_XY: "xy must be finite",
    _kernels.BAD_XY_STAR: "xy_star must be finite",
    _kernels.BAD_Z: "Z: depths must be finite",
    _kernels.BAD_Z_STAR: "Z_star: depths must be finite",
    _kernels.Z_BEHIND: "Z: a point is behind the camera (Z <= 0)",
    _kernels.Z_STAR_BEHIND: "Z_star: a point is behind the camera (Z <= 0)",
    _kernels.Z_CLOSE: f"Z: a point is too close to the camera (Z < {MIN_DEPTH} m)",
    _kernels.Z_STAR_CLOSE: f"Z_star: a point is too close to the camera (Z < {MIN_DEPTH} m)",
    _kernels.BAD_TWIST: "twist must be finite",
}


def raise_status(status: int, row: int, single: bool) -> None:
    """Raise the ValueError that a kernel's status code stands for."""
    where = "" if single or row < 0 else f" (batch row {row})"
    raise ValueError(_STATUS[status] + where)


def check_object_points(points: ArrayLike) -> np.ndarray:
    """Object points (N, 3) in the object frame, N >= 1, finite."""
    p, lead = as_batch(points, (3,), "object_points")
    if len(lead) != 1 or p.shape[0] < 1:
        raise ValueError(f"object_points must have shape (N, 3) with N >= 1, got {np.shape(points)}")
    return p


def check_limit(value: float | None, name: str) -> float:
    """A twist limit: None (no limit) or a finite value > 0."""
    if value is None:
        return math.inf
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be finite and > 0 (or None for no limit), got {value}")
    return float(value)


def saturate_twist(twist: np.ndarray, max_linear: float, max_angular: float) -> np.ndarray:
    """Scale twists (..., 6) by one common factor so that every |v_i| <= max_linear [m/s] and every
    |w_i| <= max_angular [rad/s]; the direction is kept (ViSP's vpRobot::saturateVelocities)."""
    a = np.asarray(twist, dtype=np.float64)
    if a.shape[-1:] != (6,):
        raise ValueError(f"twist must have shape (..., 6), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("twist must be finite")
    lin = check_limit(max_linear, "max_linear")
    ang = check_limit(max_angular, "max_angular")
    return _kernels.saturate(np.ascontiguousarray(a.reshape(-1, 6)), lin, ang).reshape(a.shape)
