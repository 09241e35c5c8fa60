"""The flat observation of the point-servo envs: one object that says where each block lives.

The sensor kernel writes the observation through it, the spaces take their bounds from it, the Goal
env slices its goals with it, and the baseline policies and the RL feature extractor read it back, so
the layout is defined here and nowhere else.

| block        | entries        | content                                                    | bounds       |
|--------------|----------------|------------------------------------------------------------|--------------|
| `xy`         | 0 .. 2n-1      | current features x0, y0, x1, y1, ... (normalized)          | [-b, b]      |
| `xy_star`    | 2n .. 4n-1     | desired features x0*, y0*, ...                             | [-b, b]      |
| `z`          | 4n .. 5n-1     | depth estimates, m                                          | [0, 2 z_max] |
| `z_star`     | 5n .. 6n-1     | desired depths Z*, m                                        | [0, 2 z_max] |
| `visible`    | 6n .. 7n-1     | visibility flags (0 when the point dropped out)             | [0, 1]       |
| `prev_action`| 7n .. 7n+5     | the previous action, clipped                                | [-1, 1]      |
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from ibvs_gym._numba import njit

BLOCKS = ("xy", "xy_star", "z", "z_star", "visible", "prev_action")


@dataclass(frozen=True)
class ObservationLayout:
    """Where each block of the flat observation of n points lives (see the module table).

    Args:
        n: the number of points (>= 1).
    """

    n: int

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int | np.integer) or not 1 <= self.n <= 1000:
            raise ValueError(
                f"n must be an integer in [1, 1000] (the number of points, as the envs allow), got {self.n!r}"
            )

    @classmethod
    def from_dim(cls, obs_dim: int, name: str = "obs_dim") -> ObservationLayout:
        """The layout of a flat observation with ``obs_dim`` = 7 n + 6 entries (``name`` for errors)."""
        if isinstance(obs_dim, bool) or not isinstance(obs_dim, int | np.integer):
            raise TypeError(f"{name} must be an integer, got {type(obs_dim).__name__}")
        n, rem = divmod(int(obs_dim) - 6, 7)
        if rem or not 1 <= n <= 1000:
            raise ValueError(f"{name}: a PointServo observation has 7 n + 6 entries, got {obs_dim}")
        return cls(n)

    @classmethod
    def from_space(cls, space: Any) -> ObservationLayout:
        """The layout of a flat Box space, or of the ``observation`` entry of the Goal env's Dict."""
        box = space["observation"] if hasattr(space, "spaces") else space
        shape = getattr(box, "shape", None)
        if shape is None:
            raise TypeError(f"observation_space must be a Box (or the Goal env's Dict), got {type(space).__name__}")
        return cls.from_dim(int(np.prod(shape)), "observation_space")

    @property
    def dim(self) -> int:
        return 7 * self.n + 6

    @property
    def sizes(self) -> tuple[int, ...]:
        """The number of entries of each block, in BLOCKS order."""
        n = self.n
        return (2 * n, 2 * n, n, n, n, 6)

    @property
    def offsets(self) -> np.ndarray:
        """(6,) int64 start of each block, in BLOCKS order (what the compiled writer takes)."""
        return np.cumsum((0, *self.sizes[:-1]), dtype=np.int64)

    @cached_property
    def _slices(self) -> dict[str, slice]:
        starts = self.offsets.tolist()
        return {k: slice(a, a + size) for k, a, size in zip(BLOCKS, starts, self.sizes, strict=True)}

    def slice(self, block: str) -> slice:
        """The slice of a block (one of BLOCKS) in the flat observation."""
        if block not in BLOCKS:
            raise ValueError(f"block must be one of {BLOCKS}, got {block!r}")
        return self._slices[block]

    def bounds(self, xy_bound: float, z_max: float) -> tuple[np.ndarray, np.ndarray]:
        """float32 (low, high) of the observation space: |x|, |y| <= xy_bound, depths in [0, 2 z_max]."""
        n = self.n
        low = np.r_[np.full(4 * n, -xy_bound), np.zeros(3 * n), -np.ones(6)].astype(np.float32)
        high = np.r_[np.full(4 * n, xy_bound), np.full(2 * n, 2 * z_max), np.ones(n), np.ones(6)].astype(np.float32)
        return low, high

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """Every block of (B, dim) observations as float64: xy and xy_star (B, n, 2), the others (B, k)."""
        o = np.asarray(obs, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != self.dim:
            raise ValueError(f"observation must have shape (B, {self.dim}), got {np.shape(obs)}")
        b = o.shape[0]
        out = {k: o[:, sl] for k, sl in self._slices.items()}
        out["xy"] = np.ascontiguousarray(out["xy"]).reshape(b, self.n, 2)
        out["xy_star"] = np.ascontiguousarray(out["xy_star"]).reshape(b, self.n, 2)
        return out


@njit
def write_observation(
    rows: np.ndarray,
    offsets: np.ndarray,
    xy: np.ndarray,
    xy_star: np.ndarray,
    z: np.ndarray,
    z_star: np.ndarray,
    visible: np.ndarray,
    prev_action: np.ndarray,
    obs: np.ndarray,
) -> None:
    """obs[b] (float32) of the rows listed in ``rows``, each block at its offset (ObservationLayout.offsets).

    xy, xy_star: (B, n, 2); z, z_star, visible: (B, n); prev_action: (B, 6).
    """
    n = xy.shape[1]
    for r in range(rows.shape[0]):
        b = rows[r]
        o = obs[b]
        for k in range(n):
            o[offsets[0] + 2 * k] = xy[b, k, 0]
            o[offsets[0] + 2 * k + 1] = xy[b, k, 1]
            o[offsets[1] + 2 * k] = xy_star[b, k, 0]
            o[offsets[1] + 2 * k + 1] = xy_star[b, k, 1]
            o[offsets[2] + k] = z[b, k]
            o[offsets[3] + k] = z_star[b, k]
            o[offsets[4] + k] = visible[b, k]
        for j in range(6):
            o[offsets[5] + j] = prev_action[b, j]
