"""The native vector env as a stable-baselines3 ``VecEnv`` (needs the ``rl`` extra: stable-baselines3)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv as SB3VecEnv

from ibvs_gym.envs.impedance_servo import ImpedanceServoVectorEnv  # its module imports MuJoCo when an env is built
from ibvs_gym.envs.vector import PointServoVectorEnv


class SB3VecEnvAdapter(SB3VecEnv):
    """A native vector env (PointServoVectorEnv or ImpedanceServoVectorEnv) seen as a stable-baselines3
    ``VecEnv``, so PPO trains on it directly.

    It runs the native env in SAME_STEP autoreset mode and converts each step to SB3's conventions:
    ``dones = terminated | truncated``, and for each finished sub-env ``infos[i]`` holds
    ``terminal_observation``, ``TimeLimit.truncated`` and the final ``is_success`` (what SB3's
    callbacks and ``evaluate_policy`` read). Seeds set by ``seed()`` apply at the next ``reset()``.

    Args:
        venv: a PointServoVectorEnv (or subclass) or an ImpedanceServoVectorEnv; it is switched to SAME_STEP.
    """

    def __init__(self, venv: PointServoVectorEnv | ImpedanceServoVectorEnv) -> None:
        if not isinstance(venv, PointServoVectorEnv | ImpedanceServoVectorEnv):
            raise ValueError(
                f"venv must be a PointServoVectorEnv or an ImpedanceServoVectorEnv, got {type(venv).__name__}"
            )
        venv.autoreset_mode = AutoresetMode.SAME_STEP
        venv.metadata = {**venv.metadata, "autoreset_mode": AutoresetMode.SAME_STEP}
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else self._seeds
        options = self._options[0] if self._options and self._options[0] else None
        obs, _ = self.venv.reset(seed=seeds, options=options)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        assert self._actions is not None, "step_async() first"
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        dones = terminated | truncated
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            fin = infos["final_info"]
            for i in np.flatnonzero(dones):
                out[i] = {
                    "terminal_observation": infos["final_obs"][i],
                    "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                    "is_success": bool(fin["is_success"][i]),
                    "pixel_error": float(fin["pixel_error"][i]),
                    "failure_reason": fin["failure_reason"][i],
                }
        return obs, rewards.astype(np.float32), dones, out

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.venv, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int | np.integer):
            return [int(indices)]
        return list(indices)
