"""MomentServo-v0: PointServo's task observed through the image moments of the target's region."""

import gymnasium as gym
import numpy as np
import pytest
from vector_check import assert_registered_vector_equals_singles, check_env_both, finish_episodes

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.envs.moment_servo import PQ
from ibvs_gym.features.lines import plane_in_camera
from ibvs_gym.features.moments import (
    inverse_depth_plane,
    moment_features,
    moment_features_interaction_matrix,
    polygon_moments,
)
from ibvs_gym.policies import MomentIBVSPolicy

ENV = "ibvs_gym/MomentServo-v0"


def test_checkers_and_determinism():
    check_env_both(ENV)
    runs = []
    for _ in range(2):
        env = gym.make(ENV, tier="noisy")
        out = [env.reset(seed=5)[0]]
        for a in np.random.default_rng(2).uniform(-0.2, 0.2, (20, 6)).astype(np.float32):
            out.append(env.step(a)[0])
        runs.append(np.array(out))
    np.testing.assert_array_equal(*runs)


def test_observation_is_the_moments_of_the_projected_rectangle():
    """Noise-free: the moments and features equal those of the true projected corners (float32), the
    plane the target's, the desired features (0, 0, Z*, 0, 0, 0) at the parallel desired pose."""
    env = gym.make(ENV)
    u = env.unwrapped
    obs, _ = env.reset(seed=21)
    z_star = u.config.T_cd_o[2, 3]
    xy_star = u.config.camera.normalize(u.core.uv_star)
    a_star = polygon_moments(xy_star, 0)[0, 0]
    for _ in range(5):
        b = u.moments.split(obs)
        xy = u.config.camera.normalize(u.core.true_pixels(0))
        M = polygon_moments(xy, 4)
        np.testing.assert_allclose(b["moments"], [M[p, q] for p, q in PQ], rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(b["features"], moment_features(M, a_star, z_star), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(b["features_star"], [0, 0, z_star, 0, 0, 0], atol=1e-6)
        np.testing.assert_allclose(b["plane"], plane_in_camera(u.core.T_c_o()[0]), atol=2e-5)
        obs = env.step(np.full(6, 0.1, dtype=np.float32))[0]


def test_the_kept_desired_values_are_those_computed_afresh():
    """On noisy (the desired blocks change at each reset, with the believed intrinsics), every step's
    observation equals a new MomentObservation's (no kept values) of the same point observations."""
    from ibvs_gym.envs.moment_servo import MomentObservation

    venv = gym.make_vec(ENV, num_envs=4, vectorization_mode="vector_entry_point", max_episode_steps=5, tier="noisy")
    obs, _ = venv.reset(seed=2)
    rng, changed = np.random.default_rng(0), 0
    for _ in range(30):
        before = obs[:, venv.moments.slices["features_star"]]
        obs, *_ = venv.step(rng.uniform(-0.3, 0.3, (4, 6)).astype(np.float32))
        np.testing.assert_array_equal(obs, MomentObservation(venv.config).observe(venv.core))
        changed += int((obs[:, venv.moments.slices["features_star"]] != before).any(axis=1).sum())
    assert changed >= 8  # rows did reset with new desired values


@pytest.mark.parametrize("tier", ["nominal", "noisy"])
def test_vector_env_equals_single_envs(tier):
    """Also on noisy, whose believed intrinsics change the desired blocks at each row's reset (the
    observation keeps the desired region's values per row and recomputes a row's when they change)."""
    assert_registered_vector_equals_singles(
        ENV, 3, 9, 50, np.random.default_rng(3), 0.5, max_episode_steps=20, tier=tier
    )


def test_moment_ibvs_is_the_least_squares_law_and_converges_on_nominal():
    """The twist against numpy's pinv of the current matrix (gain 0.5, unsaturated), and 50 nominal
    episodes converge (measured 100 %, 31 steps at gain 4)."""
    env = gym.make_vec(ENV, num_envs=50, vectorization_mode="vector_entry_point")
    policy = MomentIBVSPolicy.from_env(env, "current", 0.5)
    obs, _ = env.reset(seed=1000)
    b = policy.features.split(obs[0].astype(np.float64))
    M = policy.features.moment_table(b["moments"])
    a_star = policy.features.moment_table(b["moments_star"])[0, 0]
    z_star = -b["plane_star"][3] / b["plane_star"][2]
    L = moment_features_interaction_matrix(M, inverse_depth_plane(b["plane"]), a_star, z_star)
    e = b["features"] - b["features_star"]
    twist = -0.5 * np.linalg.pinv(L) @ e
    twist /= max(np.abs(twist[:3]).max() / 1.0, np.abs(twist[3:]).max() / (np.pi / 2), 1.0)
    np.testing.assert_allclose(policy.predict(obs[0])[0], np.clip(twist / policy.limits, -1, 1), atol=1e-5)
    policy = MomentIBVSPolicy.from_env(env, "current", 4.0)
    done, success = finish_episodes(env, policy, obs)
    assert done.all() and success.mean() >= 0.98, success.mean()


def test_bad_input_and_an_isotropic_target_are_handled():
    env = gym.make(ENV)
    policy = MomentIBVSPolicy.from_env(env)
    with pytest.raises(ValueError, match=r"^observation must have shape \(60,\)"):
        policy.predict(np.zeros(59))
    with pytest.raises(TypeError, match=r"^env must be a MomentServo env"):
        MomentIBVSPolicy.from_env(gym.make("ibvs_gym/LineServo-v0"))
    square = gym.make(ENV, object_points=np.array([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0.0]]))
    obs, _ = square.reset(seed=0)
    assert np.isfinite(obs).all()  # a square's s_x, s_y are undefined: the blocks are 0, never NaN
