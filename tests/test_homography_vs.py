"""Homography-based servoing (Benhimane & Malis 2007) against its stated properties, with an
independent expm simulator (numpy + scipy, apart from ibvs_gym.geometry and ibvs_gym.sim): it
converges with no depth at all, from the nominal tier and from 170 deg about the optical axis."""

import numpy as np
import pytest
from expm_reference import hat, pose
from scipy.linalg import expm
from vector_check import finish_episodes

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers.homography import HomographyVS, euclidean_homography
from ibvs_gym.envs.core import square_target
from ibvs_gym.envs.scenarios import get_tier

SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
Z_STAR, DT = 0.75, 0.04


T_W_O = pose(t=(0, 0, Z_STAR))  # the desired camera is the world frame


def observe(T_w_c):
    P = (np.linalg.inv(T_w_c) @ T_W_O @ np.c_[SQUARE, np.ones(4)].T).T[:, :3]
    return P[:, :2] / P[:, 2:]


def simulate(ctrl, T_w_c, steps):
    xy_star = observe(np.eye(4))
    poses = [T_w_c]
    for _ in range(steps):
        twist = ctrl.control(observe(poses[-1]), None, xy_star)  # no depth, current or desired
        poses.append(poses[-1] @ expm(hat(twist) * DT))
    return np.array(poses)


def test_the_homography_is_r_plus_t_n_over_d():
    """H = R + t n*^T / d* for the desired frame seen from the current one (R, t), n* = e_z, d* = Z*."""
    T_w_c = pose((10, -15, 25), (0.05, -0.03, 0.1))
    T_c_w = np.linalg.inv(T_w_c)
    R, t = T_c_w[:3, :3], T_c_w[:3, 3]
    np.testing.assert_allclose(
        euclidean_homography(observe(T_w_c), observe(np.eye(4))), R + np.outer(t, [0, 0, 1]) / Z_STAR, atol=1e-6
    )


@pytest.mark.parametrize("deg", [30, 90, 170])
def test_converges_from_a_rotation_about_the_optical_axis(deg):
    poses = simulate(HomographyVS(1.0), pose((0, 0, deg)), 600)
    np.testing.assert_allclose(poses[-1], np.eye(4), atol=1e-5)


def test_converges_from_the_nominal_tier_without_depth():
    """30 nominal starts (the env's tier sampler), lambda = 1, 400 steps of 0.04 s: every one at the
    desired pose within 1e-4."""
    cam, T_cd_o = PinholeCamera(), pose(t=(0, 0, Z_STAR))
    tier = get_tier("nominal")
    for seed in range(30):
        T_c_o = tier.sample_poses([np.random.default_rng(seed)], cam, square_target(0.2), T_cd_o, 20.0)[0]
        poses = simulate(HomographyVS(1.0), T_W_O @ np.linalg.inv(T_c_o), 400)
        assert np.abs(poses[-1] - np.eye(4)).max() < 1e-4, seed


def test_degenerate_views_and_bad_input():
    collinear = np.c_[np.linspace(-0.1, 0.1, 4), np.zeros(4)]
    with pytest.raises(ValueError, match="no homography"):
        HomographyVS().control(collinear, None, observe(np.eye(4)))
    ctrl = HomographyVS(on_failure="zero")
    twist = ctrl.control(np.stack([collinear, observe(pose((0, 0, 20)))]), None, np.stack([observe(np.eye(4))] * 2))
    assert ctrl.failed.tolist() == [True, False] and not twist[0].any() and twist[1].any()
    with pytest.raises(ValueError, match="at least 4 points"):
        HomographyVS().control(observe(np.eye(4))[:3], None, observe(np.eye(4))[:3])


def test_the_policy_ignores_every_depth_and_solves_large_rotations_in_the_env():
    """HomographyVSPolicy on PointServo-v0: the same actions with the depth blocks of the observation
    replaced by anything, and 50 large_rotation episodes solved (measured 100 % at gain 4)."""
    import gymnasium as gym

    import ibvs_gym  # noqa: F401
    from ibvs_gym.policies import HomographyVSPolicy

    env = gym.make_vec(
        "ibvs_gym/PointServo-v0", num_envs=50, vectorization_mode="vector_entry_point", tier="large_rotation"
    )
    policy = HomographyVSPolicy.from_env(env, 4.0)
    obs, _ = env.reset(seed=1000)
    other = obs.copy()
    n = policy.layout.n
    other[:, 4 * n : 6 * n] = np.random.default_rng(0).uniform(0.1, 9.0, (50, 2 * n))  # z and z_star
    np.testing.assert_array_equal(policy.predict(obs)[0], policy.predict(other)[0])
    done, success = finish_episodes(env, policy, obs)
    assert done.all() and success.mean() == 1.0, success.mean()
