"""A policy that sees the last few observations: frame stacking at evaluation, as SB3's VecFrameStack does
in training.

Training wraps the vector env in ``stable_baselines3.common.vec_env.VecFrameStack`` (``ppo.frames`` of a
config): each row's observation is its last ``frames`` observations side by side, oldest first, with zeros
for the frames before its episode's first. ``FrameStackPolicy`` gives a trained network the same input
from the plain observations that the benchmark's evaluation hands it, keeping each row's frames from one
call to the next and starting a row over where ``episode_start`` says so. It is stateful: the evaluation
steps every row in place (``stateless`` is False). ``tests/test_frames.py`` checks it against
VecFrameStack on the same episodes.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class FrameStackPolicy:
    """An SB3 predictor for a network trained on ``frames`` stacked observations (see the module docstring).

    Args:
        model: the network (or any predictor) that takes the stacked observation.
        frames: how many observations it stacks (``model``'s extractor's ``frames``).
    """

    #: it keeps each row's last frames: the evaluation must step every row in its place
    stateless = False

    def __init__(self, model: Any, frames: int) -> None:
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 2:
            raise ValueError(f"frames must be an integer >= 2 (one frame needs no stack), got {frames!r}")
        self.model = model
        self.frames = frames
        self._stack: np.ndarray | None = None  # (B, frames, obs_dim), the latest frame last

    def stacked(self, observation: np.ndarray, episode_start: Any = None) -> np.ndarray:
        """The stacked observations (B, frames * obs_dim) after taking in ``observation`` (B, obs_dim): rows
        with ``episode_start`` (or all, on the first call or a change of batch size) start from zeros."""
        obs, start = batch_and_starts(observation, episode_start)
        if self._stack is None or self._stack.shape[0] != len(obs) or self._stack.shape[2] != obs.shape[1]:
            self._stack = np.zeros((len(obs), self.frames, obs.shape[1]), dtype=np.float32)
            start = np.ones(len(obs), dtype=bool)
        self._stack[:, :-1] = self._stack[:, 1:].copy()
        self._stack[start] = 0.0
        self._stack[:, -1] = obs
        return self._stack.reshape(len(obs), -1).copy()

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        action, _ = self.model.predict(self.stacked(observation, episode_start), deterministic=deterministic)
        return action, state


def batch_and_starts(observation: Any, episode_start: Any) -> tuple[np.ndarray, np.ndarray]:
    """A stateful predictor's inputs checked: the batch (B, obs_dim) float32 and its episode starts (B,) bool
    (none given: none start)."""
    obs = np.asarray(observation, dtype=np.float32)
    if obs.ndim != 2:
        raise ValueError(f"observation must be a batch (B, obs_dim), got shape {obs.shape}")
    start = np.zeros(len(obs), dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool)
    if start.shape != (len(obs),):
        raise ValueError(f"episode_start must have one flag per row ({len(obs)}), got shape {start.shape}")
    return obs, start


def with_frames(model: Any, frames: int) -> Any:
    """``model`` itself for one frame, else ``FrameStackPolicy(model, frames)``: what the evaluation calls."""
    return model if frames == 1 else FrameStackPolicy(model, frames)
