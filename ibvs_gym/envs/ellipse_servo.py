"""EllipseServo-v0: PointServo's task observed through the images of circular markers, as ellipses.

Each target point carries a circle of ``radius`` m in the target plane; its image is an ellipse with
features (x_g, y_g, n20, n11, n02) (``features.ellipses``: the exact conic projection). The plant, the
task (success is the centres' pixel error), the tiers and the action are PointServo-v0's. The noise
reaches the ellipses through the centres: x_g, y_g are the true ellipse centres plus the sensor's
error on the circles' centre points (pixel noise, intrinsics error; a dropped point's held value),
while the shape moments (n20, n11, n02) are the true ones (a simplification, said here: an ellipse
fit's shape noise is not modelled). The target plane is
fitted to the centres' depth estimates.

Observation (float32): the k ellipses (5 k), the desired ones (5 k), the fitted plane and the desired
one (4 + 4), the visibility flags (k), the previous action (6): 11 k + 14 entries. A circle seen
edge-on or not in front of the camera has no ellipse: its shape holds its last value.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from ibvs_gym._checks import as_float
from ibvs_gym.envs.core import ServoCore, TaskConfig
from ibvs_gym.envs.mapped import block_slices, fit_plane
from ibvs_gym.envs.point_servo import PointServoEnv
from ibvs_gym.envs.vector import PointServoVectorEnv
from ibvs_gym.features.ellipses import circle_ellipse

ELLIPSE_BLOCKS = ("ellipses", "ellipses_star", "plane", "plane_star", "visible", "prev_action")


def _ellipses(T_c_o: np.ndarray, points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The ellipses (B, k, 5) of circles centred at the target points (k, 3), and which are defined."""
    B, k = T_c_o.shape[0], len(points)
    T = np.repeat(T_c_o[:, None], k, axis=1).copy()
    T[..., :3, 3] += np.einsum("bij,kj->bki", T_c_o[:, :3, :3], points)  # each circle's centre
    out, ok = np.zeros((B, k, 5)), np.zeros((B, k), dtype=bool)
    flat = T.reshape(-1, 4, 4)
    try:
        out = circle_ellipse(flat, radius).reshape(B, k, 5)
        ok[:] = True
    except ValueError:  # some circle has no ellipse: one at a time
        for i in range(flat.shape[0]):
            try:
                out.reshape(-1, 5)[i] = circle_ellipse(flat[i], radius)
                ok.reshape(-1)[i] = True
            except ValueError:
                pass
    return out, ok


class EllipseObservation:
    """EllipseServo's observation of a core (see the module docstring); keeps each row's held shapes."""

    def __init__(self, config: TaskConfig, radius: float, batch: int) -> None:
        self.layout = config.layout
        self.k = k = self.layout.n
        self.radius = float(radius)
        self.points = np.asarray(config.object_points, dtype=np.float64)
        self.slices, self.dim = block_slices(ELLIPSE_BLOCKS, (5 * k, 5 * k, 4, 4, k, 6))
        b, z_max = config.xy_bound, config.z_max
        d = 2.0 * z_max * np.sqrt(1.0 + 2.0 * b * b)
        e_lo, e_hi = np.tile([-b, -b, 0.0, -b * b, 0.0], k), np.tile([b, b, b * b, b * b, b * b], k)
        self.low = np.concatenate([e_lo, e_lo, [-1, -1, -1, -d] * 2, np.zeros(k), -np.ones(6)]).astype(np.float32)
        self.high = np.concatenate([e_hi, e_hi, [1, 1, 1, 0] * 2, np.ones(k), np.ones(6)]).astype(np.float32)
        self.star, _ = _ellipses(config.T_cd_o[None], self.points, self.radius)
        self.held = np.repeat(self.star, batch, axis=0)

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, dtype=np.float32)

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The blocks of observations (..., dim); the ellipses as (..., k, 5)."""
        out = {n: obs[..., s] for n, s in self.slices.items()}
        for n in ("ellipses", "ellipses_star"):
            out[n] = out[n].reshape((*obs.shape[:-1], self.k, 5))
        return out

    def update(self, core: ServoCore, rows: np.ndarray) -> None:
        """Bring the rows' shapes up to date (after a reset or a step of those rows)."""
        e, ok = _ellipses(core.T_c_o()[rows], self.points, self.radius)
        held = self.held[rows]
        held[ok] = e[ok]
        self.held[rows] = held

    def observe(self, core: ServoCore, rows: slice | np.ndarray = slice(None)) -> np.ndarray:
        """The observations (len(rows), dim) of ``core``'s rows (``mapped.FeatureObservation``)."""
        p = self.layout.split(np.asarray(core.obs[rows], dtype=np.float64))
        e = self.held[rows].copy()
        # the sensor's error on the circle's centre point (noise, intrinsics error, a held value) moved
        # onto the ellipse's centre (which is not the centre point's image under perspective)
        cam = core.cfg.camera
        e[..., :2] += p["xy"] - cam.normalize(core.true_pixels()[rows])
        B = e.shape[0]
        star = np.repeat(self.star, B, axis=0)
        star[..., :2] += p["xy_star"] - cam.normalize(core.uv_star)  # the believed intrinsics' error
        planes = [fit_plane(p["xy"], p["z"]), fit_plane(p["xy_star"], p["z_star"])]
        out = np.concatenate([e.reshape(B, -1), star.reshape(B, -1), *planes, p["visible"], p["prev_action"]], axis=-1)
        return np.clip(out, self.low, self.high).astype(np.float32)


class EllipseServoEnv(PointServoEnv):
    r"""Servo a camera so that the images of circular markers (at the target points) reach their
    desired ellipses (see the module docstring, ``ibvs_gym.envs.ellipse_servo``).

    ## Arguments
    PointServoEnv's (its table), and:

    | Parameter | Type  | Default | Description |
    |-----------|-------|---------|-------------|
    | `radius`  | float | `0.02`  | the circles' radius, m, in (0, 1] |

    ## Version History
    - v0: initial release.
    """

    def __init__(self, *args: Any, radius: float = 0.02, **kwargs: Any) -> None:
        self.radius = as_float(radius, "radius", low=0.0, high=1.0, low_open=True, unit="m")
        super().__init__(*args, **kwargs)

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        self.ellipses = EllipseObservation(self._config, self.radius, 1)
        return self.ellipses.space()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        _, info = super().reset(seed=seed, options=options)
        self.ellipses.held[:] = self.ellipses.star
        self.ellipses.update(self._core, np.zeros(1, dtype=np.int64))
        return self._obs(), info

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        _, reward, terminated, truncated, info = super().step(action)
        self.ellipses.update(self._core, np.zeros(1, dtype=np.int64))
        return self._obs(), reward, terminated, truncated, info

    def _obs(self) -> Any:
        return self.ellipses.observe(self._core, slice(0, 1))[0]


class EllipseServoVectorEnv(PointServoVectorEnv):
    """EllipseServo-v0 natively vectorized (NEXT_STEP or DISABLED autoreset).

    ## Arguments
    PointServoVectorEnv's (its table), and:

    | Parameter | Type  | Default | Description |
    |-----------|-------|---------|-------------|
    | `radius`  | float | `0.02`  | the circles' radius, m, in (0, 1] |
    """

    def __init__(self, num_envs: int = 1, *args: Any, radius: float = 0.02, **kwargs: Any) -> None:
        from gymnasium.vector import AutoresetMode

        self.radius = as_float(radius, "radius", low=0.0, high=1.0, low_open=True, unit="m")
        super().__init__(num_envs, *args, **kwargs)
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            raise ValueError("autoreset_mode: EllipseServo-v0's vector form takes NEXT_STEP or DISABLED")
        self.ellipses = EllipseObservation(self.config, self.radius, self.num_envs)
        self.single_observation_space = self.ellipses.space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

    def _reset_rows(self, rows: np.ndarray, options: dict[str, Any] | None = None) -> None:
        super()._reset_rows(rows, options)
        self.ellipses.held[rows] = self.ellipses.star
        self.ellipses.update(self.core, rows)

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        _, infos = super().reset(seed=seed, options=options)
        return self.ellipses.observe(self.core), infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        _, rewards, terminated, truncated, infos = super().step(actions)
        self.ellipses.update(self.core, self._all)  # a row reset inside is at its start pose: the same
        return self.ellipses.observe(self.core), rewards, terminated, truncated, infos


__all__ = ["EllipseObservation", "EllipseServoEnv", "EllipseServoVectorEnv"]
