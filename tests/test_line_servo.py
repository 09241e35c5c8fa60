"""LineServo-v0: PointServo's task observed through the target's edges as image lines."""

import gymnasium as gym
import numpy as np
import pytest
from vector_check import assert_registered_vector_equals_singles, check_env_both, finish_episodes

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.features.lines import line_features, plane_in_camera
from ibvs_gym.policies import LineIBVSPolicy

ENV = "ibvs_gym/LineServo-v0"


def test_checkers_and_determinism():
    check_env_both(ENV)
    runs = []
    for _ in range(2):
        env = gym.make(ENV, tier="noisy")
        obs, _ = env.reset(seed=3)
        out = [obs]
        for a in np.random.default_rng(0).uniform(-0.2, 0.2, (20, 6)).astype(np.float32):
            out.append(env.step(a)[0])
        runs.append(np.array(out))
    np.testing.assert_array_equal(*runs)


def test_observation_is_the_edges_of_the_projected_target_and_its_plane():
    """Noise-free: the lines equal line_features of the true projected corners (consecutive pairs), the
    plane the target's plane z_o = 0 in the camera frame, the desired blocks those at the desired pose."""
    env = gym.make(ENV)
    u = env.unwrapped
    obs, _ = env.reset(seed=11)
    for _ in range(5):
        xy = u.config.camera.normalize(u.core.true_pixels(0))
        b = u.lines.split(obs)
        np.testing.assert_allclose(b["lines"], line_features(xy, np.roll(xy, -1, axis=0)), atol=2e-6)
        np.testing.assert_allclose(b["plane"], plane_in_camera(u.core.T_c_o()[0]), atol=2e-5)
        np.testing.assert_allclose(b["plane_star"], plane_in_camera(u.config.T_cd_o), atol=1e-6)
        np.testing.assert_array_equal(b["visible"], 1.0)
        obs = env.step(np.full(6, 0.1, dtype=np.float32))[0]


def test_vector_env_equals_single_envs():
    assert_registered_vector_equals_singles(ENV, 3, 7, 50, np.random.default_rng(1), 0.5, max_episode_steps=20)


def test_line_ibvs_is_the_least_squares_law_and_converges_on_nominal():
    """The policy's twist against numpy's pinv of the mean interaction matrix (written here from the
    formula of Espiau et al.), and 50 nominal episodes converge (measured 100 %, 112-119 steps)."""
    env = gym.make_vec(ENV, num_envs=50, vectorization_mode="vector_entry_point")
    policy = LineIBVSPolicy.from_env(env, "mean", 0.5)
    obs, _ = env.reset(seed=1000)
    b = policy.lines.split(obs[0].astype(np.float64))

    def L(lines, plane):
        rows = []
        for rho, theta in lines:
            A, B, C, D = plane
            c, s = np.cos(theta), np.sin(theta)
            lr, lt = (A * rho * c + B * rho * s + C) / D, (A * s - B * c) / D
            rows += [[lr * c, lr * s, -lr * rho, (1 + rho**2) * s, -(1 + rho**2) * c, 0],
                     [lt * c, lt * s, -lt * rho, -rho * c, -rho * s, -1]]  # fmt: skip
        return np.array(rows)

    s, s_star = b["lines"], b["lines_star"]
    flip = np.abs((s[:, 1] - s_star[:, 1] + np.pi) % (2 * np.pi) - np.pi) > np.pi / 2
    s = np.where(flip[:, None], np.c_[-s[:, 0], s[:, 1] + np.pi], s)
    s[:, 1] = (s[:, 1] + np.pi) % (2 * np.pi) - np.pi
    e = np.c_[s[:, 0] - s_star[:, 0], (s[:, 1] - s_star[:, 1] + np.pi) % (2 * np.pi) - np.pi].ravel()
    twist = -0.5 * np.linalg.pinv((L(s, b["plane"]) + L(s_star, b["plane_star"])) / 2) @ e
    twist /= max(np.abs(twist[:3]).max() / 1.0, np.abs(twist[3:]).max() / (np.pi / 2), 1.0)
    np.testing.assert_allclose(policy.predict(obs[0])[0], np.clip(twist / policy.limits, -1, 1), atol=1e-6)
    policy = LineIBVSPolicy.from_env(env, "mean", 1.0)
    done, success = finish_episodes(env, policy, obs)
    assert done.all() and success.mean() >= 0.98, success.mean()


def test_bad_input_is_refused_by_name():
    env = gym.make(ENV)
    policy = LineIBVSPolicy.from_env(env)
    with pytest.raises(ValueError, match=r"^observation must have shape \(34,\)"):
        policy.predict(np.zeros(33))
    with pytest.raises(ValueError, match=r"^observation must be finite"):
        policy.predict(np.full(34, np.nan))
    with pytest.raises(ValueError, match=r"^interaction must be one of"):
        LineIBVSPolicy.from_env(env, "median")
    with pytest.raises(TypeError, match=r"^env must be a LineServo env"):
        LineIBVSPolicy.from_env(gym.make("ibvs_gym/PointServo-v0"))
