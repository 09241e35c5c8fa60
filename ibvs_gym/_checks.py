"""Input checks shared by every layer (private to the package, importable by all of its modules).

Each check raises a ``ValueError`` that names the parameter and what it allows. The compiled kernels
check their inputs in the same pass as their math and return a status code instead of raising; the
codes and their messages live here, once, and ``raise_status`` turns a code into the error.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

#: Points closer than this along the optical axis are rejected (m).
MIN_DEPTH = 1e-6

# Status codes of the compiled kernels (0 = ok). numba reads these module globals as constants.
OK, BAD_XY, BAD_XY_STAR, BAD_Z, BAD_Z_STAR, Z_BEHIND, Z_STAR_BEHIND, Z_CLOSE, Z_STAR_CLOSE, BAD_TWIST = range(10)


def depth_message(name: str, problem: str) -> str:
    """The message of a bad depth: problem is "finite", "behind" or "close"."""
    return {
        "finite": f"{name}: depths must be finite",
        "behind": f"{name}: a point is behind the camera (Z <= 0)",
        "close": f"{name}: a point is too close to the camera (Z < {MIN_DEPTH} m)",
    }[problem]


STATUS_MESSAGES = {
    BAD_XY: "xy must be finite",
    BAD_XY_STAR: "xy_star must be finite",
    BAD_Z: depth_message("Z", "finite"),
    BAD_Z_STAR: depth_message("Z_star", "finite"),
    Z_BEHIND: depth_message("Z", "behind"),
    Z_STAR_BEHIND: depth_message("Z_star", "behind"),
    Z_CLOSE: depth_message("Z", "close"),
    Z_STAR_CLOSE: depth_message("Z_star", "close"),
    BAD_TWIST: "twist must be finite",
}


def raise_status(status: int, row: int, single: bool) -> None:
    """Raise the ValueError that a kernel's status code stands for."""
    where = "" if single or row < 0 else f" (batch row {row})"
    raise ValueError(STATUS_MESSAGES[status] + where)


def check_depth(Z: ArrayLike, name: str = "Z") -> None:
    """Raise a clear ValueError if a depth is non-finite, not positive, or below MIN_DEPTH."""
    z = np.asarray(Z)
    if not np.isfinite(z).all():
        raise ValueError(depth_message(name, "finite"))
    if (z <= 0).any():
        raise ValueError(f"{depth_message(name, 'behind')}, min Z = {z.min():.3g} m")
    if (z < MIN_DEPTH).any():
        raise ValueError(f"{depth_message(name, 'close')}, min Z = {z.min():.3g} m")


def as_batch(x: object, trailing: tuple[int, ...], name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """Check that ``x`` is finite with the given trailing shape; return it as (B, *trailing) float64
    and its leading shape.

    Raises:
        ValueError: naming ``name`` when the shape is wrong or a value is not finite.
    """
    a = np.asarray(x, dtype=np.float64)
    k = len(trailing)
    if a.ndim < k or a.shape[a.ndim - k :] != trailing:
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, trailing))}), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    lead = a.shape[: a.ndim - k]
    return np.ascontiguousarray(a.reshape((-1, *trailing))), lead


def batched(kernel: Callable[[np.ndarray], np.ndarray], x: object, trailing: tuple[int, ...], name: str) -> np.ndarray:
    """Apply a flat-batch kernel to ``x`` with any leading axes."""
    flat, lead = as_batch(x, trailing, name)
    out = kernel(flat)
    return out.reshape(lead + out.shape[1:])


def check_last(a: ArrayLike, k: int, name: str) -> np.ndarray:
    """A finite float64 array of shape (..., k)."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape[-1:] != (k,):
        raise ValueError(f"{name} must have shape (..., {k}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    return arr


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


def check_rcond_damping(rcond: float, damping: float) -> None:
    """The pseudo-inverse's relative threshold rcond in [0, 1) and the damping mu >= 0, both finite."""
    if not (math.isfinite(rcond) and 0.0 <= rcond < 1.0):
        raise ValueError(f"rcond must be in [0, 1), got {rcond}")
    if not (math.isfinite(damping) and damping >= 0.0):
        raise ValueError(f"damping must be finite and >= 0, got {damping}")
