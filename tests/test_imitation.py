"""Imitation (DAgger, then PPO from the clone): the teacher sees what the env shows, the labels are its,
the steps count in the budget, and a clone of a working law works."""

import dataclasses

import numpy as np
import pytest

from ibvs_gym.rl import imitation
from ibvs_gym.rl.config import config_from_dict, dump_config, load_config

SMALL = {"n_envs": 16, "n_steps": 32, "batch_size": 256, "n_epochs": 1, "net_arch": [64, 64]}


def _config(total, imitation_steps, frames=1, **extra):
    return config_from_dict(
        "ibvs_gym/PointServo-v0",
        {
            "total_timesteps": total,
            "eval_every": 10**6,
            "eval_episodes": 50,
            "checkpoint_every": 10**6,
            "imitation": {"teacher": "IBVS mean", "teacher_gain": 8.0, "timesteps": imitation_steps, **extra},
            "ppo": {**SMALL, "frames": frames},
        },
    )


def test_discounted_returns_are_the_closed_form_and_restart_at_an_episode_end():
    gamma = 0.9
    ones = np.ones((5, 2), dtype=np.float32)
    g = imitation.discounted_returns(ones, np.zeros((5, 2)), gamma)
    expected = (1 - gamma ** np.arange(5, 0, -1)) / (1 - gamma)  # the geometric sums of what is left
    np.testing.assert_allclose(g[:, 0], expected, rtol=1e-6)
    dones = np.zeros((5, 2))
    dones[1, 1] = 1.0  # row 1's episode ends at step 1: its return there is its last reward alone
    g = imitation.discounted_returns(ones, dones, gamma)
    np.testing.assert_allclose(g[:2, 1], [1 + gamma, 1.0], rtol=1e-6)
    np.testing.assert_allclose(g[2:, 1], expected[2:], rtol=1e-6)


def test_mixed_actions_take_the_teacher_with_probability_beta():
    rng = np.random.default_rng(0)
    teacher, learner = np.ones((20000, 6)), -np.ones((20000, 6))
    for beta in (0.0, 0.25, 1.0):
        action, pick = imitation.mixed_actions(teacher, learner, beta, rng)
        np.testing.assert_array_equal(action[pick], 1.0)
        np.testing.assert_array_equal(action[~pick], -1.0)
        assert abs(pick.mean() - beta) < 0.01


def test_the_config_checks_the_imitation_by_name(tmp_path):
    with pytest.raises(ValueError, match=r"imitation\.teacher"):
        _config(4096, 1024, teacher="no such law")
    with pytest.raises(ValueError, match=r"imitation.timesteps \(8192\) must be at most total_timesteps"):
        _config(4096, 8192)
    with pytest.raises(ValueError, match=r"imitation\.beta_decay"):
        _config(4096, 1024, beta_decay=1.5)
    with pytest.raises(ValueError, match=r"imitation\.rounds"):
        _config(4096, 1024, rounds=0)
    with pytest.raises(ValueError, match="imitation with residual"):
        config_from_dict(
            "ibvs_gym/PointServo-v0", {"residual": True, "imitation": {"teacher": "IBVS mean", "timesteps": 10}}
        )
    with pytest.raises(ValueError, match="unknown keys"):
        _config(4096, 1024, teachr="IBVS mean")
    cfg = _config(4096, 1024, frames=2, rounds=3)
    (tmp_path / "c.yaml").write_text(dump_config(cfg))
    assert load_config(tmp_path / "c.yaml", "ibvs_gym/PointServo-v0") == cfg  # a run folder's config


class _Recording:
    """A teacher that records what it is shown and answers with a fixed action."""

    def __init__(self):
        self.seen, self.starts = [], []

    def predict(self, obs, episode_start=None):
        self.seen.append(np.array(obs))
        self.starts.append(np.array(episode_start))
        return np.full((obs.shape[0], 6), 0.1, dtype=np.float32), None


def test_the_teacher_sees_each_latest_frame_in_order_and_labels_every_step(tmp_path, monkeypatch):
    """With two frames stacked the teacher is shown the latest one, which is the env's own observation
    (an independent env stepped with the same actions gives the same), with the episode starts; the data
    the network is fitted on are the learner's stacked observations and the teacher's labels; the steps
    count in the model's step count."""
    from ibvs_gym.rl import train as train_mod

    teacher = _Recording()
    monkeypatch.setattr(imitation, "teacher_policy", lambda *a, **k: teacher)
    fitted = {}

    def fake_fit(policy, obs, actions, returns, cfg, rng, labels=None):
        assert labels is None  # a point policy has no privileged labels
        fitted.update(obs=obs, actions=actions, returns=returns)
        return 0.0, 0.0

    monkeypatch.setattr(imitation, "fit", fake_fit)
    cfg = _config(16 * 8, 16 * 8, frames=2, rounds=2, beta_decay=1.0)  # the teacher acts throughout
    run = train_mod.train(cfg, 5, tmp_path, progress_bar=False, tensorboard=False)
    assert len(teacher.seen) == 8 and fitted["obs"].shape == (8 * 16, 2 * 34)
    np.testing.assert_array_equal(fitted["actions"], np.float32(0.1))
    # the latest frame of each stacked observation is what the teacher saw
    np.testing.assert_array_equal(fitted["obs"][:, 34:], np.concatenate(teacher.seen))
    # an independent env, stepped with the teacher's actions, shows the same observations
    env = train_mod.make_training_env(cfg)
    env.seed(5)  # as PPO(seed=5) seeds its env
    obs = env.reset()
    for k, seen in enumerate(teacher.seen):
        np.testing.assert_allclose(obs[:, 34:], seen, rtol=0, atol=0, err_msg=f"step {k}")
        obs, _, _, _ = env.step(np.full((16, 6), 0.1, dtype=np.float32))
    assert teacher.starts[0].all() and not teacher.starts[1].any()
    steps = [int(line.split(",")[0]) for line in (run / "learning_curve.csv").read_text().splitlines()[1:]]
    assert steps == [128]  # the budget counted the imitation's steps


def test_a_clone_of_a_working_law_works_and_ppo_goes_on_from_it(tmp_path):
    """Behaviour cloning then DAgger of IBVS mean on nominal: the clone's actions are the law's on
    observations of episodes it never saw (the benchmark's test seeds) and it solves most of them; a
    learner fitted on no data (one round of one step) solves none. PPO then trains the rest of the budget
    from the clone."""
    from ibvs_gym import baselines
    from ibvs_gym.envs import PointServoVectorEnv
    from ibvs_gym.evaluation import evaluate
    from ibvs_gym.rl.train import load_run, predictor, train

    cfg = _config(24576, 16384, rounds=2, epochs=8, batch_size=512)
    run = train(cfg, 1, tmp_path, progress_bar=False, tensorboard=False)
    model, _ = load_run(run)
    assert model.num_timesteps >= 24576
    clone_cfg = dataclasses.replace(cfg, total_timesteps=16384)
    clone_run = train(clone_cfg, 1, tmp_path / "clone", progress_bar=False, tensorboard=False)
    clone, _ = load_run(clone_run)
    assert clone.num_timesteps == 16384
    env = PointServoVectorEnv(64)
    obs, _ = env.reset(seed=1_000_000)
    law = baselines.policy("IBVS mean", PointServoVectorEnv(64), 8.0)
    teacher, _ = law.predict(obs, episode_start=np.ones(64, dtype=bool))
    mine, _ = clone.predict(obs, deterministic=True)
    assert np.mean((mine - np.clip(teacher, -1, 1)) ** 2) < 0.3 * np.mean(np.clip(teacher, -1, 1) ** 2)  # blank: 1
    solved = np.mean([r.success for r in evaluate(predictor(clone, clone_cfg), "c", "nominal", 50, 1_000_000)])
    assert solved >= 0.8
    untrained = dataclasses.replace(clone_cfg, total_timesteps=16, imitation=dataclasses.replace(
        clone_cfg.imitation, timesteps=16, rounds=1))  # fmt: skip
    blank, _ = load_run(train(untrained, 1, tmp_path / "blank", progress_bar=False, tensorboard=False))
    assert np.mean([r.success for r in evaluate(predictor(blank, untrained), "b", "nominal", 50, 1_000_000)]) < 0.2


def test_dagger_labels_the_states_the_learner_drives_to_with_the_teachers_actions(tmp_path, monkeypatch):
    """beta_decay 0: round 0 the teacher drives, round 1 the learner alone; every observation of both
    rounds is labelled with the teacher's action (never the learner's, which drove round 1), and the
    learner's own actions are what the env was stepped with then."""
    from ibvs_gym.rl import train as train_mod

    teacher = _Recording()
    monkeypatch.setattr(imitation, "teacher_policy", lambda *a, **k: teacher)
    fitted, applied = [], []
    monkeypatch.setattr(imitation, "fit", lambda policy, obs, actions, *a: (fitted.append(actions), (0.0, 0.0))[1])
    original = imitation.mixed_actions

    def spy(label, mine, beta, rng):
        out = original(label, mine, beta, rng)
        applied.append((beta, out[0], mine))
        return out

    monkeypatch.setattr(imitation, "mixed_actions", spy)
    cfg = _config(16 * 8, 16 * 8, rounds=2, beta_decay=0.0)
    train_mod.train(cfg, 2, tmp_path, progress_bar=False, tensorboard=False)
    assert len(fitted) == 2 and fitted[1].shape == (8 * 16, 6)
    np.testing.assert_array_equal(fitted[1], np.float32(0.1))  # the teacher's, for the learner's states too
    assert len(applied) == 4 and all(beta == 0.0 for beta, _, _ in applied)  # round 1's four steps
    for _, action, mine in applied:
        np.testing.assert_array_equal(action, mine)  # the learner drove
        assert not np.allclose(mine, 0.1)


def test_a_run_stopped_during_the_imitation_starts_it_again_and_ends_as_the_uninterrupted_run(tmp_path, monkeypatch):
    """Ctrl-C in the second round's fit leaves no checkpoint (the rounds' data would be in none, and one at the
    step reached would look finished); the resume imitates from step 0 and ends with the uninterrupted run's
    weights, bitwise."""
    import torch

    from ibvs_gym.rl import train as train_mod

    cfg = _config(16 * 16, 16 * 16, rounds=2, epochs=2, batch_size=64)
    reference, _ = train_mod.load_run(train_mod.train(cfg, 4, tmp_path / "ref", progress_bar=False, tensorboard=False))
    original, calls = imitation.fit, []

    def stop_in_round_two(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(imitation, "fit", stop_in_round_two)
    with pytest.raises(train_mod.Interrupted) as stopped:
        train_mod.train(cfg, 4, tmp_path / "run", progress_bar=False, tensorboard=False)
    run = stopped.value.run
    assert not list((run / "checkpoints").glob("step_*.json")) and not stopped.value.checkpointed
    from ibvs_gym.rl.sweep import summary  # what a sweep says of it: no checkpoint, the resume from step 0

    line = summary({"config": "c.yaml", "seed": 4, "interrupted": True, "run": str(run), "checkpointed": False})
    assert "during the imitation (no checkpoint: from step 0)" in line and f"--resume {run}" in line
    monkeypatch.setattr(imitation, "fit", original)
    train_mod.train(cfg, 4, tmp_path / "run", resume=run, progress_bar=False, tensorboard=False)
    resumed, _ = train_mod.load_run(run)
    assert resumed.num_timesteps == reference.num_timesteps == 256
    for (name, a), (_, b) in zip(
        resumed.policy.state_dict().items(), reference.policy.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
