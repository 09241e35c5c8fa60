"""Recurrent PPO (sb3-contrib's RecurrentPPO, an LSTM before the actor's and the critic's MLPs) at evaluation.

A config whose ``ppo.lstm_hidden_size`` is above 0 trains sb3-contrib's ``RecurrentPPO`` with its
``RecurrentActorCriticPolicy`` on FeatureErrorExtractor's features (``ibvs_gym.rl.train``): memory over the
whole episode instead of the last few frames. ``RecurrentPredictor`` gives the trained network the call the
benchmark's evaluation makes (one batch of observations a step, ``episode_start`` on the first): it keeps
each row's LSTM state from one call to the next and starts a row over where ``episode_start`` says so, as
RecurrentPPO does in training. It is stateful: the evaluation steps every row in place (``stateless`` is
False). ``tests/test_recurrent.py`` checks it against the network stepped by hand over whole episodes.

A config with both an LSTM and an imitation section clones the law into the recurrent network
(``ibvs_gym.rl.imitation``): ``fit_sequences`` fits it on each row's history in time order by truncated
backpropagation through time, so the student can hold what a stateful law holds (the tracking laws'
integrators and estimates), which a stack of frames did not let a feed-forward clone rebuild.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from ibvs_gym.rl.config import ImitationConfig
from ibvs_gym.rl.features import FeatureErrorExtractor, _PairedExtractor, near_goal_log_std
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


def _states_after(policy: Any, obs: torch.Tensor, starts: torch.Tensor, state: RNNStates) -> RNNStates:
    """The actor's and the critic's LSTM states after ``obs`` (m sequences of l steps, flattened sequence by
    sequence, as ``_process_sequence`` takes them), restarted where ``starts`` says; a shared LSTM's critic
    state is the actor's, a critic without an LSTM keeps ``state.vf`` (RecurrentPPO's own convention)."""
    pi_features = BasePolicy.extract_features(policy, obs, policy.pi_features_extractor)
    _, pi = policy._process_sequence(pi_features, state.pi, starts, policy.lstm_actor)
    if policy.lstm_critic is not None:
        vf_features = BasePolicy.extract_features(policy, obs, policy.vf_features_extractor)
        _, vf = policy._process_sequence(vf_features, state.vf, starts, policy.lstm_critic)
    else:
        vf = pi if policy.shared_lstm else state.vf
    return RNNStates(pi, vf)


def zero_states(policy: Any, rows: int) -> RNNStates:
    """Zero LSTM states (hidden and cell, actor and critic) for ``rows`` sequences, as RecurrentPPO starts."""
    lstm = policy.lstm_actor
    shape = (lstm.num_layers, rows, lstm.hidden_size)
    return RNNStates(*(tuple(torch.zeros(shape) for _ in range(2)) for _ in range(2)))


def chunk_states(
    policy: Any, obs: torch.Tensor, starts: torch.Tensor, length: int
) -> tuple[list[RNNStates], RNNStates]:
    """Every row's LSTM states at the start of each chunk of ``length`` steps (steps 0, length, 2 length, ...)
    and after the last step, the network run without gradient over the rows' whole sequences ``obs`` (steps,
    rows, ...) from zero states, restarted where ``starts`` (steps, rows) says."""
    steps, rows = starts.shape
    state = zero_states(policy, rows)
    at: list[RNNStates] = []
    with torch.no_grad():
        for t in range(0, steps, length):
            at.append(state)
            o = obs[t : t + length].transpose(0, 1).reshape(-1, *obs.shape[2:])
            state = _states_after(policy, o, starts[t : t + length].T.reshape(-1), state)
    return at, state


def fit_sequences(
    policy: Any,
    obs: np.ndarray,
    actions: np.ndarray,
    returns: np.ndarray,
    starts: np.ndarray,
    cfg: ImitationConfig,
    rng: np.random.Generator,
) -> tuple[tuple[float, float], RNNStates]:
    """DAgger's fit (``imitation.fit``) for a recurrent network, by truncated backpropagation through time.

    The data are each row's whole history in time order: ``obs`` (steps, rows, ...), ``actions`` (steps, rows,
    6), ``returns`` and ``starts`` (steps, rows; ``starts`` marks an episode's first observation). An epoch
    first runs the network without gradient over every row from zero states (``chunk_states``), which gives
    the exact LSTM states at the start of each chunk of ``cfg.sequence_length`` steps; then it fits the
    chunks in shuffled minibatches of ``cfg.batch_size // sequence_length`` chunks, each started from its
    stored state (R2D2's stored state, refreshed each epoch instead of burnt in), the actor's mean action to
    ``actions`` and the critic's value to ``returns`` through the steps of the chunk. A last partial chunk
    (fewer than ``sequence_length`` steps a row) is run for its states but not fitted. Returns the last
    epoch's mean losses (actor, critic) and the states after every row's last step with the fitted network,
    which the learner goes on from.
    """
    optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate)
    x, y, g = (torch.as_tensor(a) for a in (obs, actions, returns))
    s = torch.as_tensor(starts, dtype=torch.float32)
    steps, rows = s.shape
    length = min(cfg.sequence_length, steps)
    chunks = steps // length
    per_batch = max(1, cfg.batch_size // length)
    ahead = torch.arange(length)
    actor = critic = float("nan")
    for _ in range(cfg.epochs):
        at, _ = chunk_states(policy, x, s, length)
        # each state stacked over the chunks: (chunks, layers, rows, hidden)
        stored = [torch.stack([state[i][j] for state in at[:chunks]]) for i in range(2) for j in range(2)]
        order = torch.as_tensor(rng.permutation(chunks * rows))
        sums, batches = np.zeros(2), 0
        for first in range(0, len(order), per_batch):
            ids = order[first : first + per_batch]
            c, r = ids // rows, ids % rows
            t = (c * length)[:, None] + ahead  # (m, length): each chunk's steps, sequence by sequence
            pick = (t, r[:, None])
            # (m, layers, hidden) -> (layers, m, hidden)
            h = [a[c, :, r].transpose(0, 1).contiguous() for a in stored]
            ob, st = x[pick].reshape(-1, *x.shape[2:]), s[pick].reshape(-1)
            dist, _ = policy.get_distribution(ob, (h[0], h[1]), st)
            a_loss = torch.mean((dist.distribution.mean - y[pick].reshape(-1, y.shape[-1])) ** 2)
            value = policy.predict_values(ob, (h[2], h[3]) if policy.lstm_critic is not None else (h[0], h[1]), st)
            v_loss = torch.mean((value.squeeze(-1) - g[pick].reshape(-1)) ** 2)
            optimizer.zero_grad()
            (a_loss + v_loss).backward()
            optimizer.step()
            sums += (a_loss.item(), v_loss.item())
            batches += 1
        actor, critic = sums / max(batches, 1)
    _, final = chunk_states(policy, x, s, length)
    return (actor, critic), final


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
        extractor = self.features_extractor
        if not isinstance(extractor, FeatureErrorExtractor):
            raise ValueError("ErrorGainRecurrentPolicy needs features_extractor_class=FeatureErrorExtractor")
        self.mlp_extractor = _PairedExtractor(
            2 * extractor.n,
            self.features_dim + self.lstm_output_dim,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            device=self.device,
            frames=extractor.frames,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        ext = self.mlp_extractor
        assert isinstance(ext, _PairedExtractor)
        self.action_net = nn.Linear(ext.hidden_dim_pi, 6)
        self.memory_net = nn.Linear(ext.hidden_dim_pi, 6)
        if self.ortho_init:
            for head in (self.action_net, self.memory_net):
                nn.init.orthogonal_(head.weight, gain=0.01)
                nn.init.zeros_(head.bias)
        # the base class builds its LSTMs and the optimizer after this; the heads are in its parameters

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Distribution:
        ext = self.mlp_extractor
        assert isinstance(ext, _PairedExtractor) and isinstance(self.action_dist, DiagGaussianDistribution)
        k = ext.hidden_dim_pi
        h, h0, worst = latent_pi[:, :k], latent_pi[:, k : 2 * k], latent_pi[:, 2 * k :]
        mean = self.action_net(h) - self.action_net(h0) + self.memory_net(h0)
        return self.action_dist.proba_distribution(mean, near_goal_log_std(self.log_std, worst))
