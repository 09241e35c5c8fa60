"""Validation and leading-axis handling shared by the geometry wrappers."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def as_batch(x: object, trailing: tuple[int, ...], name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """Check that ``x`` is finite with the given trailing shape; return it as (B, *trailing) float64.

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
