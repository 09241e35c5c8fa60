"""Multi-camera (stereo) IBVS: the stacked matrix against finite differences of both cameras'
projections (numpy + scipy expm), the stereo env against the right camera's projection, and the
oracle of the issue: on `noisy` (20 % depth bias) stereo IBVS beats monocular IBVS current."""

import gymnasium as gym
import numpy as np
import pytest
from expm_reference import hat
from scipy.linalg import expm
from vector_check import assert_registered_vector_equals_singles, check_env_both, finish_episodes

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.features.stereo import stacked_interaction_matrix, stereo_depth
from ibvs_gym.policies import IBVSPolicy, StereoIBVSPolicy

SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
ENV = "ibvs_gym/StereoServo-v0"


def views(T_b_o, T_b_c):
    """Each camera's normalized points and depths, the target at T_b_o in the body frame."""
    out = []
    for T in T_b_c:
        P = (np.linalg.inv(T) @ T_b_o @ np.c_[SQUARE, np.ones(4)].T).T[:, :3]
        out.append((P[:, :2] / P[:, 2:], P[:, 2]))
    return out


def test_stacked_matrix_is_the_finite_difference_of_both_projections(rng):
    """Two cameras (a 0.1 m stereo pair and a third camera turned 20 deg), the body moving by a twist
    in its own frame: each column of the stacked L against central differences (relative 1e-6)."""
    T_b_c = [np.eye(4), np.eye(4), expm(hat(np.r_[0.05, -0.02, 0.0, 0.0, np.radians(20), 0.0]))]
    T_b_c[1][0, 3] = 0.1
    h = 1e-6
    for _ in range(20):
        T_b_o = expm(hat(np.r_[rng.uniform(-0.1, 0.1, 2), 0.0, rng.uniform(-0.3, 0.3, 3)]))
        T_b_o[2, 3] += rng.uniform(0.6, 1.2)
        v = views(T_b_o, T_b_c)
        L = stacked_interaction_matrix([x for x, _ in v], [z for _, z in v], [np.linalg.inv(T) for T in T_b_c])
        for k in range(6):
            xi = np.zeros(6)
            xi[k] = h
            plus = views(np.linalg.inv(expm(hat(xi))) @ T_b_o, T_b_c)
            minus = views(np.linalg.inv(expm(hat(-xi))) @ T_b_o, T_b_c)
            fd = np.concatenate([(p[0] - m[0]).ravel() for p, m in zip(plus, minus, strict=True)]) / (2 * h)
            np.testing.assert_allclose(L[:, k], fd, atol=1e-6 * np.abs(L).max())


def test_disparity_gives_the_depth_and_the_env_the_right_camera():
    env = gym.make(ENV)
    u = env.unwrapped
    obs, _ = env.reset(seed=3)
    b = u.stereo.split(obs.astype(np.float64))
    T = u.core.T_c_o()[0]
    P = SQUARE @ T[:3, :3].T + T[:3, 3]
    P_r = P - [0.1, 0.0, 0.0]
    np.testing.assert_allclose(b["xy_r"], P_r[:, :2] / P_r[:, 2:], atol=1e-6)
    np.testing.assert_allclose(stereo_depth(b["xy"], b["xy_r"], 0.1), P[:, 2], rtol=1e-4)
    np.testing.assert_allclose(StereoIBVSPolicy.from_env(env).depths(b["xy"], b["xy_r"]), P[:, 2], rtol=1e-4)
    with pytest.raises(ValueError, match="disparity"):
        stereo_depth(b["xy_r"], b["xy"], 0.1)


def test_checkers_determinism_vector_equals_single_and_bad_input():
    check_env_both(ENV)
    assert_registered_vector_equals_singles(
        ENV, 3, 11, 45, np.random.default_rng(5), 0.5, max_episode_steps=20, tier="noisy"
    )
    with pytest.raises(ValueError, match=r"^baseline"):
        gym.make(ENV, baseline=0.0)
    with pytest.raises(ValueError, match=r"^autoreset_mode"):
        gym.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="SameStep")


def run(env, policy, n):
    return finish_episodes(env, policy, env.reset(seed=4_000_000)[0])[1].mean()


def test_stereo_ibvs_ignores_the_depth_estimates_and_beats_monocular_ibvs_on_noisy():
    """On `noisy` (20 % depth bias, pixel noise, latency, intrinsics error): stereo IBVS current (gain 4)
    against monocular IBVS current at its best gain of {1, 4, 12}, 100 episodes each (measured on 200:
    100 % against 60 %); the stereo actions do not change when the depth blocks do."""
    n = 100
    stereo = gym.make_vec(ENV, num_envs=n, vectorization_mode="vector_entry_point", tier="noisy")
    policy = StereoIBVSPolicy.from_env(stereo, "current", 4.0)
    obs, _ = stereo.reset(seed=0)
    other = obs.copy()
    k = policy.stereo.n
    other[:, 4 * k : 6 * k] = np.random.default_rng(1).uniform(0.1, 9.0, (n, 2 * k))
    np.testing.assert_array_equal(policy.predict(obs)[0], policy.predict(other)[0])
    mono = gym.make_vec("ibvs_gym/PointServo-v0", num_envs=n, vectorization_mode="vector_entry_point", tier="noisy")
    best_mono = max(run(mono, IBVSPolicy.from_env(mono, "current", g), n) for g in (1.0, 4.0, 12.0))
    assert run(stereo, policy, n) >= best_mono + 0.25, best_mono
