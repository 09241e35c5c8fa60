"""Input checks shared by every layer (private to the package, importable by all of its modules).

Each check raises a ``ValueError`` that names the parameter and what it allows. The compiled kernels
check their inputs in the same pass as their math and return a status code instead of raising; the
codes and their messages live here, once, and ``raise_status`` turns a code into the error.
"""

from __future__ import annotations

import math
from typing import TypeGuard

import numpy as np
from numpy.typing import ArrayLike

#: Points closer than this along the optical axis are rejected (m).
MIN_DEPTH = 1e-6
#: The largest normalized image coordinate accepted: |x|, |y| <= 1e12, a ray 1e-12 rad from the image
#: plane (every env's observation bound is below 2e5). The interaction matrix holds x^2 and x y / Z, its
#: pseudo-inverse squares them again: at the bound, with Z down to MIN_DEPTH, that is 1e48, far inside
#: float64; a finite |x| near 1e77 overflowed on the way (at 1e155 L itself was inf). The compiled kernels
#: take it as an argument, so that numba's cache follows a change of it.
MAX_XY = 1e12
#: The largest metric magnitude accepted: positions and translations (m), twists (m/s, rad/s). 1e12 m is
#: seven times the Earth-Sun distance; sums, products and squares of such values stay finite.
MAX_METRIC = 1e12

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
    BAD_XY: f"xy must be finite and within +-{MAX_XY:g} (normalized coordinates)",
    BAD_XY_STAR: f"xy_star must be finite and within +-{MAX_XY:g} (normalized coordinates)",
    BAD_Z: depth_message("Z", "finite"),
    BAD_Z_STAR: depth_message("Z_star", "finite"),
    Z_BEHIND: depth_message("Z", "behind"),
    Z_STAR_BEHIND: depth_message("Z_star", "behind"),
    Z_CLOSE: depth_message("Z", "close"),
    Z_STAR_CLOSE: depth_message("Z_star", "close"),
    BAD_TWIST: f"twist must be finite and within +-{MAX_METRIC:g} (m/s, rad/s)",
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
    a = as_array(x, name)
    k = len(trailing)
    if a.ndim < k or a.shape[a.ndim - k :] != trailing:
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, trailing))}), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    lead = a.shape[: a.ndim - k]
    return np.ascontiguousarray(a.reshape((-1, *trailing))), lead


def check_bounded(a: np.ndarray, name: str, bound: float, unit: str = "") -> None:
    """Raise a ValueError naming ``name`` unless every value of ``a`` is finite with |value| <= bound."""
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    if a.size and bound < math.inf and float(np.abs(a).max()) > bound:
        raise ValueError(f"{name} must be within +-{bound:g}{unit and ' ' + unit}, got {float(np.abs(a).max()):.3g}")


def check_last(a: ArrayLike, k: int, name: str, bound: float = math.inf, unit: str = "") -> np.ndarray:
    """A finite float64 array of shape (..., k), every |value| <= bound."""
    arr = as_array(a, name)
    if arr.shape[-1:] != (k,):
        raise ValueError(f"{name} must have shape (..., {k}), got {arr.shape}")
    check_bounded(arr, name, bound, unit)
    return arr


def check_points(xy: ArrayLike, name: str) -> tuple[np.ndarray, bool]:
    """(N, 2) or (B, N, 2) finite normalized points within +-MAX_XY -> ((B, N, 2) float64, was_single)."""
    a = as_array(xy, name)
    if a.ndim not in (2, 3) or a.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) or (B, N, 2), got {a.shape}")
    check_bounded(a, name, MAX_XY, "(normalized coordinates)")
    single = a.ndim == 2
    return np.ascontiguousarray(a[None] if single else a), single


def as_points(xy: ArrayLike, name: str) -> tuple[np.ndarray, bool]:
    """(N, 2) or (B, N, 2) points -> ((B, N, 2) C-contiguous float64, was_single), shape-checked only.

    The values are checked by the compiled kernel that consumes them (see raise_status). The result
    may be the caller's array (``as_read_only``): read it, never write to it.
    """
    a = as_read_only(xy, name)
    single = a.ndim == 2
    if single:
        a = a[None]
    if a.ndim != 3 or a.shape[2] != 2 or a.shape[1] < 1:
        raise ValueError(f"{name} must have shape (N, 2) or (B, N, 2), got {np.shape(xy)}")
    return (a if a.flags.c_contiguous else np.ascontiguousarray(a)), single


def as_depths(Z: ArrayLike, b: int, n: int, name: str) -> np.ndarray:
    """A scalar, (N,), (1, N) or (B, N) depths -> (1, N) or (B, N) C-contiguous float64, shape-checked
    (possibly the caller's array, ``as_read_only``: read it, never write to it)."""
    a = as_read_only(Z, name)
    if a.ndim == 0:
        a = np.full((1, n), float(a))
    elif a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != n or a.shape[0] not in (1, b):
        raise ValueError(f"{name} must be a scalar or have shape ({n},) or ({b}, {n}), got {np.shape(Z)}")
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


def check_object_points(points: object) -> np.ndarray:
    """Object points (N, 3) in the object frame, N >= 1, finite."""
    p, lead = as_batch(points, (3,), "object_points")
    if len(lead) != 1 or p.shape[0] < 1:
        raise ValueError(f"object_points must have shape (N, 3) with N >= 1, got {np.shape(points)}")
    return p


def check_limit(value: float | None, name: str) -> float:
    """A twist limit: None (no limit) or a finite value > 0."""
    if value is None:
        return math.inf
    return as_float(value, name, low=0.0, low_open=True)


def check_rcond_damping(rcond: float, damping: float) -> None:
    """The pseudo-inverse's relative threshold rcond in [0, 1) and the damping mu >= 0, both finite."""
    if as_float(rcond, "rcond", low=0.0, high=1.0) >= 1.0:
        raise ValueError(f"rcond must be in [0, 1), got {rcond}")
    as_float(damping, "damping", low=0.0, high=1e6)


# --------------------------------------------------------------------------------------------
# Scalars, arrays and poses from user input: a TypeError or ValueError that names the parameter
# --------------------------------------------------------------------------------------------
#: The smallest twist limit an env or a policy accepts (m/s or rad/s): no robot's, and far above what makes
#: the policies' division of a twist by its limits overflow.
MIN_TWIST_LIMIT = 1e-6


def as_float(
    value: object,
    name: str,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    unit: str = "",
) -> float:
    """A finite real number in [low, high] (or (low, high] with ``low_open``); bools, strings, None,
    complex and non-finite values are refused."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number{unit and ' (' + unit + ')'}, got {type(value).__name__}")
    v = float(value)
    lo_ok = v > low if low_open else v >= low
    if not (math.isfinite(v) and lo_ok and v <= high):
        lo = "(" if low_open else "["
        raise ValueError(f"{name} must be finite and in {lo}{low:g}, {high:g}]{unit and ' ' + unit}, got {value!r}")
    return v


def as_int(value: object, name: str, *, low: int = 0, high: int | None = None) -> int:
    """An integer (not a bool) in [low, high]."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    v = int(value)
    if v < low or (high is not None and v > high):
        raise ValueError(f"{name} must be an integer in [{low}, {'inf' if high is None else high}], got {v}")
    return v


_FLOAT64 = np.dtype(np.float64)


def taken_as_is(value: object) -> TypeGuard[np.ndarray]:
    """Whether ``as_read_only`` hands ``value`` back itself (a float64 ndarray), not a copy of it."""
    return type(value) is np.ndarray and value.dtype == _FLOAT64


def as_read_only(value: object, name: str) -> np.ndarray:
    """``as_array`` without its copy when ``value`` already is a float64 ndarray: the caller's own array,
    to read and never to write (the hot paths' inputs: a copy costs more than the kernel that reads it)."""
    if taken_as_is(value):
        return value
    return as_array(value, name)


def as_kernel_input(a: np.ndarray) -> np.ndarray:
    """``a`` as a compiled kernel best takes it: C-contiguous and writable (a copy only when it is neither).
    numba compiles one specialization per layout and per read-only flag, and a broadcast view is read-only:
    without this, the same kernel compiles twice (a whole 2 1/2 D law's worth of seconds on a fresh clone)."""
    if a.flags.c_contiguous and a.flags.writeable and a.dtype == _FLOAT64:
        return a
    return np.array(a, dtype=np.float64, order="C")


def as_array(value: object, name: str) -> np.ndarray:
    """A real float64 array from numbers, lists or arrays; ragged, dict, string, object or complex input
    raises an error that names the parameter."""
    if isinstance(value, str | bytes | dict) or value is None:
        raise TypeError(f"{name} must be an array of numbers, got {type(value).__name__}")
    try:
        raw = np.asarray(value)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{name} must be a regular (not ragged) array of numbers ({exc})") from None
    if raw.dtype == object or raw.dtype.kind not in "biuf":
        raise TypeError(f"{name} must be an array of real numbers, got dtype {raw.dtype}")
    return raw.astype(np.float64)


#: How far a rotation may be from orthonormal (||R^T R - I||_max), and a pose's bottom row from [0 0 0 1].
SO3_TOL = 1e-6


def check_rotations(R: np.ndarray, name: str) -> None:
    """Every (..., 3, 3) matrix is a rotation: R^T R = I within SO3_TOL and det R = +1."""
    gram = np.swapaxes(R, -1, -2) @ R
    if (np.abs(gram - np.eye(3)) > SO3_TOL).any():
        raise ValueError(f"{name} must be a rotation (orthonormal within {SO3_TOL}); got a scaled or sheared matrix")
    if (np.linalg.det(R) <= 0).any():
        raise ValueError(f"{name} must be a rotation (det +1), got a reflection")


def check_poses(T: np.ndarray, name: str) -> None:
    """Every (..., 4, 4) matrix is a rigid transform: a rotation block, the bottom row [0, 0, 0, 1], and a
    translation within +-MAX_METRIC m."""
    if (np.abs(T[..., 3, :] - (0.0, 0.0, 0.0, 1.0)) > SO3_TOL).any():
        raise ValueError(f"{name} must be a homogeneous transform (bottom row [0, 0, 0, 1])")
    check_rotations(T[..., :3, :3], name)
    if T.size and float(np.abs(T[..., :3, 3]).max()) > MAX_METRIC:
        raise ValueError(f"{name}: translations must be within +-{MAX_METRIC:g} m")


def as_pose(value: object, name: str) -> np.ndarray:
    """One rigid transform (4, 4), float64, checked."""
    T = as_array(value, name)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be one (4, 4) homogeneous transform, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise ValueError(f"{name} must be finite")
    check_poses(T, name)
    return T


def as_point_pair(xy: ArrayLike, xy_star: ArrayLike) -> tuple[np.ndarray, np.ndarray, bool]:
    """Current and desired normalized features, shape- and finite-checked: (B, N, 2) each (the desired
    broadcast to the batch), and whether ``xy`` was one (N, 2) set (the controllers' common input)."""
    pts, single = as_points(xy, "xy")
    b, n = pts.shape[:2]
    star, _ = as_points(xy_star, "xy_star")
    if star.shape[1] != n or star.shape[0] not in (1, b):
        raise ValueError(f"xy_star must have shape ({n}, 2) or ({b}, {n}, 2), got {np.shape(xy_star)}")
    for name, a in (("xy", pts), ("xy_star", star)):
        check_bounded(a, name, MAX_XY, "(normalized coordinates)")
    return pts, np.broadcast_to(star, (b, n, 2)), single


def as_checked_depths(Z: ArrayLike, b: int, n: int, name: str) -> np.ndarray:
    """(B, N) depths from a scalar, (N,), (1, N) or (B, N), each finite and >= MIN_DEPTH (``check_depth``)."""
    z = np.broadcast_to(as_depths(Z, b, n, name), (b, n))
    check_depth(z, name)
    return z


def as_twist_batch(twist: ArrayLike, b: int, name: str) -> np.ndarray:
    """(B, 6) finite twists from (6,) (when B = 1) or (B, 6)."""
    a = as_array(twist, name)
    if a.size != 6 * b or a.shape[-1] != 6 or not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite with shape (6,) or ({b}, 6), got {np.shape(twist)}")
    return a.reshape(b, 6)
