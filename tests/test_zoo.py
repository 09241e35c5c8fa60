"""rl-zoo3: the zoo's model from ``-conf ibvs_gym.rl.zoo`` is the project's model, and its zip reads back."""

import argparse
import os
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from ibvs_gym.rl.config import load_config
from ibvs_gym.rl.train import build_model, make_training_env
from ibvs_gym.rl.zoo import CONFIG, hyperparams_from, load_zoo_policy, zoo_hyperparams

ROOT = Path(__file__).parent.parent
ENV = "ibvs_gym/PointServo-v0"


@pytest.fixture(scope="module", autouse=True)
def _gymnasium_time_limit_restored():
    """rl_zoo3 replaces gymnasium's TimeLimit when imported (rl_zoo3.gym_patches: no truncation on a
    terminal step at the horizon). Imported at collection it changed every other test's envs (a vector
    env against gym.make singles disagreed on such a step); so it is imported here, for this module's
    tests only, and gymnasium's own TimeLimit is put back after them."""
    import gymnasium.envs.registration as registration
    import gymnasium.wrappers as wrappers
    import gymnasium.wrappers.common as common

    saved = (wrappers.TimeLimit, common.TimeLimit)
    had = hasattr(registration, "TimeLimit")  # the patch adds it there
    import rl_zoo3.exp_manager  # noqa: F401  (applies the patch)

    yield
    wrappers.TimeLimit, common.TimeLimit = saved
    if not had:
        del registration.TimeLimit


def zoo_model(tmp_path, env_id=ENV):
    """The model rl-zoo3's train.py builds from the module config (its own preprocessing)."""
    from rl_zoo3.exp_manager import ExperimentManager

    manager = ExperimentManager(
        argparse.Namespace(),
        "ppo",
        env_id,
        str(tmp_path),
        config="ibvs_gym.rl.zoo",
        seed=0,
        eval_freq=-1,
        device="cpu",
        verbose=0,
    )
    model, _ = manager.setup_experiment()
    return model


def test_the_zoo_builds_the_project_model(tmp_path):
    """Every setting PPO, its policy and the reward normalization see, and the initial weights, equal
    those of ibvs_gym.rl.train.build_model on configs/ppo.yaml."""
    cfg = load_config(CONFIG, ENV)
    zoo = zoo_model(tmp_path)
    ours = build_model(cfg, 0, make_training_env(cfg), None)
    try:
        compare(zoo, ours)
    finally:  # the zoo's Monitor files
        zoo.get_env().close()
        ours.get_env().close()


def compare(zoo, ours):
    for name in (
        "n_steps",
        "batch_size",
        "n_epochs",
        "gamma",
        "gae_lambda",
        "ent_coef",
        "vf_coef",
        "max_grad_norm",
        "n_envs",
        "seed",
    ):
        assert getattr(zoo, name) == getattr(ours, name), name
    for progress in (1.0, 0.37, 0.0):
        assert zoo.lr_schedule(progress) == pytest.approx(ours.lr_schedule(progress), rel=1e-12)
        assert zoo.clip_range(progress) == ours.clip_range(progress)
    assert zoo.learning_rate == pytest.approx(5.0e-4) or callable(zoo.learning_rate)
    assert type(zoo.policy) is type(ours.policy)
    zp, op = zoo.policy._get_constructor_parameters(), ours.policy._get_constructor_parameters()
    assert {k: v for k, v in zp.items() if k != "lr_schedule"} == {k: v for k, v in op.items() if k != "lr_schedule"}
    zs, os_ = zoo.policy.state_dict(), ours.policy.state_dict()
    assert zs.keys() == os_.keys()
    for k in zs:
        assert torch.equal(zs[k], os_[k]), k
    zn, on = zoo.get_vec_normalize_env(), ours.get_vec_normalize_env()
    assert isinstance(zn, VecNormalize) and isinstance(on, VecNormalize)
    for name in ("norm_obs", "norm_reward", "gamma", "clip_reward", "clip_obs", "epsilon"):
        assert getattr(zn, name) == getattr(on, name), name
    assert zn.observation_space == on.observation_space and zn.action_space == on.action_space


def test_zoo_hyperparams_follow_the_config_and_refuse_what_the_zoo_cannot_do():
    cfg = load_config(CONFIG, ENV)
    assert set(hyperparams_from(CONFIG)) == {ENV, "ibvs_gym/PointTracking-v0", "ibvs_gym/ArmServo-v0"}
    const = zoo_hyperparams(replace(cfg, ppo=replace(cfg.ppo, learning_rate_schedule="constant")))
    assert const["learning_rate"] == cfg.ppo.learning_rate
    assert zoo_hyperparams(replace(cfg, ppo=replace(cfg.ppo, normalize_reward=False)))["normalize"] is False
    assert zoo_hyperparams(replace(cfg, env_kwargs={"tier": "noisy"}))["env_kwargs"] == {"tier": "noisy"}
    with pytest.raises(ValueError, match=r"cfg.tiers"):
        zoo_hyperparams(load_config(ROOT / "configs" / "ppo_separating.yaml", ENV))
    with pytest.raises(ValueError, match=r"cfg.residual"):
        zoo_hyperparams(load_config(ROOT / "configs" / "residual_ppo.yaml", ENV))
    sluggish = load_config(ROOT / "configs" / "dagger_sluggish.yaml", ENV)
    with pytest.raises(ValueError, match=r"cfg\.imitation"):
        zoo_hyperparams(replace(sluggish, tiers={}))


def test_load_zoo_policy_refuses_other_files(tmp_path):
    cfg = load_config(CONFIG, ENV)
    (tmp_path / "x.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"path: .* not an SB3 model zip"):
        load_zoo_policy(tmp_path / "x.zip", cfg)
    small = replace(cfg, ppo=replace(cfg.ppo, net_arch=(32, 32), n_envs=8, batch_size=256))
    model = build_model(small, 0, make_training_env(small), None)
    model.save(tmp_path / "small.zip")
    with pytest.raises(ValueError, match="do not match the network"):
        load_zoo_policy(tmp_path / "small.zip", cfg)


@pytest.mark.slow
def test_rl_zoo3_trains_from_the_module_config_and_its_zip_reads_back(tmp_path):
    """The README's command (shortened, fewer envs) trains; the weights-only reader acts as SB3's own load."""
    cmd = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        "--algo",
        "ppo",
        "--env",
        ENV,
        "--gym-packages",
        "ibvs_gym",
        "-conf",
        "ibvs_gym.rl.zoo",
        "--seed",
        "0",
        "--num-threads",
        "1",
        "--device",
        "cpu",
        "-f",
        str(tmp_path),
        "-n",
        "4096",
        "-params",
        "n_envs:8",
        "batch_size:256",
        "--eval-freq",
        "-1",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path, env={**os.environ})
    assert out.returncode == 0, out.stderr[-2000:]
    (path,) = tmp_path.rglob("ibvs_gym-PointServo-v0.zip")
    policy = load_zoo_policy(path, load_config(CONFIG, ENV))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trusted = PPO.load(path, device="cpu")  # our own file, just made: unpickling it is safe here
    env = gym.make(ENV)
    obs = np.stack([env.reset(seed=s)[0] for s in range(16)])
    assert np.array_equal(policy.predict(obs, deterministic=True)[0], trusted.predict(obs, deterministic=True)[0])


def test_load_zoo_policy_checks_the_declared_size_before_inflating(tmp_path, monkeypatch):
    """A 300 KB zip whose policy.pth inflates to 300 MB is refused from its declared size: nothing is
    inflated (ZipFile.read is never called); a weights file with NaN is refused at load time."""
    import zipfile

    cfg = load_config(CONFIG, ENV)
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as z:
        with z.open("policy.pth", "w", force_zip64=True) as f:
            chunk = bytes(1 << 20)
            for _ in range(300):
                f.write(chunk)
    assert bomb.stat().st_size < 400_000
    read = []
    original = zipfile.ZipFile.read
    monkeypatch.setattr(zipfile.ZipFile, "read", lambda self, name, pwd=None: read.append(name) or original(self, name))
    with pytest.raises(ValueError, match=r"declares 314,572,800 bytes"):
        load_zoo_policy(bomb, cfg)
    assert not read
    monkeypatch.undo()
    small = replace(cfg, ppo=replace(cfg.ppo, n_envs=8, batch_size=256))  # the same network, fewer envs
    model = build_model(small, 0, make_training_env(small), None)
    with torch.no_grad():
        model.policy.action_net.weight[0, 0] = float("nan")
    model.save(tmp_path / "nan.zip")
    with pytest.raises(ValueError, match=r"'action_net\.weight' holds NaN"):
        load_zoo_policy(tmp_path / "nan.zip", cfg)
