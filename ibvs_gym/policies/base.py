"""The shared bases of the analytic policies, and the env accessors every policy reads its env through."""

from __future__ import annotations

from typing import Any

import numpy as np

from ibvs_gym._checks import MIN_TWIST_LIMIT, as_array, as_float
from ibvs_gym.camera import MIN_DEPTH
from ibvs_gym.envs.layout import ObservationLayout

#: Depth estimates are floored here before they reach the interaction matrix (a clipped estimate of
#: 0 m would otherwise be rejected as a point at the camera centre).
DEPTH_FLOOR = 1e-3


def eye_to_hand_of(cfg: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(object_points, T_o_e) of an eye-to-hand env's ``TaskConfig``, None for an eye-in-hand one."""
    T_o_e = getattr(cfg, "T_o_e", None)
    return None if T_o_e is None else (cfg.object_points, T_o_e)


def accel_limits_of(cfg: Any) -> dict[str, float | None]:
    """The acceleration limits of an env's ``TaskConfig``, as SecondOrderIBVS's keyword arguments."""
    return {"max_linear_accel": cfg.max_linear_accel, "max_angular_accel": cfg.max_angular_accel}


def env_config(env: Any) -> Any:
    """The task configuration (``TaskConfig``: twist limits, dt, target, camera) of an ibvs_gym env:
    a single env (wrapped or not), a native vector env, or a gymnasium ``SyncVectorEnv`` /
    ``AsyncVectorEnv`` of them (whose sub-envs must share their limits and dt).

    Raises:
        TypeError: if ``env`` is not an ibvs_gym env.
        ValueError: if the sub-envs of a vector env differ in limits or dt.
    """
    cfg = getattr(getattr(env, "unwrapped", env), "config", None)
    if cfg is None and hasattr(env, "get_attr"):  # gymnasium's vector envs reach their sub-envs so
        cfgs = env.get_attr("config")
        keys = {(c.max_linear, c.max_angular, c.dt) for c in cfgs}
        if len(keys) != 1:
            raise ValueError(f"env: the sub-envs differ in (max_linear, max_angular, dt): {sorted(keys)}")
        cfg = cfgs[0]
    if cfg is None or not hasattr(cfg, "max_linear"):
        raise TypeError(
            f"env must be an ibvs_gym env (single, vector or a gymnasium vector env of them), got {type(env).__name__}"
        )
    return cfg


def env_spaces(env: Any) -> tuple[Any, Any]:
    """(observation space, action space) of a single env, or a vector env's single-env spaces."""
    if hasattr(env, "single_observation_space"):
        return env.single_observation_space, env.single_action_space
    return env.observation_space, env.action_space


class _AnalyticPolicy:
    """Shared predict(): observation -> controller twist -> action in [-1, 1]^6."""

    #: Whether predict() may be called on any subset of rows (no memory per row); the evaluation then
    #: skips the rows whose episode has ended (``evaluate_batch(live_only=...)``).
    stateless = True

    def __init__(self, observation_space: Any, action_space: Any, max_linear: float, max_angular: float) -> None:
        if getattr(action_space, "shape", None) != (6,):
            raise ValueError(f"action_space must have shape (6,), got {getattr(action_space, 'shape', None)}")
        # at least MIN_TWIST_LIMIT: a policy divides its twist by the limits, which a subnormal one overflows
        max_linear = as_float(max_linear, "max_linear", low=MIN_TWIST_LIMIT, high=1e3, unit="m/s")
        max_angular = as_float(max_angular, "max_angular", low=MIN_TWIST_LIMIT, high=1e3, unit="rad/s")
        self.observation_space = observation_space
        self.action_space = action_space
        self.layout = ObservationLayout.from_space(observation_space)
        self.limits = np.r_[np.full(3, max_linear), np.full(3, max_angular)]
        #: the env's control period, s, for the laws that keep time (IBVS's continuous start, the stateful
        #: laws); None for a law that does not (its clock is not advanced)
        self.dt: float | None = None
        self._t: np.ndarray | None = None
        self._starts: np.ndarray | None = None  # predict()'s episode_start and observations, for _twist
        self._batch = np.zeros((0, self.layout.dim))

    @classmethod
    def _limits_of(cls, env: Any) -> tuple[float, float, float]:
        cfg = env_config(env)
        return cfg.max_linear, cfg.max_angular, cfg.dt

    def inputs(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What the controller is given of (B, 7n + 6) observations: xy (B, n, 2), Z (B, n), xy* (B, n, 2)
        and Z* (B, n), float64, depths floored at DEPTH_FLOOR."""
        blocks = self.layout.split(observation)
        z = np.maximum(blocks["z"], DEPTH_FLOOR)
        z_star = np.maximum(blocks["z_star"], DEPTH_FLOOR)
        return blocks["xy"], z, blocks["xy_star"], z_star

    def _twist(
        self, xy: np.ndarray, z: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        """The controller's twist (B, 6) from the observation's inputs (depths floored at MIN_DEPTH); the
        policies whose law takes other inputs override it."""
        return self.controller.control(xy, np.maximum(z, MIN_DEPTH), xy_star, z_star)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions (B, 6) (or (6,) for one observation) for observations (B, 7n + 6) or (7n + 6,).

        ``episode_start`` (B,) restarts the time of the continuous start for those rows (SB3 passes it
        in ``evaluate_policy``); ``state`` is returned unchanged; the policy is deterministic.
        """
        if isinstance(observation, dict):
            if "observation" not in observation:
                raise ValueError("observation: a dict observation must hold the key 'observation' (the Goal env's)")
            observation = observation["observation"]
        obs = observation
        obs = as_array(obs, "observation")
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.layout.dim:
            raise ValueError(
                f"observation must have shape ({self.layout.dim},) or (B, {self.layout.dim}), got {obs.shape}"
            )
        if not np.isfinite(batch).all():
            raise ValueError("observation must be finite")
        b = batch.shape[0]
        if self._t is None or self._t.shape[0] != b:
            self._t = np.zeros(b)
        if episode_start is not None:
            starts = as_array(episode_start, "episode_start")
            if starts.size != b:
                raise ValueError(f"episode_start must have {b} entries, got shape {starts.shape}")
            self._t[starts.reshape(b) != 0] = 0.0
        self._starts = None if episode_start is None else np.asarray(episode_start).reshape(b) != 0
        self._batch = batch
        twist = self._twist(*self.inputs(batch), self._t)
        if self.dt is not None:
            self._t += self.dt
        action = twist / self.limits
        peak = np.abs(action).max(axis=1, keepdims=True)
        action = action / np.maximum(peak, 1.0)
        action = action.astype(np.float32)
        return (action[0] if single else action), state

    def reset(self) -> None:
        """Restart the continuous-start clocks of every row."""
        self._t = None


class _StatefulPolicy(_AnalyticPolicy):
    """A policy whose controller keeps memory per row (``controller.reset(mask)``): a batch of a new size
    starts every row afresh, SB3's ``episode_start`` (as ``evaluate_policy`` passes it) restarts its rows,
    and the rows must keep their places from one call to the next (``stateless = False``). The twist
    applied over the last period is the observation's previous action (clipped, as the plant applied
    it; zero at an episode's start)."""

    stateless = False

    def __init__(
        self, observation_space: Any, action_space: Any, max_linear: float, max_angular: float, dt: float
    ) -> None:
        super().__init__(observation_space, action_space, max_linear, max_angular)
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self._rows = -1  # the batch size the controller's memory is for

    def reset(self) -> None:
        """Forget every row's memory (and the clocks)."""
        super().reset()
        self.controller.reset()
        self._rows = -1

    def _begin(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Restart the controller's rows as this call asks; (the applied twists (B, 6), the observation's blocks)."""
        b = self._batch.shape[0]
        if b != self._rows:
            self.controller.reset()
            self._rows = b
        elif self._starts is not None and self._starts.any():
            self.controller.reset(self._starts)
        blocks = self.layout.split(self._batch)
        applied = blocks["prev_action"] * self.limits
        if self._starts is not None:
            applied[self._starts] = 0.0
        return applied, blocks

    def _twist(
        self, xy: np.ndarray, z: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        """The controller's twist from the features, current depths and the applied twist (the laws that
        take more, the observed-depth one, override it)."""
        applied, _ = self._begin()
        return self.controller.control(xy, np.maximum(z, MIN_DEPTH), xy_star, applied=applied)
