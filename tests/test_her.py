"""SAC with HER on PointServoGoal-v0: the batched goal env against the single one, the extractor's goal,
training that resumes bitwise (the HER buffer's episodes included), shipping."""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import HerReplayBuffer
from vector_check import ship_one

from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
from ibvs_gym.rl.config import config_from_dict
from ibvs_gym.rl.goal import GOAL_ENV, GoalErrorExtractor, GoalPredictor, GoalVecEnv, goal_spaces

ROOT = Path(__file__).parent.parent
SMALL = {
    "n_envs": 4,
    "buffer_size": 4096,
    "learning_starts": 256,  # past the first episodes' end (HER samples whole episodes; random actions fail fast)
    "batch_size": 32,
    "gradient_steps": 1,
    "net_arch": [32, 32],
    "her_goals": 4,
    "normalize_reward": False,
}


def small_config(total=768, **sac):
    return config_from_dict(
        GOAL_ENV,
        {
            "total_timesteps": total,
            "eval_every": 384,
            "eval_episodes": 4,
            "checkpoint_every": 384,
            "sac": {**SMALL, **sac},
        },
    )


def test_the_batched_goal_env_is_point_servo_goal_stepped_alone():
    """Each row of GoalVecEnv (observation, goals, sparse reward, terminal observation) against
    PointServoGoalEnv stepped with the same seed and actions."""
    n, seed = 3, 11
    kwargs = {"tier": "noisy", "max_episode_steps": 12}
    base = PointServoVectorEnv(n, **kwargs)
    cam = base.config.camera
    venv = GoalVecEnv(SB3VecEnvAdapter(base), cam.fx, cam.fy, base.config.success_tolerance_px)
    venv.seed(seed)
    singles = [gym.make(GOAL_ENV, **kwargs).unwrapped for _ in range(n)]
    obs = venv.reset()
    ref = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(30):
        for i in range(n):
            for key in ("observation", "achieved_goal", "desired_goal"):
                np.testing.assert_allclose(obs[key][i], ref[i][key], atol=1e-6, err_msg=key)
        actions = rng.uniform(-0.5, 0.5, (n, 6)).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        for i, e in enumerate(singles):
            o, r, te, tr, _ = e.step(actions[i])
            assert rewards[i] == r and dones[i] == (te or tr)
            if dones[i]:
                ended += 1
                for key in o:
                    np.testing.assert_allclose(infos[i]["terminal_observation"][key], o[key], atol=1e-6)
            ref[i] = o
        if dones.any():
            break
    assert ended > 0
    # the sparse reward on relabelled goals: 0 at the achieved goal itself, -1 two tolerances away
    g = obs["achieved_goal"]
    assert (venv.env_method("compute_reward", g, g, None, indices=[0])[0] == 0).all()
    far = g + 2 * base.config.success_tolerance_px / cam.fx
    assert (venv.compute_reward(g, far) == -1).all()


def test_the_extractor_takes_the_desired_goal_as_the_goal():
    """A relabelled goal replaces the observation's s*: the features are those of the flat observation with
    that s* written in (FeatureErrorExtractor's, computed here on the edited observation)."""
    from ibvs_gym.rl.features import FeatureErrorExtractor

    box = PointServoVectorEnv(1).single_observation_space
    ext, flat = GoalErrorExtractor(goal_spaces(box)), FeatureErrorExtractor(box)
    obs, _ = PointServoVectorEnv(5).reset(seed=2)
    n2 = 8
    goal = obs[:, :n2] + 0.01  # a goal other than the observation's s*
    edited = obs.copy()
    edited[:, n2 : 2 * n2] = goal
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    got = ext({"observation": t(obs), "achieved_goal": t(obs[:, :n2]), "desired_goal": t(goal)})
    torch.testing.assert_close(got, flat(t(edited)))
    assert not torch.allclose(got, flat(t(obs)))


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"env_id": "ibvs_gym/PointServo-v0"}, "sac.her_goals > 0 trains on"),
        ({"sac": {**SMALL, "her_goals": 0}}, "sac.her_goals > 0 trains on"),
        ({"sac": {**SMALL, "normalize_reward": True}}, "give frames 1 and normalize_reward false"),
        ({"residual": True}, "residual with sac.her_goals"),
    ],
)
def test_her_configs_are_checked(data, match):
    d = {"total_timesteps": 1000, "sac": SMALL, **data}
    env_id = d.pop("env_id", GOAL_ENV)
    with pytest.raises(ValueError, match=match):
        config_from_dict(env_id, d)


def _tensors(path):
    from safetensors.torch import load_file

    return load_file(str(path))


def test_sac_with_her_trains_and_resumes_bitwise(tmp_path):
    from ibvs_gym.rl.train import load_run, train

    cfg = small_config()
    run = train(cfg, 1, tmp_path / "a", progress_bar=False, tensorboard=False, argv=["test"])
    model, _ = load_run(run)
    assert isinstance(model.replay_buffer, HerReplayBuffer) and model._n_updates > 0
    buf = model.replay_buffer
    assert (buf.ep_length > 0).any()  # whole episodes to relabel
    # the restart point at step 384 reset the envs: every row's episode ends there (its hindsight goals are
    # its own episode's), the transition before it the last of its episode
    last = 384 // 4 - 1
    np.testing.assert_array_equal(buf.ep_start[last] + buf.ep_length[last], last + 1)
    final = _tensors(run / "checkpoints" / "step_768.safetensors")
    assert {"buffer.observations.desired_goal", "buffer.ep_length", "her._current_ep_start"} <= set(final)
    copy = tmp_path / "b" / run.name
    shutil.copytree(run, copy)
    for suffix in (".safetensors", ".json"):
        (copy / "checkpoints" / f"step_768{suffix}").unlink()
    (copy / "checkpoints" / "last.json").write_text(
        json.dumps({"step": 384, "weights": "step_384.safetensors", "state": "step_384.json"})
    )
    assert train(cfg, 1, tmp_path / "b", resume=copy, progress_bar=False, tensorboard=False) == copy
    resumed = _tensors(copy / "checkpoints" / "step_768.safetensors")
    assert set(resumed) == set(final)
    for k in final:
        assert torch.equal(resumed[k], final[k]), k


def test_a_shipped_her_policy_acts_on_point_servo_as_the_trained_model(tmp_path):
    from ibvs_gym.rl.shipped import check_env
    from ibvs_gym.rl.train import load_run, predictor, train

    cfg = replace(small_config(total=512), eval_every=10**6, checkpoint_every=10**6)
    run = train(cfg, 5, tmp_path / "runs", progress_bar=False, tensorboard=False)
    entry, shipped = ship_one(run, "sac_her.yaml", tmp_path / "ck")
    assert entry["env_id"] == GOAL_ENV and entry["policy_class"] == "ErrorGainSACPolicy"
    assert isinstance(shipped, GoalPredictor) and shipped.observation_shape == (34,)
    check_env(shipped, gym.make("ibvs_gym/PointServo-v0"))  # it reads PointServo's observation
    model, cfg = load_run(run)
    obs, _ = PointServoVectorEnv(8).reset(seed=9)
    np.testing.assert_array_equal(
        shipped.predict(obs, deterministic=True)[0], predictor(model, cfg).predict(obs, deterministic=True)[0]
    )
