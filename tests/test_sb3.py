"""stable-baselines3 on the environments: the VecEnv adapter, PPO, and SAC with HER on the Goal env."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC, HerReplayBuffer
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecMonitor

import ibvs_gym  # noqa: F401
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
from ibvs_gym.policies import IBVSPolicy

torch.set_num_threads(1)


def test_adapter_follows_the_vecenv_conventions():
    venv = SB3VecEnvAdapter(PointServoVectorEnv(8, max_episode_steps=20))
    venv.seed(5)
    obs = venv.reset()
    assert obs.shape == (8, 34)
    rng = np.random.default_rng(0)
    saw_truncation = saw_termination = False
    for _ in range(60):
        obs, rewards, dones, infos = venv.step(rng.uniform(-1, 1, (8, 6)).astype(np.float32))
        assert rewards.dtype == np.float32 and len(infos) == 8
        for i in np.flatnonzero(dones):
            assert infos[i]["terminal_observation"].shape == (34,)
            saw_truncation |= infos[i]["TimeLimit.truncated"]
            saw_termination |= not infos[i]["TimeLimit.truncated"]
            # the returned observation is already the next episode's first
            assert not np.array_equal(obs[i], infos[i]["terminal_observation"])
    assert saw_truncation and saw_termination


def test_adapter_seeds_reproduce():
    a, b = (SB3VecEnvAdapter(PointServoVectorEnv(4)) for _ in range(2))
    a.seed(11)
    b.seed(11)
    np.testing.assert_array_equal(a.reset(), b.reset())


def test_ibvs_policy_through_evaluate_policy():
    venv = VecMonitor(SB3VecEnvAdapter(PointServoVectorEnv(16)))
    policy = IBVSPolicy(venv.observation_space, venv.action_space, "current", max_linear=1.0, max_angular=np.pi / 2)
    mean_reward, _ = evaluate_policy(policy, venv, n_eval_episodes=32, deterministic=True)
    assert mean_reward > 10.0  # a success bonus of 10 plus the progress term


def test_ppo_trains_on_the_native_vector_env():
    venv = VecMonitor(SB3VecEnvAdapter(PointServoVectorEnv(16)))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=256, n_epochs=2, seed=0, device="cpu")
    model.learn(2048)
    assert model.num_timesteps >= 2048


@pytest.mark.slow
def test_sac_with_her_trains_on_the_goal_env():
    env = gym.make("ibvs_gym/PointServoGoal-v0")
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=300,
        batch_size=64,
        seed=0,
        device="cpu",
    )
    model.learn(800)
    assert model.replay_buffer.size() > 0
