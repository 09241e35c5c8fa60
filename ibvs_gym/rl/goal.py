"""SAC with hindsight experience replay (HER) on PointServoGoal-v0, natively batched.

``GoalVecEnv`` turns the batched PointServo env (one tier or a mixture) into PointServoGoal-v0's form:
Dict observations ``{observation, achieved_goal, desired_goal}`` (the flat observation, its features s,
its desired features s*) and the sparse reward of ``PointServoGoalEnv.compute_reward`` (0 when every
point of the achieved goal is within the tolerance of the desired one, in pixels, else -1), computed on
each step's observation (a finished row's on its terminal observation). Its ``env_method("compute_reward",
...)`` is what SB3's ``HerReplayBuffer`` calls to reward the relabelled goals. ``GoalErrorExtractor`` is
FeatureErrorExtractor on the flat observation with its s* block replaced by ``desired_goal``, so a relabelled
goal reaches the network as the goal (and the error-gain actor's action is zero where the achieved goal
is the desired one). ``GoalPredictor`` gives such a policy the benchmark's flat observations (the goal is
then the observation's own s*). ``tests/test_her.py`` checks the wrapper against PointServoGoalEnv stepped
with the same actions.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from ibvs_gym.envs.layout import ObservationLayout
from ibvs_gym.rl.features import FeatureErrorExtractor

GOAL_ENV = "ibvs_gym/PointServoGoal-v0"


def goal_spaces(box: spaces.Box) -> spaces.Dict:
    """PointServoGoal-v0's Dict observation space for PointServo's flat ``box`` (one observation)."""
    layout = ObservationLayout.from_dim(int(np.prod(box.shape)), "observation_space")
    s, s_star = layout.slice("xy"), layout.slice("xy_star")
    return spaces.Dict(
        {
            "observation": box,
            "achieved_goal": spaces.Box(box.low[s], box.high[s], dtype=np.float32),
            "desired_goal": spaces.Box(box.low[s_star], box.high[s_star], dtype=np.float32),
        }
    )


def as_goals(obs: np.ndarray, layout: ObservationLayout) -> dict[str, np.ndarray]:
    """The Dict observation of flat observations ``obs`` (..., dim)."""
    obs = np.asarray(obs, dtype=np.float32)
    return {
        "observation": obs,
        "achieved_goal": obs[..., layout.slice("xy")].copy(),
        "desired_goal": obs[..., layout.slice("xy_star")].copy(),
    }


class GoalVecEnv(VecEnvWrapper):
    """PointServoGoal-v0 on a batched PointServo VecEnv (see the module docstring).

    Args:
        venv: the SB3 VecEnv of PointServo's flat observations.
        fx, fy: the camera's focal lengths, px (the goal distances' conversion to pixels).
        tolerance_px: the success tolerance, px.
    """

    def __init__(self, venv: VecEnv, fx: float, fy: float, tolerance_px: float) -> None:
        box = venv.observation_space
        assert isinstance(box, spaces.Box)
        self.layout = ObservationLayout.from_dim(int(np.prod(box.shape)), "observation_space")
        super().__init__(venv, observation_space=goal_spaces(box))
        self.fx, self.fy, self.tolerance_px = float(fx), float(fy), float(tolerance_px)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None) -> np.ndarray:
        """PointServoGoalEnv.compute_reward on batches: 0 within the tolerance, else -1."""
        a, d = np.asarray(achieved_goal, dtype=np.float64), np.asarray(desired_goal, dtype=np.float64)
        with np.errstate(over="ignore"):
            diff = (a - d).reshape((*a.shape[:-1], -1, 2)) * (self.fx, self.fy)
            far = np.hypot(diff[..., 0], diff[..., 1]).max(axis=-1) >= self.tolerance_px
        return np.where(far, -1.0, 0.0)

    def reset(self) -> dict[str, np.ndarray]:
        return as_goals(self.venv.reset(), self.layout)

    def step_wait(self) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, _, dones, infos = self.venv.step_wait()
        last = np.asarray(obs, dtype=np.float32).copy()
        for i in np.flatnonzero(dones):
            terminal = infos[i].get("terminal_observation")
            if terminal is not None:
                last[i] = terminal
                infos[i]["terminal_observation"] = as_goals(terminal, self.layout)
        goals = as_goals(last, self.layout)
        rewards = self.compute_reward(goals["achieved_goal"], goals["desired_goal"]).astype(np.float32)
        return as_goals(obs, self.layout), rewards, dones, infos

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        if method_name == "compute_reward":  # what HerReplayBuffer calls, once for all rows
            n = 1 if indices is None or np.isscalar(indices) else len(list(indices))
            return [self.compute_reward(*args, **kwargs)] * n
        return self.venv.env_method(method_name, *args, indices=indices, **kwargs)


class GoalErrorExtractor(FeatureErrorExtractor):
    """FeatureErrorExtractor on PointServoGoal-v0's Dict observations: the flat observation with its s* block
    replaced by ``desired_goal`` (a relabelled goal is the goal the features' error is taken to).

    Args:
        observation_space: PointServoGoal-v0's Dict space.
        error_scale: as FeatureErrorExtractor's.
    """

    def __init__(self, observation_space: gym.spaces.Dict, error_scale: float = 800.0) -> None:
        if not isinstance(observation_space, spaces.Dict) or "observation" not in observation_space.spaces:
            raise ValueError(f"observation_space must be PointServoGoal-v0's Dict space, got {observation_space}")
        box = observation_space.spaces["observation"]
        super().__init__(box, error_scale=error_scale)
        self._observation_space = observation_space  # SB3's preprocessing reads the Dict space

    def forward(self, observations: Any) -> torch.Tensor:
        flat = observations["observation"].clone()
        flat[:, self._s_star] = observations["desired_goal"]
        return super().forward(flat)


class GoalPredictor:
    """A policy trained on PointServoGoal-v0 acting on PointServo's flat observations (its goal: their s*)."""

    stateless = True

    def __init__(self, model: Any) -> None:
        self.model = model
        space = getattr(model, "observation_space", None)
        box = space.spaces["observation"] if isinstance(space, spaces.Dict) else None
        if box is None:
            raise ValueError("model: a policy of PointServoGoal-v0's Dict observations")
        self.layout = ObservationLayout.from_dim(int(np.prod(box.shape)), "observation_space")

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        action, _ = self.model.predict(as_goals(observation, self.layout), deterministic=deterministic)
        return action, state


__all__ = ["GOAL_ENV", "GoalErrorExtractor", "GoalPredictor", "GoalVecEnv", "as_goals", "goal_spaces"]
