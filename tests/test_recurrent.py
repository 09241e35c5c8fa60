"""Recurrent PPO: its config, the stateful predictor against an LSTM stepped by hand, its tensor format,
checkpoints that resume bitwise, shipping."""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from vector_check import ship_one

from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.envs.layout import ObservationLayout
from ibvs_gym.rl.config import config_from_dict, dump_config, load_config
from ibvs_gym.rl.features import FeatureErrorExtractor
from ibvs_gym.rl.policy_io import build, check_description, describe, load_policy_files, parameter_count, save_policy
from ibvs_gym.rl.recurrent import ErrorGainRecurrentPolicy, RecurrentPredictor

ROOT = Path(__file__).parent.parent
SMALL = {"n_envs": 8, "n_steps": 16, "batch_size": 64, "n_epochs": 1, "net_arch": [32, 32], "policy": "mlp"}


def small_config(total=256, lstm=16, **ppo):
    return config_from_dict(
        "ibvs_gym/PointServo-v0",
        {
            "total_timesteps": total,
            "eval_every": 128,
            "eval_episodes": 4,
            "checkpoint_every": 128,
            "ppo": {**SMALL, "lstm_hidden_size": lstm, **ppo},
        },
    )


def test_an_lstm_makes_a_recurrent_ppo_config_that_round_trips(tmp_path):
    cfg = small_config()
    assert cfg.algo == "recurrent_ppo" and small_config(lstm=0).algo == "ppo"
    (tmp_path / "c.yaml").write_text(dump_config(cfg))
    assert load_config(tmp_path / "c.yaml", "ibvs_gym/PointServo-v0") == cfg


@pytest.mark.parametrize(
    ("ppo", "extra", "match"),
    [
        ({"frames": 4}, {}, "ppo.frames must be 1 with an LSTM"),
        ({"policy": "set"}, {}, "ppo.policy must be 'mlp' or 'error_gain' with an LSTM"),
        ({"lstm_hidden_size": -1}, {}, r"ppo.lstm_hidden_size must be an integer in \[0, 4096\]"),
        ({"n_lstm_layers": 5}, {}, "ppo.n_lstm_layers must be at most 4"),
        ({}, {"imitation": {"timesteps": 128, "sequence_length": 0}}, "imitation.sequence_length must be an integer"),
        ({}, {"imitation": {"timesteps": 128, "sequence_length": 2000}}, "imitation.sequence_length must be at most"),
    ],
)
def test_bad_recurrent_configs_are_refused_naming_the_key(ppo, extra, match):
    with pytest.raises(ValueError, match=match):
        config_from_dict(
            "ibvs_gym/PointServo-v0",
            {"total_timesteps": 256, "ppo": {**SMALL, "lstm_hidden_size": 16, **ppo}, **extra},
        )


def _policy(layers=1, size=16, cls=RecurrentActorCriticPolicy):
    env = PointServoVectorEnv(1)
    torch.manual_seed(0)
    policy = cls(
        env.single_observation_space,
        env.single_action_space,
        lambda _: 1e-3,
        net_arch=[32, 32],
        lstm_hidden_size=size,
        n_lstm_layers=layers,
        features_extractor_class=FeatureErrorExtractor,
    )
    for w in policy.parameters():  # a trained-looking network: every weight away from its init
        torch.nn.init.normal_(w, std=0.3)
    policy.set_training_mode(False)
    return policy


def _by_hand(policy, observations, starts):
    """The deterministic actions of the LSTM policy, stepped here with torch.nn.LSTM's own call (one step a
    call, the state zeroed where an episode starts) and the actor's MLP and head."""
    lstm, state, out = policy.lstm_actor, None, []
    with torch.no_grad():
        for obs, start in zip(observations, starts, strict=True):
            f = policy.features_extractor(torch.as_tensor(obs))
            if state is None:
                state = tuple(torch.zeros(lstm.num_layers, len(obs), lstm.hidden_size) for _ in range(2))
            keep = torch.as_tensor(~start, dtype=torch.float32)[None, :, None]
            y, state = lstm(f[None], (state[0] * keep, state[1] * keep))
            a = policy.action_net(policy.mlp_extractor.policy_net(y[0]))
            out.append(np.clip(a.numpy(), -1.0, 1.0))
    return out


def test_the_predictor_keeps_each_rows_lstm_state_and_restarts_rows_at_episode_start():
    policy = _policy()
    env = PointServoVectorEnv(6, tier="tracking_noisy")
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(0)
    observations, starts = [], []
    for step in range(8):
        observations.append(obs.copy())
        start = np.zeros(6, dtype=bool) if step else np.ones(6, dtype=bool)
        if step == 5:
            start[[1, 4]] = True  # two rows start a new episode here
        starts.append(start)
        obs = env.step(rng.uniform(-0.2, 0.2, (6, 6)).astype(np.float32))[0]
    expected = _by_hand(policy, observations, starts)
    predictor = RecurrentPredictor(policy)
    for step, (o, start) in enumerate(zip(observations, starts, strict=True)):
        got = predictor.predict(o, episode_start=start if step else None, deterministic=True)[0]
        np.testing.assert_allclose(got, expected[step], atol=1e-5, err_msg=f"step {step}")
    # the deliberate bugs: no memory (each call from zeros), or no restart where an episode starts
    forgetful = [policy.predict(o, episode_start=np.ones(6, bool), deterministic=True)[0] for o in observations]
    assert np.abs(forgetful[3] - expected[3]).max() > 1e-3
    no_restart = _by_hand(policy, observations, [starts[0]] + [np.zeros(6, bool)] * 7)
    assert np.abs(no_restart[5][1] - expected[5][1]).max() > 1e-3
    np.testing.assert_allclose(no_restart[5][0], expected[5][0], atol=1e-6)  # the rows that did not restart agree
    with pytest.raises(ValueError, match="episode_start must have one flag per row"):
        predictor.predict(observations[0], episode_start=np.ones(3, bool))


@pytest.mark.parametrize("cls", [RecurrentActorCriticPolicy, ErrorGainRecurrentPolicy])
@pytest.mark.parametrize("layers", [1, 2])
def test_a_recurrent_policy_saves_as_tensors_and_loads_to_the_same_actions(tmp_path, layers, cls):
    policy = _policy(layers, cls=cls)
    d = describe(policy)
    assert d["class"] == cls.__name__ and (d["lstm_hidden_size"], d["n_lstm_layers"]) == (16, layers)
    assert parameter_count(check_description(d)) == sum(v.numel() for v in policy.state_dict().values())
    save_policy(policy, tmp_path / "p.safetensors", tmp_path / "p.json")
    loaded = load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")
    assert type(loaded) is cls
    env = PointServoVectorEnv(4)
    obs, _ = env.reset(seed=1)
    ours, theirs = RecurrentPredictor(loaded), RecurrentPredictor(policy)
    for _ in range(4):
        a = ours.predict(obs)[0]
        np.testing.assert_array_equal(a, theirs.predict(obs)[0])
        obs = env.step(a)[0]


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"lstm_hidden_size": 0}, "lstm_hidden_size"),
        ({"n_lstm_layers": 9}, "n_lstm_layers"),
        ({"n_critics": 2}, r"unknown keys \['n_critics'\]"),
    ],
)
def test_a_crafted_recurrent_description_is_refused_naming_the_field(edit, match):
    with pytest.raises(ValueError, match=match):
        build({**describe(_policy()), **edit})
    with pytest.raises(ValueError, match="ErrorGainRecurrentPolicy takes FeatureErrorExtractor"):
        build({**describe(_policy(cls=ErrorGainRecurrentPolicy)), "features_extractor": "FlattenExtractor",
               "features_extractor_kwargs": {}})  # fmt: skip


def test_the_recurrent_error_gain_mean_vanishes_at_the_goal_but_for_what_its_memory_asks():
    """ErrorGainRecurrentPolicy's mean is A (f(z) - f(z0)) + B f(z0): with B zeroed, an observation at its
    goal (s = s*) gets exactly the zero action whatever history the LSTM holds; with B, the action there is
    B f(z0), which changes with that history."""
    env = PointServoVectorEnv(4, tier="tracking_noisy")
    obs, _ = env.reset(seed=3)
    n = env.single_observation_space.shape[0]
    layout = ObservationLayout.from_dim(n)
    s, s_star = layout.slice("xy"), layout.slice("xy_star")
    policy = _policy(cls=ErrorGainRecurrentPolicy)
    at_goal = obs.copy()
    at_goal[:, s] = at_goal[:, s_star]

    def after(history, final, p):
        predictor = RecurrentPredictor(p)
        for k, o in enumerate(history):
            predictor.predict(o, episode_start=np.full(len(o), k == 0))
        with torch.no_grad():
            dist, _ = p.get_distribution(
                torch.as_tensor(final), tuple(torch.as_tensor(h) for h in predictor._state), torch.zeros(len(final))
            )
        return dist.distribution.mean.numpy()

    walked = [obs]
    for _ in range(5):
        walked.append(env.step(np.full((4, 6), 0.3, np.float32))[0])
    with_memory = after(walked, at_goal, policy), after(walked[:2], at_goal, policy)
    assert np.abs(with_memory[0] - with_memory[1]).max() > 1e-4  # B f(z0) reads the history
    with torch.no_grad():
        policy.memory_net.weight.zero_()
        policy.memory_net.bias.zero_()
    np.testing.assert_array_equal(after(walked, at_goal, policy), 0.0)
    assert np.abs(after(walked, obs, policy)).max() > 1e-3  # away from the goal it acts


def _tensors(path):
    from safetensors.torch import load_file

    return load_file(str(path))


@pytest.mark.parametrize("policy", ["mlp", "error_gain"])
def test_recurrent_ppo_trains_and_resumes_bitwise(tmp_path, policy):
    """A run resumed from its checkpoint at step 128 (the later files removed) ends with the uninterrupted
    run's weights and Adam state, bit for bit, and the same validation rows (the free mean, and the error-gain
    form with its memory head)."""
    from ibvs_gym.rl.train import load_run, train

    cfg = small_config(total=256, policy=policy)
    run = train(cfg, 2, tmp_path / "a", progress_bar=False, tensorboard=False, argv=["test"])
    model, _ = load_run(run)
    assert isinstance(model, RecurrentPPO) and model.num_timesteps == 256
    final = _tensors(run / "checkpoints" / "step_256.safetensors")
    assert any(k.startswith("policy.lstm_actor.") for k in final) and any(k.startswith("adam.") for k in final)
    copy = tmp_path / "b" / run.name
    shutil.copytree(run, copy)
    for suffix in (".safetensors", ".json"):
        (copy / "checkpoints" / f"step_256{suffix}").unlink()
    (copy / "checkpoints" / "last.json").write_text(
        json.dumps({"step": 128, "weights": "step_128.safetensors", "state": "step_128.json"})
    )
    assert train(cfg, 2, tmp_path / "b", resume=copy, progress_bar=False, tensorboard=False) == copy
    resumed = _tensors(copy / "checkpoints" / "step_256.safetensors")
    assert set(resumed) == set(final)
    for k in final:
        assert torch.equal(resumed[k], final[k]), k
    curve = lambda r: [line.split(",")[2:] for line in (r / "learning_curve.csv").read_text().splitlines()]  # noqa: E731
    assert curve(copy) == curve(run)


@pytest.mark.parametrize(
    ("policy", "cls"), [("mlp", "RecurrentActorCriticPolicy"), ("error_gain", "ErrorGainRecurrentPolicy")]
)
def test_a_shipped_recurrent_policy_acts_as_the_trained_model(tmp_path, policy, cls):
    from ibvs_gym.rl.train import load_run, predictor, train

    cfg = replace(small_config(total=128, policy=policy), eval_every=10**6, checkpoint_every=10**6)
    run = train(cfg, 5, tmp_path / "runs", progress_bar=False, tensorboard=False)
    entry, shipped = ship_one(run, "recurrent_ppo_tracking.yaml", tmp_path / "ck")
    assert entry["policy_class"] == cls
    assert isinstance(shipped, RecurrentPredictor) and not shipped.stateless
    model, cfg = load_run(run)
    env = PointServoVectorEnv(8, tier="tracking_noisy")
    obs, _ = env.reset(seed=9)
    theirs = predictor(model, cfg)
    for _ in range(4):
        a = shipped.predict(obs, deterministic=True)[0]
        np.testing.assert_array_equal(a, theirs.predict(obs, deterministic=True)[0])
        obs = env.step(a)[0]
