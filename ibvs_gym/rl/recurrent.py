"""Recurrent PPO (sb3-contrib's RecurrentPPO, an LSTM before the actor's and the critic's MLPs) at evaluation.

A config whose ``ppo.lstm_hidden_size`` is above 0 trains sb3-contrib's ``RecurrentPPO`` with its
``RecurrentActorCriticPolicy`` on FeatureErrorExtractor's features (``ibvs_gym.rl.train``): memory over the
whole episode instead of the last few frames. ``RecurrentPredictor`` gives the trained network the call the
benchmark's evaluation makes (one batch of observations a step, ``episode_start`` on the first): it keeps
each row's LSTM state from one call to the next and starts a row over where ``episode_start`` says so, as
RecurrentPPO does in training. It is stateful: the evaluation steps every row in place (``stateless`` is
False). ``tests/test_recurrent.py`` checks it against the network stepped by hand over whole episodes.

``ErrorGainRecurrentPolicy`` is ErrorGainPolicy's mean with an LSTM's memory (``ppo.policy: error_gain``).
A config with both an LSTM and an imitation section clones the law into the recurrent network
(``ibvs_gym.rl.imitation.fit_sequences``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.type_aliases import Schedule

from ibvs_gym.rl.features import _PairedExtractor, gain_heads, near_goal_log_std, paired_extractor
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


class ErrorGainRecurrentPolicy(RecurrentActorCriticPolicy):
    """ErrorGainPolicy's precision near the goal with an LSTM's memory (``ppo.policy: error_gain`` with an LSTM).

    The MLPs after the LSTMs see z = [features, LSTM output], the features (FeatureErrorExtractor's, their error
    blocks first) passed round the LSTM, so that the actor's MLP f can be run again on z0, z with the error
    zeroed and the LSTM output kept. The mean action is

        A (f(z) - f(z0)) + B f(z0)

    the first term ErrorGainPolicy's (it vanishes at e = 0 whatever the network's error elsewhere, A's bias
    cancels), the second what the memory asks for at e = 0: a tracking law's -L^+ d^, its estimate of the
    target's own motion, which no function of the current error gives. B starts near zero (as the action
    head, orthogonal with gain 0.01), so the untrained network acts as ErrorGainPolicy's. The exploration
    noise shrinks near the goal as ErrorGainPolicy's; the critic's MLP sees its own LSTM's output beside the
    features. Needs FeatureErrorExtractor and separate actor and critic LSTMs (RecurrentPPO's default).
    """

    def _process_sequence(  # type: ignore[override]
        self, features: torch.Tensor, lstm_states: tuple[torch.Tensor, torch.Tensor], episode_starts: torch.Tensor,
        lstm: torch.nn.LSTM,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:  # fmt: skip
        out, states = RecurrentActorCriticPolicy._process_sequence(features, lstm_states, episode_starts, lstm)
        return torch.cat([features, out], dim=1), states

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = paired_extractor(self, self.features_dim + self.lstm_output_dim)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        # the base class builds its LSTMs and the optimizer after this: the heads are in its parameters
        gain_heads(self, ("action_net", "memory_net"))

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Distribution:
        ext = self.mlp_extractor
        assert isinstance(ext, _PairedExtractor) and isinstance(self.action_dist, DiagGaussianDistribution)
        k = ext.hidden_dim_pi
        h, h0, worst = latent_pi[:, :k], latent_pi[:, k : 2 * k], latent_pi[:, 2 * k :]
        mean = self.action_net(h) - self.action_net(h0) + self.memory_net(h0)
        return self.action_dist.proba_distribution(mean, near_goal_log_std(self.log_std, worst))
