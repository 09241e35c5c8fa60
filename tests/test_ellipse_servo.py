"""EllipseServo-v0: the target points carry circles, observed as image ellipses."""

import gymnasium as gym
import numpy as np
import pytest
from vector_check import assert_registered_vector_equals_singles, check_env_both, finish_episodes

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.features.ellipses import circle_ellipse
from ibvs_gym.policies import EllipseIBVSPolicy

ENV = "ibvs_gym/EllipseServo-v0"


def test_checkers_determinism_and_vector_equals_single():
    check_env_both(ENV)
    assert_registered_vector_equals_singles(
        ENV, 3, 13, 45, np.random.default_rng(6), 0.5, max_episode_steps=20, tier="noisy"
    )
    with pytest.raises(ValueError, match=r"^radius"):
        gym.make(ENV, radius=0.0)


def test_observation_is_the_image_of_each_circle():
    env = gym.make(ENV)
    u = env.unwrapped
    obs, _ = env.reset(seed=17)
    for _ in range(4):
        b = u.ellipses.split(obs.astype(np.float64))
        T = u.core.T_c_o()[0]
        for i, p in enumerate(u.config.object_points):
            Ti = T.copy()
            Ti[:3, 3] += T[:3, :3] @ p
            np.testing.assert_allclose(b["ellipses"][i], circle_ellipse(Ti, 0.02), rtol=1e-5, atol=1e-7)
            Ts = u.config.T_cd_o.copy()
            Ts[:3, 3] += Ts[:3, :3] @ p
            np.testing.assert_allclose(b["ellipses_star"][i], circle_ellipse(Ts, 0.02), rtol=1e-5, atol=1e-7)
        obs = env.step(np.full(6, 0.1, dtype=np.float32))[0]


def test_ellipse_ibvs_converges_on_nominal():
    """50 nominal episodes at gain 4 (measured 100 %, 29 steps)."""
    env = gym.make_vec(ENV, num_envs=50, vectorization_mode="vector_entry_point")
    policy = EllipseIBVSPolicy.from_env(env, "current", 4.0)
    obs, _ = env.reset(seed=1000)
    done, success = finish_episodes(env, policy, obs)
    assert done.all() and success.mean() >= 0.98, success.mean()
    with pytest.raises(TypeError, match=r"^env must be a EllipseServo env"):
        EllipseIBVSPolicy.from_env(gym.make("ibvs_gym/PointServo-v0"))
