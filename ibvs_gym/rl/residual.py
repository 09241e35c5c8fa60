"""Residual PPO: the agent's action is added to an analytic law's.

The applied action is clip(a_base + residual_scale * a_agent, -1, 1), where a_base is what a registered
point baseline (``ibvs_gym.baselines``; by default ``BASE`` = "IBVS current" at its registry gain, a config
can name another and its gain, e.g. the best tuned law of the tier it trains on) outputs for the same
observation, with the twist limits and dt of the env it acts in: the agent starts from a working
controller and learns corrections. A stateful base (the tracking laws' estimates, the second-order law's
velocity) restarts its rows where an episode starts, as at evaluation. ``ResidualVecEnv`` applies it during
training; ``ResidualPolicy`` applies it at evaluation, with the same function.

References:
    Johannink et al., "Residual reinforcement learning for robot control", ICRA 2019;
    Silver et al., "Residual policy learning", arXiv:1812.06298, 2018.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from ibvs_gym import baselines
from ibvs_gym._checks import as_array, as_float
from ibvs_gym.envs.vector import PointServoVectorEnv


def residual_action(base: np.ndarray, agent: np.ndarray, scale: float) -> np.ndarray:
    """clip(base + scale * agent, -1, 1) in float32 (base and agent: finite actions of one shape (..., k), k = 6
    for the point envs, 7 for ImpedanceServo's twist and push)."""
    b, a = as_array(base, "base"), as_array(agent, "agent")
    for name, x in (("base", b), ("agent", a)):
        if x.shape[-1:] not in ((6,), (7,)) or not np.isfinite(x).all():
            raise ValueError(f"{name} must be finite actions of shape (..., 6) or (..., 7), got shape {x.shape}")
    if a.shape[-1] != b.shape[-1]:
        raise ValueError(f"agent: actions of the base's size {b.shape[-1]}, got shape {a.shape}")
    scale = as_float(scale, "scale", low=0.0, high=1e3)
    return np.clip(b + scale * np.clip(a, -1, 1), -1.0, 1.0).astype(np.float32)


#: The registered baseline under the residual unless a config names another.
BASE = "IBVS current"
#: ImpedanceServo-v0's base: the vision-impedance law (``policies.impedance``) at the parameters tuned on its noisy
#: tier (``contact_evaluation.tuned_law``), on every tier the residual trains or runs on. One law for all the rows
#: of a mixture, so the one whose parameters carry over: the nominal tier's (its visual gain 16) solves none of the
#: noisy tier's tuning episodes (tuned_impedance.json's grid), the noisy tier's solves all four tiers' validation
#: episodes (measured; the first residual runs, on the nominal tier's law, never succeeded on the noisy tier).
CONTACT_BASE = "vision-impedance (tuned on noisy)"
CONTACT_BASE_TIER = "noisy"


def base_policy(env_kwargs: dict[str, Any] | None = None, base: str = BASE, gain: float | None = None) -> Any:
    """The point baseline ``base``'s policy (at ``gain``, or its registry gain) under the residual, built from
    the env that ``env_kwargs`` make (its spaces, twist limits and dt, with the env's own defaults for what
    ``env_kwargs`` leave out).

    Raises:
        ValueError: if ``base`` is not a registered baseline of PointServo-v0 (or ``CONTACT_BASE``), or ``gain`` is
            not finite and > 0.
    """
    if base == CONTACT_BASE:
        from ibvs_gym import contact_evaluation

        return contact_evaluation.tuned_law(contact_evaluation.env_limits(env_kwargs), CONTACT_BASE_TIER)
    entry = baselines.get_point(base, "base")
    if gain is not None:
        gain = as_float(gain, "gain", low=0.0, high=1e3, low_open=True)
    return entry.policy(PointServoVectorEnv(1, **(env_kwargs or {})), gain)


class ResidualVecEnv(VecEnvWrapper):
    """A VecEnv whose actions are residuals on top of a baseline (see the module docstring); the base is told
    which rows start an episode (SB3's ``episode_start``: every row after ``reset``, then the done ones)."""

    def __init__(
        self,
        venv: VecEnv,
        scale: float,
        env_kwargs: dict[str, Any] | None = None,
        base: str = BASE,
        gain: float | None = None,
    ) -> None:
        super().__init__(venv)
        self.scale = float(scale)
        self.base = base_policy(env_kwargs, base, gain)
        self._obs: np.ndarray | None = None
        self._starts = np.ones(self.num_envs, dtype=bool)

    def reset(self) -> np.ndarray:
        self._obs = self.venv.reset()
        self._starts = np.ones(self.num_envs, dtype=bool)
        return self._obs

    def step_async(self, actions: np.ndarray) -> None:
        assert self._obs is not None, "reset() first"
        base, _ = self.base.predict(self._obs, episode_start=self._starts)
        self.venv.step_async(residual_action(base, actions, self.scale))

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs, self._starts = obs, np.asarray(dones, dtype=bool).copy()
        return obs, rewards, dones, infos


class ResidualPolicy:
    """An SB3 predictor for a trained residual model: its base law plus the scaled residual."""

    def __init__(
        self,
        model: Any,
        scale: float,
        env_kwargs: dict[str, Any] | None = None,
        base: str = BASE,
        gain: float | None = None,
    ) -> None:
        self.model = model
        self.scale = float(scale)
        self.base = base_policy(env_kwargs, base, gain)

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        base, _ = self.base.predict(observation, episode_start=episode_start)
        delta, _ = self.model.predict(observation, episode_start=episode_start, deterministic=deterministic)
        return residual_action(base, delta, self.scale), state

    @property
    def stateless(self) -> bool:
        """Whether neither the model (a frame-stacking one keeps its rows' frames) nor the base law (the
        tracking laws keep estimates) keeps state per row."""
        return bool(getattr(self.model, "stateless", True)) and bool(getattr(self.base, "stateless", True))
