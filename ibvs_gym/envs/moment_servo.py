"""MomentServo-v0: PointServo's task observed through the image moments of the target's region.

The target is a planar polygon (by default ViSP's moment-polygon target, a 0.4 x 0.2 m rectangle;
any polygon whose second-order moments are not isotropic: not a square); the region its observed
corners enclose in the image gives the raw moments m_pq (``features.moments.polygon_moments``, exact
by Green's theorem) and Tahri & Chaumette's six features (x_n, y_n, a_n, s_x, s_y, alpha). The plant,
the task (success is still the corners' pixel error), the tiers, the noise and the action are
PointServo-v0's. The corners are the sensor's noisy, held ones, so pixel noise, dropout and intrinsics
error reach the moments; the target plane is fitted to the corners' depth estimates.

| block          | entries     | content                                                              |
|----------------|-------------|----------------------------------------------------------------------|
| `features`     | 0 .. 5      | x_n, y_n, a_n, s_x, s_y, alpha (``features.moments.moment_features``) |
| `features_star`| 6 .. 11     | the same at the desired pose                                         |
| `moments`      | 12 .. 26    | raw moments m_pq, p + q <= 4 (``MOMENT_ORDER``), in ``PQ`` order       |
| `moments_star` | 27 .. 41    | the desired ones                                                     |
| `plane`        | 42 .. 45    | the fitted target plane (A, B, C, D), unit normal away from the camera |
| `plane_star`   | 46 .. 49    | the desired plane                                                    |
| `visible`      | 50 .. 49+n  | the corners' visibility flags                                        |
| `prev_action`  | 50+n .. 55+n| the previous action, clipped                                         |

A region of (near) zero area, or with isotropic second-order moments, has no features: its blocks are
0 (an observation is always finite).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from ibvs_gym.envs.core import ServoCore, TaskConfig
from ibvs_gym.envs.mapped import MappedVectorEnv, block_slices, fit_plane
from ibvs_gym.envs.point_servo import PointServoEnv
from ibvs_gym.features.moments import MIN_AREA, moment_features, polygon_moments

MOMENT_BLOCKS = (
    "features",
    "features_star",
    "moments",
    "moments_star",
    "plane",
    "plane_star",
    "visible",
    "prev_action",
)
#: the raw moments observed: every m_pq with p + q <= MOMENT_ORDER (what the features' matrix needs)
MOMENT_ORDER = 4
PQ = tuple((p, q) for p in range(MOMENT_ORDER + 1) for q in range(MOMENT_ORDER + 1 - p))
#: ViSP's moment-polygon target (servoMomentPolygon.cpp): a 0.4 x 0.2 m rectangle
RECTANGLE = np.array([[-0.2, -0.1, 0.0], [0.2, -0.1, 0.0], [0.2, 0.1, 0.0], [-0.2, 0.1, 0.0]])


class MomentObservation:
    """PointServo's flat observations (B, 7n + 6) -> MomentServo's (the module's table)."""

    def __init__(self, config: TaskConfig) -> None:
        self.layout = config.layout
        self.n = n = self.layout.n
        self.slices, self.dim = block_slices(MOMENT_BLOCKS, (6, 6, len(PQ), len(PQ), 4, 4, n, 6))
        b, z_max = config.xy_bound, config.z_max
        big = np.float32(1e6)  # the features and moments are finite but have no tight bound
        d = 2.0 * z_max * np.sqrt(1.0 + 2.0 * b * b)
        self.low = np.concatenate(
            [np.full(2 * 6 + 2 * len(PQ), -big), [-1, -1, -1, -d] * 2, np.zeros(n), -np.ones(6)]
        ).astype(np.float32)
        self.high = np.concatenate(
            [np.full(2 * 6 + 2 * len(PQ), big), [1, 1, 1, 0] * 2, np.ones(n), np.ones(6)]
        ).astype(np.float32)
        self._cache: tuple[np.ndarray, ...] | None = None  # the desired blocks' values (``_desired``)

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, dtype=np.float32)

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The blocks of observations (..., dim)."""
        return {k: obs[..., s] for k, s in self.slices.items()}

    @staticmethod
    def moment_table(flat: np.ndarray) -> np.ndarray:
        """(..., MOMENT_ORDER + 1, MOMENT_ORDER + 1) raw moments from the flat block (..., len(PQ))."""
        M = np.zeros((*flat.shape[:-1], MOMENT_ORDER + 1, MOMENT_ORDER + 1))
        for k, (p, q) in enumerate(PQ):
            M[..., p, q] = flat[..., k]
        return M

    @staticmethod
    def _region(
        xy: np.ndarray, a_star: np.ndarray | float, z_star: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(features (B, 6), flat moments (B, len(PQ))) of polygons xy (B, n, 2), zeros where undefined."""
        B = xy.shape[0]
        feats, flat = np.zeros((B, 6)), np.zeros((B, len(PQ)))
        prev = np.roll(xy, 1, axis=-2)
        area = 0.5 * np.abs((prev[..., 0] * xy[..., 1] - xy[..., 0] * prev[..., 1]).sum(-1))  # the shoelace (m00)
        ok = area > MIN_AREA  # False for a non-finite polygon too
        if ok.any():
            M = polygon_moments(xy[ok], MOMENT_ORDER)
            with np.errstate(divide="ignore", invalid="ignore"):
                f = moment_features(M, np.broadcast_to(a_star, B)[ok], np.broadcast_to(z_star, B)[ok])
            good = np.isfinite(f).all(axis=-1)
            rows = np.flatnonzero(ok)[good]
            feats[rows] = f[good]
            flat[rows] = np.stack([M[good][:, p, q] for p, q in PQ], axis=-1)
        return feats, flat

    def _desired(self, xy_star: np.ndarray, z_star: np.ndarray) -> tuple[np.ndarray, ...]:
        """(plane*, a*, Z*, features*, moments*) of the desired blocks (B, n, 2), (B, n): the rows whose
        desired blocks differ from the last call's are computed, the others kept (they change only at a
        reset, with the believed intrinsics; each row's values are those of computing it alone)."""
        key = np.concatenate([xy_star.reshape(len(xy_star), -1), z_star], axis=-1)
        cached = self._cache is not None and self._cache[0].shape == key.shape
        rows = np.flatnonzero((key != self._cache[0]).any(axis=-1)) if cached else np.arange(len(key))
        if not cached:
            self._cache = (
                key.copy(),
                np.zeros((len(key), 4)),
                np.zeros(len(key)),
                np.zeros(len(key)),
                np.zeros((len(key), 6)),
                np.zeros((len(key), len(PQ))),
            )
        c = self._cache
        if rows.size:
            plane_star = fit_plane(xy_star[rows], z_star[rows])
            z = -plane_star[:, 3] / plane_star[:, 2]
            a = polygon_moments(xy_star[rows], 0)[:, 0, 0]
            f, m = self._region(xy_star[rows], a, z)
            c[0][rows], c[1][rows], c[2][rows], c[3][rows], c[4][rows], c[5][rows] = key[rows], plane_star, a, z, f, m
        return c[1], c[2], c[3], c[4], c[5]

    def observe(self, core: ServoCore, rows: slice | np.ndarray = slice(None)) -> np.ndarray:
        """The observations (len(rows), dim) of ``core``'s rows (``mapped.FeatureObservation``)."""
        return self.from_point_obs(core.obs[rows])

    def from_point_obs(self, point_obs: np.ndarray) -> np.ndarray:
        """float32 (B, dim) of point observations (B, 7n + 6)."""
        p = self.layout.split(np.asarray(point_obs, dtype=np.float64))
        plane_star, a_star, z_star, f_star, m_star = self._desired(p["xy_star"], p["z_star"])
        f, m = self._region(p["xy"], a_star, z_star)
        out = np.concatenate(
            [f, f_star, m, m_star, fit_plane(p["xy"], p["z"]), plane_star, p["visible"], p["prev_action"]], axis=-1
        )
        return np.clip(out, self.low, self.high).astype(np.float32)


class MomentServoEnv(PointServoEnv):
    r"""Servo a camera so that the image moments of the target's region reach their desired values.

    PointServo-v0's task, plant, tiers, noise, rewards and action (see its documentation); the target
    defaults to ViSP's 0.4 x 0.2 m rectangle (``object_points``: any planar polygon that is not
    isotropic, a square is not), and the observation is its region's moment features, raw moments and
    plane (the module's table, ``ibvs_gym.envs.moment_servo``). Success is the corners' pixel error
    within tolerance, as PointServo's: a rectangle turned by 180 deg has the same moments but not the
    same corners, so that start fails by design (the moments cannot see it).

    ## Observation Space
    `Box(float32)` of size 56 + n (see the module's table).

    ## Arguments
    PointServoEnv's (its table).

    ## Version History
    - v0: initial release.
    """

    def __init__(self, *args: Any, object_points: np.ndarray | None = None, **kwargs: Any) -> None:
        super().__init__(*args, object_points=RECTANGLE if object_points is None else object_points, **kwargs)

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        self.moments = MomentObservation(self._config)
        return self.moments.space()

    def _obs(self) -> Any:
        return self.moments.observe(self._core, slice(0, 1))[0]


class MomentServoVectorEnv(MappedVectorEnv):
    """MomentServo-v0 natively vectorized (PointServoVectorEnv with the moment observation of every row).

    ## Arguments
    PointServoVectorEnv's (its table).
    """

    _observation_attr = "moments"
    _make_observation = staticmethod(MomentObservation)

    def __init__(self, num_envs: int = 1, *args: Any, object_points: np.ndarray | None = None, **kwargs: Any) -> None:
        super().__init__(num_envs, *args, object_points=RECTANGLE if object_points is None else object_points, **kwargs)


__all__ = ["RECTANGLE", "MomentObservation", "MomentServoEnv", "MomentServoVectorEnv"]
