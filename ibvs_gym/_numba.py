"""The one numba decorator of the package (private; every compiled kernel uses it).

Kernels live beside the module whose math they implement (``geometry/kernels.py``,
``features/kernels.py``, ``controllers/kernels.py``, ``envs/_sensor.py`` ...); this module only fixes how
they are compiled, so that a change of options (caching, the error model) is made once.

Why numba at all: one closed-loop servo iteration on four points is a handful of 3x3 and 8x6
operations, where numpy spends its time in per-call overhead (``np.linalg.pinv`` alone costs about
30 us single and 7.5 ms for a batch of 1024 on this machine). ``benchmarks/speed.py`` measures the
gain against a plain numpy reference loop in the same run.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba as nb

F = TypeVar("F", bound=Callable[..., Any])

#: cache: compiled once per machine; nogil: callable from threads; error_model numpy: 1/0 gives inf.
OPTIONS: dict[str, Any] = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def njit(fn: F) -> F:
    """Compile ``fn`` with the package's options; the result keeps ``fn``'s signature for the type checker."""
    compiled: F = nb.njit(**OPTIONS)(fn)
    return compiled
