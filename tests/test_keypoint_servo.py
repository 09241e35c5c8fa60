"""KeypointServo-v0: PointServo's task through the keypoint front end; IBVS on the RANSAC inliers."""

import gymnasium as gym
import numpy as np
import pytest
from vector_check import assert_registered_vector_equals_singles, check_env_both

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.envs.keypoint_servo import rows_of
from ibvs_gym.policies.keypoints import KeypointIBVSPolicy

ENV = "ibvs_gym/KeypointServo-v0"


def project(T, points, K):
    """Pixels of the target's points (N, 3) seen from the target pose T (4, 4): written here, apart from the env."""
    p = points @ T[:3, :3].T + T[:3, 3]
    uv = p[:, :2] / p[:, 2:]
    return uv * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])


def test_checkers_determinism_and_the_correspondences_are_the_views():
    check_env_both(ENV)
    runs = []
    for _ in range(2):
        env = gym.make(ENV, image_noise=2.0)
        out = [env.reset(seed=3)[0]]
        for a in np.random.default_rng(0).uniform(-0.1, 0.1, (6, 6)).astype(np.float32):
            out.append(env.step(a)[0])
        runs.append(np.array(out))
        env.close()
    np.testing.assert_array_equal(*runs)
    # the inlier rows are the plane's true correspondences: a desired point's plane point seen from the
    # current pose lands at its current point, within ORB's precision at 160 x 120 (checked here apart from the
    # front end: back-projection onto the plane z_o = 0 and projection)
    env = gym.make(ENV)
    obs, _ = env.reset(seed=5)
    u = env.unwrapped
    K, m = u.K, u.max_matches
    r = rows_of(obs, m)
    assert r["count"] >= 8 and r["inlier"].sum() >= 8 and abs(r["depth"] - 0.75) < 1e-6
    T_d, T_c = u.config.T_cd_o, u.core.T_c_o()[0]
    ok = r["inlier"]
    rays = np.c_[r["desired"][ok], np.ones(ok.sum())]  # desired normalized rays, in the desired camera frame
    R, t = T_d[:3, :3], T_d[:3, 3]
    # the ray s * ray meets the plane z_o = 0: (R^T (s ray - t))_z = 0
    s = (R.T @ t)[2] / (rays @ R)[:, 2]
    plane = (s[:, None] * rays - t) @ R  # the points in the target frame
    assert np.abs(plane[:, 2]).max() < 1e-9
    current_px = r["current"][ok] * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])
    err = np.linalg.norm(project(T_c, plane, K) - current_px, axis=1)
    assert np.median(err) < 1.0 and np.mean(err < 3.0) >= 0.95
    env.close()


def test_the_vector_form_equals_single_envs():
    """Bitwise, through autoresets (15-step episodes), the image noise included."""
    kw = {"max_episode_steps": 15, "image_noise": 1.0}
    assert_registered_vector_equals_singles(ENV, 3, 7, 40, np.random.default_rng(1), 0.3, **kw)


def test_the_task_is_judged_in_the_images_pixels():
    env = gym.make(ENV, image_width=320, image_height=240)
    cam = env.unwrapped.config.camera
    assert (cam.width, cam.height) == (320, 240) and abs(cam.fx - 320 * 0.5 / np.tan(np.pi / 6)) < 1e-9
    np.testing.assert_allclose(env.unwrapped.K[:2, 2], (159.5, 119.5))
    env.close()
    with pytest.raises(ValueError, match="give camera or image_width"):
        gym.make(ENV, camera=cam, image_width=200)
    with pytest.raises(ValueError, match="max_matches"):
        gym.make(ENV, max_matches=2)


def test_ibvs_on_the_inliers_servoes_the_nominal_tier():
    venv = gym.make_vec(ENV, num_envs=8, vectorization_mode="vector_entry_point")
    policy = KeypointIBVSPolicy.from_env(venv, gain=1.0)
    obs, _ = venv.reset(seed=100)
    done, success = np.zeros(8, bool), np.zeros(8, bool)
    for _ in range(250):
        obs, _, te, tr, info = venv.step(policy.predict(obs)[0])
        success |= te & info["is_success"] & ~done
        done |= te | tr
        if done.all():
            break
    venv.close()
    assert success.mean() >= 0.75


def test_the_policy_uses_the_inliers_at_the_depth_prior():
    """On a made-up observation the twist is -lambda L^+ e over the inlier rows only, L at the prior depth
    (written here with the point interaction matrix's formula); an outlier row changes nothing; fewer
    than four points give a zero twist."""
    m = 8
    space = gym.spaces.Box(-10, 10, (7 * m + 2,), np.float32)
    act = gym.spaces.Box(-1, 1, (6,), np.float32)
    pol = KeypointIBVSPolicy(space, act, m, max_linear=100.0, max_angular=100.0, gain=0.5)
    rng = np.random.default_rng(0)
    rows = np.zeros((m, 7))
    rows[:, :4] = rng.uniform(-0.3, 0.3, (m, 4))
    rows[:, 4], rows[:, 6] = 0.5, 1.0
    rows[:6, 5] = 1.0  # six inliers, two outliers
    obs = np.r_[rows.reshape(-1), 1.0, 0.8].astype(np.float32)
    x, y = rows[:6, 0], rows[:6, 1]
    Z = 0.8
    L = np.zeros((12, 6))
    L[0::2] = np.c_[-1 / Z * np.ones(6), np.zeros(6), x / Z, x * y, -(1 + x**2), y]
    L[1::2] = np.c_[np.zeros(6), -1 / Z * np.ones(6), y / Z, 1 + y**2, -x * y, -x]
    e = (rows[:6, :2] - rows[:6, 2:4]).reshape(-1)
    expected = -0.5 * np.linalg.pinv(L) @ e
    obs32 = obs.astype(np.float64)  # the policy reads float32 observations
    np.testing.assert_allclose(pol.twist(obs32[None])[0], expected, rtol=1e-4, atol=1e-6)
    moved = obs.copy()
    moved[7 * 7 : 7 * 7 + 2] += 0.2  # the last (outlier) row's current point
    np.testing.assert_allclose(pol.twist(moved[None].astype(np.float64))[0], pol.twist(obs32[None])[0])
    few = rows.copy()
    few[3:, 5] = 0.0
    assert not pol.twist(np.r_[few.reshape(-1), 1.0, 0.8][None]).any()
