"""Imitation of an analytic law: DAgger on the native vector env, then (optionally) PPO from the clone.

Round 0 is behaviour cloning: the teacher (a registered law of the training env, a point law on PointServo or
a keypoint law on KeypointServo, at the gain tuned for the tier) drives
every sub-env and each observation is labelled with its action. In round k a sub-env follows the teacher
at a step with probability ``beta_decay ** k`` and the learner (its deterministic action) otherwise, and
every observation visited is again labelled with the teacher's action there, so that the learner learns
what to do in the states its own mistakes lead to (Ross, Gordon & Bagnell, "A reduction of imitation
learning and structured prediction to no-regret online learning", AISTATS 2011). After each round the
network is fitted on everything collected so far: the actor's deterministic action to the teacher's (mean
squared error), the critic to the discounted return the rollouts got (what PPO then starts from, so that
its first updates do not undo the clone with a random critic's advantages).

A recurrent learner (a config with ``ppo.lstm_hidden_size``: RecurrentPPO) drives from its LSTM state,
restarted where an episode starts, and is fitted on every row's history in time order by truncated
backpropagation through time (``fit_sequences``); after each fit it drives on, and PPO goes
on, from the states the fitted network reaches over that history.

A stateful teacher (the tracking laws' estimates) sees every observation of every sub-env, in order, and
restarts its rows where an episode starts (as the residual's base does), so its label is what the law
would do having seen that history. With frames stacked, the teacher reads the latest frame, the learner
all of them. The env-steps count in the run's budget: the callback advances the model's step count, so
that PPO trains the rest and the evaluation and checkpoints fall on the same step counts.

Written here rather than taken from the ``imitation`` library: that library's DAgger steps one
gymnasium env per call through its own wrappers and collects trajectories as Python objects (and it
pins its own stable-baselines3 and gymnasium ranges), where this loop steps the training VecEnv's 512
rows at a time and keeps the data as two arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy

from ibvs_gym.rl.config import ImitationConfig


def teacher_policy(env_id: str, env_kwargs: dict[str, Any], name: str, gain: float | None) -> Any:
    """The baseline ``name``'s policy (at ``gain``, or its registry gain) of the training env ``env_id`` made
    with ``env_kwargs`` (one row of its native vector env: its spaces, twist limits and dt; a keypoint law's
    correspondence rows). The env is closed once the policy is built: a policy keeps its values, not the env."""
    from ibvs_gym import baselines
    from ibvs_gym.rl.models import vector_env_class

    env = vector_env_class(env_id)(1, **env_kwargs)
    try:
        return baselines.get(name).policy(env, gain)
    finally:
        env.close()


def mixed_actions(
    teacher: np.ndarray, learner: np.ndarray, beta: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Each row the teacher's action with probability ``beta``, the learner's otherwise; and which rows
    took the teacher's."""
    pick = rng.random(teacher.shape[0]) < beta
    return np.where(pick[:, None], teacher, learner).astype(np.float32), pick


def discounted_returns(rewards: np.ndarray, dones: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = r_t + gamma (1 - done_t) G_{t+1} along axis 0 (steps) for every row, 0 after the last step
    (a round's last steps are cut short: their returns are truncated, as a rollout's are without a
    bootstrap)."""
    out = np.zeros_like(rewards, dtype=np.float64)
    g = np.zeros(rewards.shape[1:], dtype=np.float64)
    for t in range(rewards.shape[0] - 1, -1, -1):
        g = rewards[t] + gamma * (1.0 - dones[t]) * g
        out[t] = g
    return out.astype(np.float32)


def _mean_action(policy: Any, obs: torch.Tensor) -> torch.Tensor:
    """The policy's deterministic (mean) action, before the action space's clipping."""
    return policy.get_distribution(obs).distribution.mean  # type: ignore[no-any-return]


def fit(
    policy: Any,
    obs: np.ndarray,
    actions: np.ndarray,
    returns: np.ndarray,
    cfg: ImitationConfig,
    rng: np.random.Generator,
    labels: np.ndarray | None = None,
) -> tuple[float, float]:
    """``cfg.epochs`` passes of Adam over (obs, actions, returns) in shuffled minibatches: the actor's mean
    action to ``actions`` (with ``labels``, the privileged points, the policy's ``supervised_loss`` on them
    instead), the critic's value to ``returns``; the last pass's mean losses (actor, critic)."""
    optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate)
    x, y, g = (torch.as_tensor(a) for a in (obs, actions, returns))
    z = None if labels is None else torch.as_tensor(labels)
    actor = critic = float("nan")
    for _ in range(cfg.epochs):
        order = torch.as_tensor(rng.permutation(len(x)))
        sums, batches = np.zeros(2), 0
        for start in range(0, len(x), cfg.batch_size):
            idx = order[start : start + cfg.batch_size]
            xb = x[idx]
            if z is None:
                a_loss = torch.mean((_mean_action(policy, xb) - y[idx]) ** 2)
            else:
                a_loss = policy.supervised_loss(xb, z[idx])
            v_loss = torch.mean((policy.predict_values(xb).squeeze(-1) - g[idx]) ** 2)
            sums += _descend(optimizer, a_loss, v_loss)
            batches += 1
        actor, critic = sums / max(batches, 1)
    return actor, critic


def _descend(optimizer: torch.optim.Optimizer, a_loss: torch.Tensor, v_loss: torch.Tensor) -> np.ndarray:
    """One step of ``optimizer`` on the actor's and the critic's loss summed; the two losses' values."""
    optimizer.zero_grad()
    (a_loss + v_loss).backward()
    optimizer.step()
    return np.array([a_loss.item(), v_loss.item()])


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
    """DAgger's fit (``fit``) for a recurrent network, by truncated backpropagation through time.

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
            value = policy.predict_values(ob, (h[2], h[3]), st)  # the critic's states, as _states_after keeps them
            v_loss = torch.mean((value.squeeze(-1) - g[pick].reshape(-1)) ** 2)
            sums += _descend(optimizer, a_loss, v_loss)
            batches += 1
        actor, critic = sums / max(batches, 1)
    _, final = chunk_states(policy, x, s, length)
    return (actor, critic), final


class Imitation(BaseCallback):
    """DAgger (the module docstring) when PPO's ``learn`` starts from step 0: it steps the training env
    itself, advances the model's step count by what it collected, and hands PPO the env where it left it.
    ``during``: the callbacks that see each of its steps as PPO's (the evaluation, the progress report).

    Args:
        cfg: the imitation's configuration.
        env_kwargs: the training env's keyword arguments (the teacher's twist limits and dt).
        frame_dim: one observation's size (the teacher reads the latest frame of a stacked observation).
        gamma: the critic's discount (PPO's).
        seed: the rounds' sampling and shuffling seed.
        during: callbacks stepped with the collection.
        env_id: the training env (which baseline family the teacher is built from).
    """

    def __init__(
        self,
        cfg: ImitationConfig,
        env_kwargs: dict[str, Any],
        frame_dim: int,
        gamma: float,
        seed: int,
        during: list[BaseCallback] | None = None,
        env_id: str = "ibvs_gym/PointServo-v0",
    ) -> None:
        super().__init__()
        self.env_id = env_id
        self.cfg, self.env_kwargs, self.frame_dim, self.gamma = cfg, env_kwargs, frame_dim, gamma
        self.seed, self.during = seed, list(during or [])
        #: whether the imitation is over (or was not needed: a resumed run past it)
        self.done = False

    def _on_step(self) -> bool:
        return True

    def _on_training_start(self) -> None:
        if self.model.num_timesteps == 0:
            self.imitate()
        self.done = True

    def imitate(self) -> None:
        model, cfg = self.model, self.cfg
        env = model.get_env()
        n = env.num_envs
        per_round = -(-cfg.timesteps // (cfg.rounds * n))  # vector steps a round, rounded up
        # a privileged teacher (the pixel policy's, ``rl.pixels``): a point law on the true points the env
        # knows, and the points themselves as the learner's labels
        privileged = hasattr(model.policy, "supervised_loss")
        if privileged:
            from ibvs_gym.envs.keypoint_servo import point_task_kwargs

            teacher = teacher_policy("ibvs_gym/PointServo-v0", point_task_kwargs(self.env_kwargs), cfg.teacher,
                                     cfg.teacher_gain)  # fmt: skip
        else:
            teacher = teacher_policy(self.env_id, self.env_kwargs, cfg.teacher, cfg.teacher_gain)
        rng = np.random.default_rng(self.seed)
        obs = model._last_obs  # learn() has just reset the env
        # a recurrent learner (RecurrentPPO) acts from its LSTM state and is fitted on sequences
        recurrent = isinstance(model, RecurrentPPO)
        memory: Any = None  # the learner's actor state (hidden, cell) while it drives
        total = cfg.rounds * per_round * n
        # every round's data in one array each, filled in place (images stay uint8: 100 k pairs of 160 x 120
        # are 3.8 GB, four times that as float32)
        data_obs = np.empty((total, *obs.shape[1:]), dtype=obs.dtype)
        data_act = np.empty((total, 6), dtype=np.float32)
        data_ret = np.empty(total, dtype=np.float32)
        data_lab = np.empty((total, *native_rows(env, "true_points").shape[1:]), np.float32) if privileged else None
        data_start = np.empty(total, dtype=bool)  # which observations open an episode (the LSTM's restarts)
        starts = np.ones(n, dtype=bool)
        for k in range(cfg.rounds):
            beta = cfg.beta_decay**k
            rew_k = np.empty((per_round, n), dtype=np.float32)
            done_k = np.empty((per_round, n), dtype=np.float32)
            followed = 0.0
            for t in range(per_round):
                at = slice((k * per_round + t) * n, (k * per_round + t + 1) * n)
                seen = native_rows(env, "point_observation") if privileged else obs[:, -self.frame_dim :]
                label, _ = teacher.predict(seen, episode_start=starts)
                label = np.clip(label, -1.0, 1.0)
                if beta >= 1.0:  # behaviour cloning: the learner's action is not needed
                    action = label.astype(np.float32)
                    followed += 1.0
                else:
                    mine, memory = model.predict(obs, state=memory, episode_start=starts, deterministic=True)
                    action, pick = mixed_actions(label, mine, beta, rng)
                    followed += float(np.mean(pick))
                data_obs[at], data_act[at], data_start[at] = obs, label, starts
                if data_lab is not None:
                    data_lab[at] = native_rows(env, "true_points")
                obs, rewards, dones, _ = env.step(action)
                rew_k[t], done_k[t] = rewards, dones
                starts = np.asarray(dones, dtype=bool)
                model.num_timesteps += n
                for callback in self.during:
                    callback.on_step()
            end = (k + 1) * per_round * n
            data_ret[k * per_round * n : end] = discounted_returns(rew_k, done_k, self.gamma).reshape(-1)
            if recurrent:  # every row's history in time order: (steps, rows, ...)
                steps = (k + 1) * per_round
                losses, reached = fit_sequences(
                    model.policy, data_obs[:end].reshape(steps, n, *obs.shape[1:]),
                    data_act[:end].reshape(steps, n, 6), data_ret[:end].reshape(steps, n),
                    data_start[:end].reshape(steps, n), cfg, rng,
                )  # fmt: skip
                # the fitted network's states after each row's history: it drives on from them, and PPO too
                memory = tuple(h.numpy() for h in reached.pi)
                model._last_lstm_states = reached
            else:
                losses = fit(
                    model.policy, data_obs[:end], data_act[:end], data_ret[:end], cfg, rng,
                    None if data_lab is None else data_lab[:end],
                )  # fmt: skip
            share = followed / per_round
            self.logger.record("imitation/actor_loss", losses[0])
            self.logger.record("imitation/critic_loss", losses[1])
            self.logger.record("imitation/teacher_share", share)
            self.logger.dump(model.num_timesteps)
        # PPO goes on from here: the env's current observations and which rows have just started
        model._last_obs = obs
        model._last_episode_starts = starts


def native_rows(venv: Any, name: str) -> np.ndarray:
    """The native vector envs' per-row attribute ``name`` (called if a method), their rows in the SB3 VecEnv's
    order, through SB3's wrappers and a tier mixture (``mixture.ConcatVecEnv``)."""
    from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
    from ibvs_gym.rl.mixture import ConcatVecEnv

    while not isinstance(venv, SB3VecEnvAdapter | ConcatVecEnv):
        venv = venv.venv  # an SB3 VecEnvWrapper
    if isinstance(venv, ConcatVecEnv):
        return np.concatenate([native_rows(part, name) for part in venv.parts])
    value = getattr(venv.venv, name)
    return np.asarray(value() if callable(value) else value)
