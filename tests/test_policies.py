"""The baseline policies in the env: nominal success, the large-rotation behaviours, SB3 plumbing."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.stats import binomtest

import ibvs_gym  # noqa: F401 - registers the envs
from ibvs_gym.controllers import AdaptiveGain
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.policies import IBVSPolicy, PBVSPolicy


def run_episodes(venv, policy, seed=10_000):
    """One episode per sub-env; per-episode success, final info and the extremes of the trajectory."""
    obs, info = venv.reset(seed=seed)
    n = venv.num_envs
    done = np.zeros(n, bool)
    out = {"success": np.zeros(n, bool), "reason": np.empty(n, object), "steps": np.zeros(n, int)}
    depth0 = info["depth"].copy()
    dmax, dmin, disp = depth0.copy(), depth0.copy(), np.zeros(n)
    while not done.all():
        obs, _, te, tr, info = venv.step(policy.predict(obs)[0])
        live = ~done
        dmax[live] = np.maximum(dmax[live], info["depth"][live])
        dmin[live] = np.minimum(dmin[live], info["depth"][live])
        disp[live] = np.maximum(disp[live], info["camera_displacement"][live])
        new = (te | tr) & live
        out["success"][new] = info["is_success"][new]
        out["reason"][new] = info["failure_reason"][new]
        out["steps"][new] = info["step"][new]
        done |= new
    out.update(depth0=depth0, dmax=dmax, dmin=dmin, disp=disp)
    return out


def test_ibvs_current_succeeds_on_nominal():
    venv = PointServoVectorEnv(1000, tier="nominal")
    res = run_episodes(venv, IBVSPolicy.from_env(venv, "current"))
    assert res["success"].mean() >= 0.99
    assert binomtest(int(res["success"].sum()), 1000).proportion_ci(method="wilson").low > 0.98


def test_large_rotation_shows_retreat_forward_motion_and_pure_rotation():
    venv = PointServoVectorEnv(200, tier="large_rotation")
    current = run_episodes(venv, IBVSPolicy.from_env(venv, "current"))
    desired = run_episodes(venv, IBVSPolicy.from_env(venv, "desired"))
    mean = run_episodes(venv, IBVSPolicy.from_env(venv, "mean"))
    # L current retreats: the depth grows well past its start, often until "too_far"
    assert np.median(current["dmax"] / current["depth0"]) > 1.5
    assert (current["reason"] == "too_far").sum() > 10
    # L desired moves forward: the depth falls below its start, and it often loses the target
    assert np.median(desired["dmin"] / desired["depth0"]) < 0.8
    assert desired["success"].mean() < 0.2
    # the mean law turns in place: little camera motion, and it succeeds
    assert np.median(mean["disp"]) < 0.15 < np.median(current["disp"])
    assert mean["success"].mean() > 0.95
    assert np.median(mean["dmax"] / mean["depth0"]) < 1.1


@pytest.mark.parametrize("env_id", ["ibvs_gym/PointServo-v0", "ibvs_gym/PointServoGoal-v0"])
def test_policies_work_on_single_envs_and_every_option(env_id):
    env = gym.make(env_id)
    policies = [
        IBVSPolicy.from_env(env, "current"),
        IBVSPolicy.from_env(env, "desired"),
        IBVSPolicy.from_env(env, "mean"),
        IBVSPolicy.from_env(env, "mpj"),
        IBVSPolicy.from_env(env, "current", AdaptiveGain(4.0, 0.4, 30.0)),
        IBVSPolicy.from_env(env, "current", 1.0, continuous_start=4.0),
        IBVSPolicy.from_env(env, "current", 1.0, damping=0.05),
        PBVSPolicy.from_env(env, translation="camera"),
        PBVSPolicy.from_env(env, translation="object"),
    ]
    for policy in policies:
        obs, _ = env.reset(seed=3)
        for _ in range(250):
            action, state = policy.predict(obs, episode_start=np.array([False]))
            assert action.shape == (6,) and action.dtype == np.float32 and state is None
            assert np.abs(action).max() <= 1.0
            obs, _, te, tr, info = env.step(action)
            if te or tr:
                break
        assert info["is_success"], (policy, info)


def test_policy_action_keeps_the_twist_direction():
    venv = PointServoVectorEnv(64, tier="nominal")
    obs, _ = venv.reset(seed=0)
    policy = IBVSPolicy.from_env(venv, "current", gain=50.0)
    action, _ = policy.predict(obs)
    twist = policy.controller.control(*_split(policy, obs))
    ratio = action / (twist / policy.limits)
    np.testing.assert_allclose(ratio, ratio[:, :1] * np.ones((1, 6)), rtol=1e-5)
    assert np.allclose(np.abs(action).max(axis=1), 1.0)  # a gain of 50 saturates


def _split(policy, obs):
    return policy.inputs(obs)


def test_policy_rejects_bad_input():
    venv = PointServoVectorEnv(2)
    spaces_ = (venv.single_observation_space, venv.single_action_space)
    lim = {"max_linear": 1.0, "max_angular": 1.0}
    with pytest.raises(ValueError, match=r"^observation_space"):
        IBVSPolicy(gym.spaces.Box(-1, 1, (10,)), venv.single_action_space, **lim)
    with pytest.raises(ValueError, match=r"^interaction"):
        IBVSPolicy(*spaces_, "bogus", **lim)
    with pytest.raises(ValueError, match=r"^observation must be finite"):
        IBVSPolicy(*spaces_, **lim).predict(np.full((2, 34), np.nan, np.float32))
    # built from spaces alone the env's limits are unknown: they must be given
    with pytest.raises(TypeError, match="max_linear"):
        IBVSPolicy(*spaces_)
    with pytest.raises(TypeError, match="max_linear"):
        PBVSPolicy(*spaces_, venv.config.object_points)
    # the continuous start keeps time: built from spaces it must be told the env's period (no 0.04 assumed)
    with pytest.raises(ValueError, match=r"^dt: the continuous start keeps time"):
        IBVSPolicy(*spaces_, continuous_start=4.0, **lim)
    assert IBVSPolicy(*spaces_, **lim).dt is None
    assert IBVSPolicy.from_env(PointServoVectorEnv(1, dt=0.02), continuous_start=4.0).dt == 0.02


@pytest.mark.parametrize("mode", ["sync", "vector_entry_point"])
def test_from_env_reads_the_limits_of_any_vector_env(mode):
    """gym.make_vec in both modes: the policy takes the env's limits (here a quarter of the default),
    and acts as the same policy built from one of its sub-envs."""
    venv = gym.make_vec("ibvs_gym/PointServo-v0", num_envs=3, vectorization_mode=mode, max_linear=0.25)
    policy = IBVSPolicy.from_env(venv)
    np.testing.assert_array_equal(policy.limits[:3], [0.25, 0.25, 0.25])
    single = IBVSPolicy.from_env(gym.make("ibvs_gym/PointServo-v0", max_linear=0.25))
    obs, _ = venv.reset(seed=4)
    np.testing.assert_array_equal(policy.predict(obs)[0], single.predict(obs)[0])
    pbvs = PBVSPolicy.from_env(venv)
    assert pbvs.predict(obs)[0].shape == (3, 6)
    venv.close()
    with pytest.raises(TypeError, match="ibvs_gym env"):
        IBVSPolicy.from_env(gym.make("CartPole-v1"))
