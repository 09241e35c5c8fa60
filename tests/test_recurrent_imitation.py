"""DAgger into a recurrent network (``rl.imitation.fit_sequences``): the stored states are an LSTM's stepped
by hand, a fit learns a target only memory can give and the fitted network acts it at evaluation, and a
run's sequences are the env's in time order."""

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

from ibvs_gym.rl import imitation
from ibvs_gym.rl.config import ImitationConfig, config_from_dict
from ibvs_gym.rl.imitation import chunk_states, fit_sequences
from ibvs_gym.rl.recurrent import RecurrentPredictor


def _policy(dim, size=8, seed=0):
    torch.manual_seed(seed)
    return RecurrentActorCriticPolicy(
        gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32),
        gym.spaces.Box(-1.0, 1.0, (6,), np.float32),
        lambda _: 1e-3,
        net_arch=[32, 32],
        lstm_hidden_size=size,
    )


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def _lstm_by_hand(lstm, x, starts):
    """A one-layer torch LSTM's (hidden, cell) after every step, in numpy from its weights (gates i, f, g, o),
    zeroed where ``starts`` says: x (steps, rows, in), starts (steps, rows)."""
    w_ih, w_hh = lstm.weight_ih_l0.detach().numpy(), lstm.weight_hh_l0.detach().numpy()
    b = (lstm.bias_ih_l0 + lstm.bias_hh_l0).detach().numpy()
    h = np.zeros((x.shape[1], lstm.hidden_size))
    c = np.zeros_like(h)
    before = []
    for xt, st in zip(x, starts, strict=True):
        h, c = h * ~st[:, None], c * ~st[:, None]
        before.append((h, c))
        i, f, g, o = np.split(xt @ w_ih.T + h @ w_hh.T + b, 4, axis=1)
        c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
        h = _sigmoid(o) * np.tanh(c)
    return before, (h, c)


def test_the_stored_chunk_states_are_the_lstm_stepped_by_hand_over_each_rows_history():
    """With a flatten extractor the features are the observations: the states ``chunk_states`` stores at each
    chunk's start (and the last) are numpy's stepping of the same weights, row by row, restarted at each
    episode start. A mix-up of steps and rows, or a restart not applied, fails it."""
    rng = np.random.default_rng(3)
    steps, rows, dim = 45, 3, 5
    x = rng.normal(size=(steps, rows, dim)).astype(np.float32)
    starts = rng.random((steps, rows)) < 0.1
    starts[0] = True
    policy = _policy(dim)
    for w in policy.parameters():
        torch.nn.init.normal_(w, std=0.5)
    at, final = chunk_states(policy, torch.as_tensor(x), torch.as_tensor(starts, dtype=torch.float32), 8)
    for lstm, which in ((policy.lstm_actor, "pi"), (policy.lstm_critic, "vf")):
        before, after = _lstm_by_hand(lstm, x.astype(np.float64), starts)
        assert len(at) == 6  # chunks at 0, 8, ..., 40
        for k, state in enumerate(at):
            t = 8 * k
            # a chunk's stored state is the state before its first step, before that step's own restart
            prev = (np.zeros((rows, 8)), np.zeros((rows, 8))) if t == 0 else _after(lstm, x, starts, t)
            for got, want in zip(getattr(state, which), prev, strict=True):
                np.testing.assert_allclose(got[0].numpy(), want, atol=1e-5, err_msg=f"{which} chunk {k}")
        for got, want in zip(getattr(final, which), after, strict=True):
            np.testing.assert_allclose(got[0].numpy(), want, atol=1e-5, err_msg=f"{which} final")
        assert before  # numpy's stepping ran over every step


def _after(lstm, x, starts, t):
    """The by-hand state after the first ``t`` steps."""
    return _lstm_by_hand(lstm, x[:t].astype(np.float64), starts[:t])[1]


def _memory_task(rng, steps, rows):
    """Observations of noise; the target's first component the running sum of the first observation's
    component since the episode started (scaled and clipped), which no single observation gives."""
    x = rng.normal(size=(steps, rows, 2)).astype(np.float32)
    starts = np.zeros((steps, rows), dtype=bool)
    starts[::40] = True  # episodes of 40 steps
    starts[:, 1::2] = np.roll(starts[:, 1::2], 13, axis=0)  # half the rows out of phase
    starts[0] = True
    y = np.zeros((steps, rows, 6), dtype=np.float32)
    total = np.zeros(rows)
    for t in range(steps):
        total = np.where(starts[t], 0.0, total) + x[t, :, 0]
        y[t, :, 0] = np.clip(0.15 * total, -1, 1)
    return x, y, starts


def _acted(policy, x, starts):
    """The policy's actions on sequences (steps, rows, ...), stepped as the evaluation steps it: one
    ``RecurrentPredictor``, its state carried from step to step and restarted at ``starts``."""
    predictor = RecurrentPredictor(policy)
    return np.stack([predictor.predict(x[t], episode_start=starts[t])[0] for t in range(len(x))])


def test_a_fit_on_sequences_learns_a_running_sum_and_the_predictor_acts_it(monkeypatch):
    """Truncated BPTT on chunks of 16 steps from their stored states learns a target that is a running sum
    over the episode (40 steps, longer than a chunk): the fitted network, stepped as the evaluation steps it
    (``RecurrentPredictor``, its state carried from step to step), follows it on new sequences to a small
    fraction of its variance; the same fit with every chunk started from zeros instead does not."""
    rng = np.random.default_rng(0)
    x, y, starts = _memory_task(rng, 120, 16)
    cfg = ImitationConfig(epochs=15, batch_size=64, learning_rate=5e-3, sequence_length=16)
    policy = _policy(2, size=16)
    fit_sequences(policy, x, y, np.zeros(starts.shape, np.float32), starts, cfg, np.random.default_rng(1))
    xt, yt, st = _memory_task(np.random.default_rng(9), 200, 16)
    acted = _acted(policy, xt, st)
    variance = np.var(yt[..., 0])
    err = np.mean((acted[..., 0] - yt[..., 0]) ** 2)
    assert err < 0.15 * variance, (err, variance)  # about 0.04 here
    # the stored states matter: chunks from zero states cannot carry the sum across a chunk's start
    zeroed = _policy(2, size=16)
    zero_chunks = lambda p, o, s, n: ([imitation.zero_states(p, s.shape[1])] * -(-s.shape[0] // n), None)  # noqa: E731
    monkeypatch.setattr(imitation, "chunk_states", zero_chunks)
    fit_sequences(zeroed, x, y, np.zeros(starts.shape, np.float32), starts, cfg, np.random.default_rng(1))
    blind = _acted(zeroed, xt, st)
    assert np.mean((blind[..., 0] - yt[..., 0]) ** 2) > 3 * err  # about 9 times


def test_a_recurrent_dagger_run_fits_each_rows_history_in_time_order_and_ppo_goes_on(tmp_path, monkeypatch):
    """A config with an LSTM and an imitation section trains a RecurrentPPO: the sequences the fit gets are the
    env's own observations in time order, row by row, with their episode starts (an independent env stepped
    with the same actions shows the same); in round 1 the learner drives from the states the fitted network
    reached over round 0's history, carried from step to step; PPO trains the rest of the budget."""
    from ibvs_gym.rl import train as train_mod

    fits, taken, calls = [], [], []
    real_fit, real_mix, real_predict = imitation.fit_sequences, imitation.mixed_actions, RecurrentPPO.predict

    def recording_fit(policy, obs, actions, returns, starts, cfg, rng):
        out = real_fit(policy, obs, actions, returns, starts, cfg, rng)
        fits.append((obs.copy(), actions.copy(), starts.copy(), [h.numpy().copy() for h in out[1].pi]))
        return out

    def recording_mix(teacher, learner, beta, rng):
        action, pick = real_mix(teacher, learner, beta, rng)
        taken.append((action.copy(), pick.copy()))
        return action, pick

    def recording_predict(self, observation, state=None, episode_start=None, deterministic=False):
        action, out = real_predict(self, observation, state, episode_start, deterministic)
        calls.append((None if state is None else [np.copy(h) for h in state], [np.copy(h) for h in out]))
        return action, out

    rollouts = []
    real_collect = RecurrentPPO.collect_rollouts

    def recording_collect(self, *args, **kwargs):
        rollouts.append([h.numpy().copy() for h in self._last_lstm_states.pi])
        return real_collect(self, *args, **kwargs)

    monkeypatch.setattr(RecurrentPPO, "collect_rollouts", recording_collect)
    monkeypatch.setattr(imitation, "fit_sequences", recording_fit)
    monkeypatch.setattr(imitation, "mixed_actions", recording_mix)
    monkeypatch.setattr(RecurrentPPO, "predict", recording_predict)
    cfg = config_from_dict(
        "ibvs_gym/PointServo-v0",
        {
            "total_timesteps": 8 * 48 + 8 * 16,
            "eval_every": 10**6,
            "eval_episodes": 4,
            "checkpoint_every": 10**6,
            "tiers": {"tracking_noisy": 1},
            "imitation": {"teacher": "IBVS tracking integral", "teacher_gain": 4.0, "timesteps": 8 * 48,
                          "rounds": 2, "beta_decay": 0.5, "epochs": 1, "batch_size": 64, "sequence_length": 8},
            "ppo": {"n_envs": 8, "n_steps": 16, "batch_size": 64, "n_epochs": 1, "net_arch": [32, 32],
                    "policy": "mlp", "lstm_hidden_size": 16},
        },
    )  # fmt: skip
    run = train_mod.train(cfg, 2, tmp_path, progress_bar=False, tensorboard=False)
    assert "dagger_ppo_mixed_recurrent" in run.name
    model, _ = train_mod.load_run(run)
    assert isinstance(model, RecurrentPPO) and model.num_timesteps == 8 * 64
    assert [f[0].shape for f in fits] == [(24, 8, 34), (48, 8, 34)]
    obs, labels, starts, _ = fits[-1]
    np.testing.assert_array_equal(fits[0][0], obs[:24])  # round 1's data extend round 0's, in order
    # PPO's first rollout starts from the states the last fit reached over each row's history
    assert len(rollouts) == 1
    for got, want in zip(rollouts[0], fits[-1][3], strict=True):
        np.testing.assert_array_equal(got, want)
    assert len(taken) == 24 and 0 < np.mean([p.mean() for _, p in taken]) < 1  # round 1 mixed the two
    # round 1's learner: from round 0's fitted states, then each step's state the one the step before returned
    np.testing.assert_array_equal(calls[0][0][0], fits[0][3][0])
    for k in range(1, 24):
        np.testing.assert_array_equal(calls[k][0][0], calls[k - 1][1][0], err_msg=f"learner step {k}")
    env = train_mod.make_training_env(cfg)
    env.seed(2)  # as RecurrentPPO(seed=2) seeds its env
    o = env.reset()
    assert starts[0].all()
    for t in range(48):
        np.testing.assert_array_equal(o, obs[t], err_msg=f"step {t}")
        action = np.clip(labels[t], -1, 1) if t < 24 else taken[t - 24][0]
        o, _, dones, _ = env.step(action)
        if t + 1 < 48:
            np.testing.assert_array_equal(dones, starts[t + 1], err_msg=f"starts at step {t + 1}")
