"""LineServo-v0: PointServo's task observed through the target's edges, as image lines (rho, theta).

The target polygon's n edges (corner i to corner i + 1, the last back to the first) are seen as the image
lines through their projected end points, (rho, theta) of ``ibvs_gym.features.lines`` (x cos theta +
y sin theta = rho, normalized coordinates). The plant, the task (its success is still the corners'
pixel error, the same pose as the lines'), the tiers, the noise and the action are PointServo-v0's; only
the observation differs. The lines come from the sensor's noisy, held corners, so pixel noise, dropout
and intrinsics error reach them as they would an edge detector's; the target plane is fitted to the
corners' depth estimates (depth bias and noise reach it).

| block         | entries        | content                                                         | bounds     |
|---------------|----------------|-----------------------------------------------------------------|------------|
| `lines`       | 0 .. 2n-1      | current lines rho0, theta0, rho1, ... (edge i: corner i to i+1) | [-r, r],   |
|               |                |                                                                 | [-pi, pi]  |
| `lines_star`  | 2n .. 4n-1     | desired lines                                                   | as above   |
| `plane`       | 4n .. 4n+3     | the target plane (A, B, C, D): A X + B Y + C Z + D = 0, unit    | [-1, 1],   |
|               |                | normal away from the camera                                     | [-d, 0]    |
| `plane_star`  | 4n+4 .. 4n+7   | the desired plane                                               | as above   |
| `visible`     | 4n+8 .. 5n+7   | edge flags: both its corners observed                           | [0, 1]     |
| `prev_action` | 5n+8 .. 5n+13  | the previous action, clipped                                    | [-1, 1]    |

r = sqrt(2) b and d = 2 z_max sqrt(1 + 2 b^2), b and z_max PointServo's bounds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from ibvs_gym.envs.core import ServoCore, TaskConfig
from ibvs_gym.envs.mapped import MappedVectorEnv, block_slices, fit_plane
from ibvs_gym.envs.point_servo import PointServoEnv

LINE_BLOCKS = ("lines", "lines_star", "plane", "plane_star", "visible", "prev_action")


def edge_lines(xy: np.ndarray) -> np.ndarray:
    """(rho, theta) (B, n, 2) of the edges of polygons xy (B, n, 2): corner i to corner i + 1 (cyclic).

    A degenerate edge (its two corners within 1e-12: held at the same value) gives (0, 0) rather than
    NaN, so that an observation is always finite; ``features.lines.line_features`` refuses it instead.
    """
    d = np.roll(xy, -1, axis=-2) - xy
    length = np.hypot(d[..., 0], d[..., 1])
    ok = length > 1e-12
    safe = np.where(ok, length, 1.0)
    nx, ny = np.where(ok, -d[..., 1] / safe, 1.0), np.where(ok, d[..., 0] / safe, 0.0)
    theta = np.arctan2(ny, nx)
    rho = nx * xy[..., 0] + ny * xy[..., 1]
    return np.stack([np.where(ok, rho, 0.0), np.where(ok, theta, 0.0)], axis=-1)


class LineObservation:
    """PointServo's flat observations (B, 7n + 6) -> LineServo's (B, 5n + 14) (the module's table)."""

    def __init__(self, config: TaskConfig) -> None:
        self.layout = config.layout
        self.n = n = self.layout.n
        b, z_max = config.xy_bound, config.z_max
        self.slices, self.dim = block_slices(LINE_BLOCKS, (2 * n, 2 * n, 4, 4, n, 6))
        r, d = np.sqrt(2.0) * b, 2.0 * z_max * np.sqrt(1.0 + 2.0 * b * b)
        line_lo, line_hi = np.tile([-r, -np.pi], n), np.tile([r, np.pi], n)
        plane_lo, plane_hi = np.array([-1.0, -1.0, -1.0, -d]), np.array([1.0, 1.0, 1.0, 0.0])
        self.low = np.concatenate([line_lo, line_lo, plane_lo, plane_lo, np.zeros(n), -np.ones(6)]).astype(np.float32)
        self.high = np.concatenate([line_hi, line_hi, plane_hi, plane_hi, np.ones(n), np.ones(6)]).astype(np.float32)

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, dtype=np.float32)

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The blocks of line observations (..., 5n + 14): lines (..., n, 2), planes (..., 4), the rest flat."""
        out = {k: obs[..., s] for k, s in self.slices.items()}
        for k in ("lines", "lines_star"):
            out[k] = out[k].reshape((*obs.shape[:-1], self.n, 2))
        return out

    def observe(self, core: ServoCore, rows: slice | np.ndarray = slice(None)) -> np.ndarray:
        """The observations (len(rows), dim) of ``core``'s rows (``mapped.FeatureObservation``)."""
        return self.from_point_obs(core.obs[rows])

    def from_point_obs(self, point_obs: np.ndarray) -> np.ndarray:
        """float32 (B, 5n + 14) of point observations (B, 7n + 6)."""
        p = self.layout.split(np.asarray(point_obs, dtype=np.float64))
        vis = p["visible"]
        out = np.concatenate(
            [
                edge_lines(p["xy"]).reshape(len(vis), -1),
                edge_lines(p["xy_star"]).reshape(len(vis), -1),
                fit_plane(p["xy"], p["z"]),
                fit_plane(p["xy_star"], p["z_star"]),
                vis * np.roll(vis, -1, axis=-1),
                p["prev_action"],
            ],
            axis=-1,
        )
        return np.clip(out, self.low, self.high).astype(np.float32)


class LineServoEnv(PointServoEnv):
    r"""Servo a camera so that the target polygon's edges reach their desired image lines.

    PointServo-v0's task, plant, tiers, noise, rewards and action (see its documentation); the
    observation is the edges' image lines, the target plane and the previous action (the module's
    table, ``ibvs_gym.envs.line_servo``). Success is the corners' pixel error within tolerance, as
    PointServo's (the lines of a polygon fix the same pose).

    ## Observation Space
    `Box(float32)` of size 5 n + 14 (n corners and n edges): current and desired lines (rho, theta)
    per edge, the fitted target plane and the desired one (A, B, C, D), the edges' visibility, the
    previous action.

    ## Arguments
    PointServoEnv's (its table).

    ## Version History
    - v0: initial release.
    """

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        self.lines = LineObservation(self._config)
        return self.lines.space()

    def _obs(self) -> Any:
        return self.lines.observe(self._core, slice(0, 1))[0]


class LineServoVectorEnv(MappedVectorEnv):
    """LineServo-v0 natively vectorized: PointServoVectorEnv (one ServoCore of B cameras, autoreset and
    seeds as its own) with the line observation (``LineObservation``) of every row.

    ## Arguments
    PointServoVectorEnv's (its table).
    """

    _observation_attr = "lines"
    _make_observation = staticmethod(LineObservation)


__all__ = [
    "LineObservation",
    "LineServoEnv",
    "LineServoVectorEnv",
    "edge_lines",
]
