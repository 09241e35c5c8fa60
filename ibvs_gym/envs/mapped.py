"""What the feature envs share: an observation computed from PointServo's, in blocks of a flat vector.

A feature env is PointServo's task (plant, sensor, task, tiers, noise, action) seen through other
features. Its observation object is a ``FeatureObservation``: ``dim``, ``space()``, ``split(obs)`` (the
blocks by name, what the baseline policies read) and ``observe(core, rows)`` (the observations of a
``ServoCore``'s rows), the one way every feature env makes its observations (lines, ellipses, moments,
stereo; the photometric env's images are ``photometric_servo.PlaneImages``). ``block_slices`` lays out
the blocks, ``fit_plane`` gives the target plane the interaction matrices need from the points' depth
estimates, and ``MappedVectorEnv`` is the native vector env of an observation computed from PointServo's
flat one alone (``from_point_obs``: lines, moments), which also maps SAME_STEP's final observations.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from ibvs_gym.envs.core import ServoCore, TaskConfig
from ibvs_gym.envs.vector import PointServoVectorEnv


@runtime_checkable
class FeatureObservation(Protocol):
    """A feature env's observation: of size ``dim``, in ``space()``, split into named blocks by ``split``."""

    dim: int

    def space(self) -> spaces.Box:
        """The single observation space."""

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The named blocks of observations (..., dim)."""

    def observe(self, core: ServoCore, rows: slice | np.ndarray = slice(None)) -> np.ndarray:
        """float32 observations (len(rows), dim) of the core's rows."""


def block_slices(names: tuple[str, ...], sizes: tuple[int, ...]) -> tuple[dict[str, slice], int]:
    """The slices of consecutive blocks of the given sizes in a flat observation, and its size (the
    feature envs' observation layouts)."""
    starts = np.cumsum((0, *sizes[:-1]))
    return {k: slice(int(a), int(a) + s) for k, a, s in zip(names, starts, sizes, strict=True)}, int(sum(sizes))


def fit_plane(xy: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(A, B, C, D) (B, 4) of the least-squares planes through the points z (x, y, 1) (B, n), with the unit
    normal pointing away from the camera (D < 0 for a plane in front of it)."""
    P = np.concatenate([xy, np.ones_like(xy[..., :1])], axis=-1) * z[..., None]
    c = P.mean(axis=-2)
    _, _, vt = np.linalg.svd(P - c[..., None, :])
    n = vt[..., -1, :]
    n = np.where((n * c).sum(axis=-1, keepdims=True) < 0, -n, n)
    return np.concatenate([n, -(n * c).sum(axis=-1, keepdims=True)], axis=-1)


class MappedVectorEnv(PointServoVectorEnv):
    """PointServoVectorEnv whose observations (and SAME_STEP's final observations) are PointServo's
    mapped by an observation object (``_make_observation(config)``: a ``FeatureObservation`` with
    ``from_point_obs`` on (B, 7n + 6) observations), kept in the attribute ``_observation_attr`` (what the
    baseline policies read)."""

    _observation_attr = ""

    def __init__(self, num_envs: int = 1, *args: Any, **kwargs: Any) -> None:
        super().__init__(num_envs, *args, **kwargs)
        self._map = self._make_observation(self.config)
        setattr(self, self._observation_attr, self._map)
        self.single_observation_space = self._map.space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

    @staticmethod
    def _make_observation(config: TaskConfig) -> Any:
        raise NotImplementedError

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, infos = super().reset(seed=seed, options=options)
        return self._map.from_point_obs(obs), infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, rewards, terminated, truncated, infos = super().step(actions)
        if "final_obs" in infos:
            final = infos["final_obs"]
            for i in np.flatnonzero(infos["_final_obs"]):
                final[i] = self._map.from_point_obs(final[i][None])[0]
        return self._map.from_point_obs(obs), rewards, terminated, truncated, infos


__all__ = ["FeatureObservation", "MappedVectorEnv", "block_slices", "fit_plane"]
