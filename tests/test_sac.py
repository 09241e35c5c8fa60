"""SAC: its config section, the error-gain actor, its tensor format, checkpoints that resume bitwise, shipping."""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.sac.policies import SACPolicy
from vector_check import ship_one

from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.rl.config import config_from_dict, dump_config, load_config
from ibvs_gym.rl.features import FeatureErrorExtractor
from ibvs_gym.rl.policy_io import build, check_description, describe, load_policy_files, parameter_count, save_policy
from ibvs_gym.rl.sac import ErrorGainSACPolicy

ROOT = Path(__file__).parent.parent
SMALL = {
    "n_envs": 8,
    "buffer_size": 2048,
    "learning_starts": 64,
    "batch_size": 32,
    "gradient_steps": 2,
    "net_arch": [32, 32],
}


def small_config(total=256, **sac):
    return config_from_dict(
        "ibvs_gym/PointServo-v0",
        {
            "total_timesteps": total,
            "eval_every": 128,
            "eval_episodes": 4,
            "checkpoint_every": 128,
            "sac": {**SMALL, **sac},
        },
    )


def test_a_sac_section_trains_sac_and_round_trips(tmp_path):
    cfg = small_config()
    assert cfg.algo == "sac" and cfg.hyper is cfg.sac and cfg.sac.net_arch == (32, 32)
    (tmp_path / "c.yaml").write_text(dump_config(cfg))
    assert "ppo:" not in dump_config(cfg)  # the unused section is not written
    assert load_config(tmp_path / "c.yaml", "ibvs_gym/PointServo-v0") == cfg
    ppo = config_from_dict("ibvs_gym/PointServo-v0", {})
    assert ppo.algo == "ppo" and "sac" not in dump_config(ppo)  # PPO configs are written as before


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"sac": SMALL, "ppo": {"n_envs": 8}}, "a ppo or a sac section, not both"),
        ({"sac": {**SMALL, "buffer_size": 1004}}, r"sac.buffer_size \(1004\) must be a multiple of sac.n_envs"),
        ({"sac": {**SMALL, "tau": 1.5}}, "sac.tau"),
        ({"sac": {**SMALL, "gradient_steps": 0}}, "sac.gradient_steps"),
        ({"sac": {**SMALL, "net_arch": []}}, "sac.net_arch"),
        ({"sac": {**SMALL, "policy": "cnn"}}, "sac.policy"),
        ({"sac": {**SMALL, "n_steps": 32}}, r"sac: unknown keys \['n_steps'\]"),
        ({"sac": SMALL, "imitation": {"timesteps": 100}, "total_timesteps": 1000}, "imitation with sac: the"),
    ],
)
def test_bad_sac_configs_are_refused_naming_the_key(data, match):
    with pytest.raises(ValueError, match=match):
        config_from_dict("ibvs_gym/PointServo-v0", data)


def test_the_zoo_refuses_a_sac_config():
    from ibvs_gym.rl.zoo import zoo_hyperparams

    with pytest.raises(ValueError, match="this converts PPO configs, not sac"):
        zoo_hyperparams(small_config())


def _policy(cls, frames=1, **kwargs):
    obs = PointServoVectorEnv(1).single_observation_space
    space = obs if frames == 1 else type(obs)(np.tile(obs.low, frames), np.tile(obs.high, frames), dtype=np.float32)
    torch.manual_seed(0)
    return cls(
        space,
        PointServoVectorEnv(1).single_action_space,
        lambda _: 1e-3,
        net_arch=[32, 32],
        features_extractor_class=FeatureErrorExtractor,
        features_extractor_kwargs={"frames": frames} if frames > 1 else {},
        **kwargs,
    )


def _observations(rows=16, seed=3):
    obs, _ = PointServoVectorEnv(rows).reset(seed=seed)
    return obs


@pytest.mark.parametrize("frames", [1, 3])
def test_error_gain_actor_acts_zero_exactly_at_the_goal(frames):
    obs = _observations()
    goal = obs.copy()
    n = (obs.shape[1] - 6) // 7
    goal[:, : 2 * n] = goal[:, 2 * n : 4 * n]  # s = s*: every point at its goal
    stack = lambda o: np.tile(o, frames)  # noqa: E731
    ours, plain = _policy(ErrorGainSACPolicy, frames), _policy(SACPolicy, frames)
    for p in (ours, plain):  # a trained-looking actor: nonzero biases everywhere
        for w in p.actor.parameters():
            torch.nn.init.normal_(w, std=0.3)
    at_goal = ours.predict(stack(goal), deterministic=True)[0]
    assert np.abs(at_goal).max() == 0.0
    assert np.abs(ours.predict(stack(obs), deterministic=True)[0]).max() > 1e-3  # it acts off the goal
    # the deliberate bug: SB3's own actor (a free mean) does not stop there
    assert np.abs(plain.predict(stack(goal), deterministic=True)[0]).max() > 1e-3
    # the squashed mean equals tanh(W (h(f) - h(f0))), computed from the actor's layers here
    a = ours.actor
    with torch.no_grad():
        f = a.features_extractor(torch.as_tensor(stack(obs)))
        f0 = f.clone()
        f0[:, : 2 * frames * 2 * n] = 0.0
        mean = a.mu.weight @ (a.latent_pi(f) - a.latent_pi(f0)).T
    np.testing.assert_allclose(ours.predict(stack(obs), deterministic=True)[0], np.tanh(mean.T.numpy()), atol=1e-6)


@pytest.mark.parametrize(
    ("cls", "kwargs"),
    [
        (ErrorGainSACPolicy, {}),
        (SACPolicy, {"n_critics": 3}),
        (ErrorGainSACPolicy, {"net_arch": {"pi": [16], "qf": [24, 8]}}),
    ],
)
def test_a_sac_policy_saves_as_tensors_and_loads_to_the_same_actions(tmp_path, cls, kwargs):
    arch = kwargs.pop("net_arch", None)
    policy = _policy(cls, **kwargs)
    if arch is not None:
        policy = cls(
            policy.observation_space,
            policy.action_space,
            lambda _: 1e-3,
            net_arch=arch,
            features_extractor_class=FeatureErrorExtractor,
        )
    d = describe(policy)
    assert d["class"] == cls.__name__ and "ortho_init" not in d and d["n_critics"] == kwargs.get("n_critics", 2)
    # the count computed from the description is the built network's (every state-dict entry)
    assert parameter_count(check_description(d)) == sum(v.numel() for v in policy.state_dict().values())
    save_policy(policy, tmp_path / "p.safetensors", tmp_path / "p.json")
    loaded = load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")
    assert type(loaded) is cls
    obs = _observations()
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], policy.predict(obs, deterministic=True)[0]
    )
    assert json.loads((tmp_path / "p.json").read_text()) == d


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"n_critics": 0}, "n_critics"),
        ({"n_critics": True}, "n_critics"),
        ({"ortho_init": True}, r"unknown keys \['ortho_init'\]"),
        ({"net_arch": {"pi": [8], "vf": [8]}}, "pi/qf dict"),
        ({"features_extractor": "NatureCNN"}, "a SAC policy is saved on vector observations only"),
        (
            {"features_extractor": "FlattenExtractor", "features_extractor_kwargs": {}},
            "ErrorGainSACPolicy takes Feature",
        ),
    ],
)
def test_a_crafted_sac_description_is_refused_naming_the_field(edit, match):
    d = {**describe(_policy(ErrorGainSACPolicy)), **edit}
    with pytest.raises(ValueError, match=match):
        build(d)


def _tensors(path):
    from safetensors.torch import load_file

    return load_file(str(path))


def test_sac_trains_checkpoints_its_buffer_and_resumes_bitwise(tmp_path):
    """A run resumed from its checkpoint at step 128 (every later file removed) ends with the uninterrupted run's
    weights, optimizers, entropy coefficient and replay buffer, bit for bit."""
    from ibvs_gym.rl.train import load_run, train

    cfg = small_config(total=256)
    run = train(cfg, 2, tmp_path / "a", progress_bar=False, tensorboard=False, argv=["test"])
    model, _ = load_run(run)
    assert isinstance(model, SAC) and isinstance(model.policy, ErrorGainSACPolicy)
    assert model.num_timesteps == 256 and model._n_updates > 0
    assert model.replay_buffer.pos == 256 // 8  # the buffer came back with the model
    final = _tensors(run / "checkpoints" / "step_256.safetensors")
    assert {"critic_adam.0.exp_avg", "ent_adam.0.exp_avg", "sac.log_ent_coef", "buffer.observations"} <= set(final)
    assert final["buffer.observations"].shape == (32, 8, model.observation_space.shape[0])
    # the same run stopped at its checkpoint of step 128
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
    curve = lambda r: (r / "learning_curve.csv").read_text().splitlines()  # noqa: E731
    assert [line.split(",")[2:] for line in curve(copy)] == [line.split(",")[2:] for line in curve(run)]


def test_a_ppo_checkpoint_does_not_load_into_a_sac_run(tmp_path):
    from ibvs_gym.rl.checkpoint import read_checkpoint, restore, save_checkpoint
    from ibvs_gym.rl.train import build_model, make_training_env

    ppo_cfg = config_from_dict("ibvs_gym/PointServo-v0", {"ppo": {"n_envs": 8, "n_steps": 8, "batch_size": 64}})
    ppo = build_model(ppo_cfg, 0, make_training_env(ppo_cfg), None)
    meta = save_checkpoint(tmp_path, ppo, [], 0.0)
    sac = build_model(small_config(), 0, make_training_env(small_config()), None)
    tensors, state = read_checkpoint(meta.with_suffix(".safetensors"), meta)
    with pytest.raises(ValueError, match="of a ppo run, the configuration trains sac"):
        restore(sac, tensors, state)


def test_a_shipped_sac_policy_acts_as_the_trained_model(tmp_path):
    from ibvs_gym.rl.train import load_run, predictor, train

    cfg = replace(small_config(total=128, frames=2), eval_every=10**6, checkpoint_every=10**6)
    run = train(cfg, 5, tmp_path / "runs", progress_bar=False, tensorboard=False)
    entry, shipped = ship_one(run, "sac_assumptions.yaml", tmp_path / "ck")
    assert entry["policy_class"] == "ErrorGainSACPolicy" and entry["algo"] == "sac_assumptions"
    model, cfg = load_run(run)
    env = PointServoVectorEnv(8)
    obs, _ = env.reset(seed=9)
    ours, theirs = shipped, predictor(model, cfg)  # both stack two frames
    for _ in range(3):
        a = ours.predict(obs, deterministic=True)[0]
        np.testing.assert_array_equal(a, theirs.predict(obs, deterministic=True)[0])
        obs = env.step(a)[0]
