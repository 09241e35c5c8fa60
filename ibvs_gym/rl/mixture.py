"""Training on a mixture of scenario tiers: several native vector envs side by side as one SB3 VecEnv.

The tier (and its noise) is a property of a vector env, so a mixture is built from one
``PointServoVectorEnv`` per tier, each with its share of the sub-envs; ``ConcatVecEnv`` splits the
actions and joins the results. Sub-env seeds run on across the parts, so every sub-env keeps its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv


class ConcatVecEnv(VecEnv):
    """VecEnvs with the same spaces, seen as one with the sum of their sub-envs."""

    def __init__(self, parts: Sequence[VecEnv]) -> None:
        if not parts:
            raise ValueError("parts must hold at least one VecEnv")
        first = parts[0]
        for p in parts[1:]:
            if p.observation_space != first.observation_space or p.action_space != first.action_space:
                raise ValueError("parts must share their observation and action spaces")
        self.parts = list(parts)
        self._bounds = np.cumsum([0] + [p.num_envs for p in self.parts])
        super().__init__(int(self._bounds[-1]), first.observation_space, first.action_space)

    def _slices(self) -> list[slice]:
        return [slice(a, b) for a, b in zip(self._bounds[:-1], self._bounds[1:], strict=True)]

    def reset(self) -> np.ndarray:
        for part, sl in zip(self.parts, self._slices(), strict=True):
            seeds = self._seeds[sl]
            if any(s is not None for s in seeds):
                part.seed(seeds[0])  # SB3 seeds sub-env i with seed + i; the parts continue the count
        self._reset_seeds()
        return np.concatenate([part.reset() for part in self.parts])

    def step_async(self, actions: np.ndarray) -> None:
        for part, sl in zip(self.parts, self._slices(), strict=True):
            part.step_async(actions[sl])

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        results = [part.step_wait() for part in self.parts]
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        return obs, rewards, dones, infos

    def close(self) -> None:
        for part in self.parts:
            part.close()

    def _part_of(self, indices: Any) -> list[tuple[VecEnv, int]]:
        idx = range(self.num_envs) if indices is None else ([indices] if isinstance(indices, int) else indices)
        out = []
        for i in idx:
            k = int(np.searchsorted(self._bounds, i, side="right") - 1)
            out.append((self.parts[k], i - int(self._bounds[k])))
        return out

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [part.get_attr(attr_name, j)[0] for part, j in self._part_of(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for part, j in self._part_of(indices):
            part.set_attr(attr_name, value, j)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return [part.env_method(method_name, *args, indices=j, **kwargs)[0] for part, j in self._part_of(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [part.env_is_wrapped(wrapper_class, j)[0] for part, j in self._part_of(indices)]
