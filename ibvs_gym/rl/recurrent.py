"""Recurrent PPO (sb3-contrib's RecurrentPPO, an LSTM before the actor's and the critic's MLPs) at evaluation.

A config whose ``ppo.lstm_hidden_size`` is above 0 trains sb3-contrib's ``RecurrentPPO`` with its
``RecurrentActorCriticPolicy`` on FeatureErrorExtractor's features (``ibvs_gym.rl.train``): memory over the
whole episode instead of the last few frames. ``RecurrentPredictor`` gives the trained network the call the
benchmark's evaluation makes (one batch of observations a step, ``episode_start`` on the first): it keeps
each row's LSTM state from one call to the next and starts a row over where ``episode_start`` says so, as
RecurrentPPO does in training. It is stateful: the evaluation steps every row in place (``stateless`` is
False). ``tests/test_recurrent.py`` checks it against the network stepped by hand over whole episodes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ibvs_gym.rl.frames import batch_and_starts


class RecurrentPredictor:
    """An SB3 predictor for a recurrent network (see the module docstring).

    Args:
        model: a ``RecurrentActorCriticPolicy`` or a ``RecurrentPPO`` (anything whose ``predict`` takes and
            returns the LSTM state).
    """

    #: it keeps each row's LSTM state: the evaluation must step every row in its place
    stateless = False

    def __init__(self, model: Any) -> None:
        self.model = model
        self._state: Any = None
        self._rows = -1

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        obs, start = batch_and_starts(observation, episode_start)
        if self._state is None or self._rows != len(obs):  # a new batch: every row starts from zeros
            self._state, self._rows = None, len(obs)
            start = np.ones(len(obs), dtype=bool)
        action, self._state = self.model.predict(
            obs, state=self._state, episode_start=start, deterministic=deterministic
        )
        return action, state
