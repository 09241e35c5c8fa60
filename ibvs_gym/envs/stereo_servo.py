"""StereoServo-v0: PointServo's task seen by a rectified stereo pair (multi-camera IBVS).

The servo camera (the left one, PointServo's, whose twist is the action) carries a second camera
``baseline`` m along its x axis, with the same orientation and intrinsics. Each camera has its own
sensor (``envs.sensor.PointSensor``) with the tier's noise model: pixel noise, dropout, intrinsics
error drawn apart for each (the right sensor's noise stream is seeded from the left's, so episodes
stay reproducible and the two cameras' noise independent). The plant, task, tiers and action are
PointServo-v0's.

Observation: PointServo's (7 n + 6, the left camera's; its depth estimates are the tier's, biased
under ``noisy``) followed by the right camera's features (2 n), desired features (2 n) and visibility
flags (n): 12 n + 6 entries. A stereo policy (``policies.StereoIBVSPolicy``) takes the depths from the
disparity, Z = baseline / (x_l - x_r), instead of the depth estimates.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ibvs_gym._checks import as_float
from ibvs_gym.envs.core import ServoCore, TaskConfig
from ibvs_gym.envs.point_servo import PointServoEnv
from ibvs_gym.envs.sensor import PointSensor
from ibvs_gym.envs.vector import PointServoVectorEnv
from ibvs_gym.sim.kinematic import desired_features

#: the right sensor's noise stream: the left's seed XOR this (the golden-ratio constant of splitmix64)
_RIGHT_STREAM = np.uint64(0x9E3779B97F4A7C15)


def right_camera(baseline: float) -> np.ndarray:
    """T_l_r (4, 4): the right camera in the left one's frame, ``baseline`` m along x."""
    T = np.eye(4)
    T[0, 3] = baseline
    return T


class StereoSensor:
    """The left camera's PointSensor and the right one's, with the ServoCore sensor's interface; the
    right one's observation is kept in ``right_obs`` (B, 7 n + 6) (PointServo's layout)."""

    def __init__(self, left: PointSensor, right: PointSensor, baseline: float) -> None:
        self.left, self.right, self.baseline = left, right, float(baseline)
        self.right_obs = np.zeros((left.seed.shape[0], left.layout.dim), dtype=np.float32)

    @property
    def draws(self) -> int:
        return self.left.draws

    def __getattr__(self, name: str) -> Any:  # every other attribute is the left (servo) camera's
        return getattr(self.left, name)

    def reset_rows(self, rows: np.ndarray, u: np.ndarray, seeds: np.ndarray) -> None:
        self.left.reset_rows(rows, u, seeds)
        seeds_r = np.asarray(seeds, dtype=np.uint64) ^ _RIGHT_STREAM
        u_r = np.array([np.random.default_rng(int(s)).random(self.right.draws) for s in seeds_r]).reshape(
            len(seeds_r), -1
        )
        self.right.reset_rows(rows, u_r, seeds_r)

    def observe(
        self,
        rows: np.ndarray,
        points_c: np.ndarray,
        step: np.ndarray,
        prev_action: np.ndarray,
        obs: np.ndarray,
        measured: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.left.observe(rows, points_c, step, prev_action, obs, measured)
        right = np.array(points_c, dtype=np.float64)
        right[..., 0] -= self.baseline  # the same points in the right camera's frame
        self.right.observe(rows, right, step, prev_action, self.right_obs)


def stereo_core(config: TaskConfig, batch: int, baseline: float) -> ServoCore:
    """A ServoCore of B stereo rigs: its sensor a StereoSensor."""
    core = ServoCore(config, batch)
    c = config
    T_rd_o = np.linalg.inv(right_camera(baseline)) @ c.T_cd_o
    xy_r, z_r = desired_features(c.object_points, T_rd_o)
    right = PointSensor(batch, c.camera, c.noise, core.layout, c.xy_bound, c.z_max, c.camera.to_pixels(xy_r), z_r)
    core.sensor = StereoSensor(core.sensor, right, baseline)
    return core


class StereoObservation:
    """The stereo observation (B, 12 n + 6) of a core: the left's PointServo observation, then the right
    camera's xy (2 n), xy* (2 n) and visibility (n)."""

    def __init__(self, config: TaskConfig, baseline: float) -> None:
        self.layout = config.layout
        self.n = n = self.layout.n
        self.baseline = float(baseline)
        self.dim = self.layout.dim + 5 * n
        low, high = config.obs_bounds()
        lay = self.layout
        xy_lo, xy_hi = low[lay.slice("xy")], high[lay.slice("xy")]
        self.low = np.concatenate([low, xy_lo, xy_lo, np.zeros(n)]).astype(np.float32)
        self.high = np.concatenate([high, xy_hi, xy_hi, np.ones(n)]).astype(np.float32)

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, dtype=np.float32)

    def observe(self, core: ServoCore, rows: slice | np.ndarray = slice(None)) -> np.ndarray:
        """The observations (len(rows), dim) of ``core``'s rows (``mapped.FeatureObservation``)."""
        r = core.sensor.right_obs[rows]
        lay = self.layout
        return np.concatenate(
            [core.obs[rows], r[:, lay.slice("xy")], r[:, lay.slice("xy_star")], r[:, lay.slice("visible")]], axis=-1
        )

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The left camera's blocks (PointServo's names, xy as (..., n, 2)) and the right's (xy_r, xy_r_star
        (..., n, 2), visible_r), of observations (B, dim) or (dim,)."""
        if np.ndim(obs) == 1:
            return {k: v[0] for k, v in self.split(np.asarray(obs)[None]).items()}
        n, d = self.n, self.layout.dim
        out = self.layout.split(obs[..., :d])
        lead = obs.shape[:-1]
        out["xy_r"] = obs[..., d : d + 2 * n].reshape((*lead, n, 2))
        out["xy_r_star"] = obs[..., d + 2 * n : d + 4 * n].reshape((*lead, n, 2))
        out["visible_r"] = obs[..., d + 4 * n :]
        return out


class StereoServoEnv(PointServoEnv):
    r"""Servo a camera of a rectified stereo pair so that its points reach their desired positions.

    PointServo-v0 with a second camera ``baseline`` m along the servo camera's x axis (see the module
    docstring, ``ibvs_gym.envs.stereo_servo``): the observation adds the right camera's features,
    desired features and visibility (12 n + 6 entries), each camera with its own noise.

    ## Arguments
    PointServoEnv's (its table), and:

    | Parameter  | Type  | Default | Description |
    |------------|-------|---------|-------------|
    | `baseline` | float | `0.1`   | the stereo pair's baseline, m, in [0.001, 2] |

    ## Version History
    - v0: initial release.
    """

    def __init__(self, *args: Any, baseline: float = 0.1, **kwargs: Any) -> None:
        self.baseline = as_float(baseline, "baseline", low=1e-3, high=2.0, unit="m")
        super().__init__(*args, **kwargs)

    def _make_core(self) -> ServoCore:
        return stereo_core(self._config, 1, self.baseline)

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        self.stereo = StereoObservation(self._config, self.baseline)
        return self.stereo.space()

    def _obs(self) -> Any:
        return self.stereo.observe(self._core, slice(0, 1))[0].copy()


class StereoServoVectorEnv(PointServoVectorEnv):
    """StereoServo-v0 natively vectorized (PointServoVectorEnv with a StereoSensor and the stereo
    observation of every row).

    ## Arguments
    PointServoVectorEnv's (its table), and:

    | Parameter  | Type  | Default | Description |
    |------------|-------|---------|-------------|
    | `baseline` | float | `0.1`   | the stereo pair's baseline, m, in [0.001, 2] |
    """

    def __init__(self, num_envs: int = 1, *args: Any, baseline: float = 0.1, **kwargs: Any) -> None:
        self.baseline = as_float(baseline, "baseline", low=1e-3, high=2.0, unit="m")
        super().__init__(num_envs, *args, **kwargs)
        if self.autoreset_mode == AutoresetMode.SAME_STEP:  # its final_obs would need the right camera's too
            raise ValueError("autoreset_mode: StereoServo-v0's vector form takes NEXT_STEP or DISABLED")
        self.stereo = StereoObservation(self.config, self.baseline)
        self.single_observation_space = self.stereo.space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

    def _make_core(self) -> ServoCore:
        return stereo_core(self.config, self.num_envs, self.baseline)

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        _, infos = super().reset(seed=seed, options=options)
        return self.stereo.observe(self.core), infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        _, rewards, terminated, truncated, infos = super().step(actions)
        return self.stereo.observe(self.core), rewards, terminated, truncated, infos


__all__ = ["StereoObservation", "StereoSensor", "StereoServoEnv", "StereoServoVectorEnv", "right_camera"]
