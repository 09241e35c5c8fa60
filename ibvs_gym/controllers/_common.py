"""Input checks and twist saturation shared by the controllers."""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym import _kernels
from ibvs_gym.camera import check_depth
from ibvs_gym.geometry._batch import as_batch


def check_points(xy: object, name: str) -> tuple[np.ndarray, bool]:
    """(N, 2) or (B, N, 2) finite normalized points -> ((B, N, 2) float64, was_single)."""
    a = np.asarray(xy, dtype=np.float64)
    if a.ndim not in (2, 3) or a.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) or (B, N, 2), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    single = a.ndim == 2
    return np.ascontiguousarray(a[None] if single else a), single


def check_depths(Z: np.ndarray | float, shape: tuple[int, int], name: str) -> np.ndarray:
    """Depths broadcast to (B, N), checked finite, in front of the camera and not too close."""
    a = np.asarray(Z, dtype=np.float64)
    try:
        a = np.broadcast_to(a, shape)
    except ValueError:
        raise ValueError(f"{name} must broadcast to shape {shape}, got {np.shape(Z)}") from None
    check_depth(a, name)
    return np.ascontiguousarray(a)


def check_object_points(points: np.ndarray) -> np.ndarray:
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
