"""Compiled 3x3 linear algebra for the homography and pose kernels (``homography_kernels``,
``pnp_kernels``): products, the adjugate inverse, a finiteness test.

Why by hand: at this size numba's ``@`` calls BLAS through checks that cost more than the nine sums, and
each ``@``, slice copy or array expression compiles numpy's broadcasting and its error messages, which
doubled the kernels' compile time on a fresh clone (``make speed``'s first-call table).
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym._numba import njit


@njit
def det3(a: np.ndarray) -> float:
    return (
        a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
        - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
        + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0])
    )


@njit
def mul3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b of 3x3 matrices (a loop: numba's BLAS call costs more than the product at this size)."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
    return out


@njit
def gram3(a: np.ndarray) -> np.ndarray:
    """a^T a of a 3x3 matrix (not ``mul3(a.T, a)``: a transposed view compiles one more specialization)."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[0, i] * a[0, j] + a[1, i] * a[1, j] + a[2, i] * a[2, j]
    return out


@njit
def matvec3(a: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = a @ x of a 3x3 matrix and a 3-vector (a loop, as ``_mul3``)."""
    for i in range(3):
        out[i] = a[i, 0] * x[0] + a[i, 1] * x[1] + a[i, 2] * x[2]


@njit
def all_finite(a: np.ndarray) -> bool:
    """Every entry of a (any shape) finite: one loop (np.isfinite(a).all() compiles a ufunc and a reduction)."""
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True


@njit
def inverse3(a: np.ndarray, out: np.ndarray) -> bool:
    """out = a^-1 (3, 3) by the adjugate; False when a is singular."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    if det == 0.0 or not math.isfinite(det):
        return False
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[1, 0] = c01 * inv
    out[2, 0] = c02 * inv
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * inv
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * inv
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv
    return True


@njit
def solve3(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> bool:
    """out = a^-1 b of a 3x3 system; False (out untouched) when a is singular."""
    inv = np.empty((3, 3))
    if not inverse3(a, inv):
        return False
    matvec3(inv, b, out)
    return True
