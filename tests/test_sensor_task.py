"""The env's sensor, plant and task against independent numpy/scipy models (not the env's kernels).

Every expected value here is computed from the true state (``true_state()``: poses and the target's
geometry) with plain numpy and scipy: the pinhole projection, the matrix exponential, binomial and
chi-square intervals. ``benchmarks/mutations.py`` checks that each deliberate bug of the env's noise,
plant and task code makes at least one of these tests fail.
"""

import math

import numpy as np
import pytest
from layout_reference import blocks
from scipy import stats
from scipy.linalg import expm

from ibvs_gym.envs import PointServoEnv, PointServoVectorEnv, PointTrackingVectorEnv
from ibvs_gym.policies import IBVSPolicy

FX, FY, CX, CY = 800.0, 800.0, 320.0, 240.0
LIMITS = np.r_[np.full(3, 1.0), np.full(3, math.pi / 2)]
DT = 0.04


def _hat(xi):
    """The 4x4 matrix of a twist (v, w), for scipy's expm."""
    v, w = xi[:3], xi[3:]
    return np.array([[0, -w[2], w[1], v[0]], [w[2], 0, -w[0], v[1]], [-w[1], w[0], 0, v[2]], [0, 0, 0, 0]])


def _camera_points(truth):
    """(B, N, 3) target points in the camera frames, from T_c_o and the object points (numpy)."""
    R, t = truth.T_c_o[:, :3, :3], truth.T_c_o[:, :3, 3]
    return np.einsum("bij,nj->bni", R, truth.object_points) + t[:, None, :]


def _true_pixels(truth):
    P = _camera_points(truth)
    return np.stack([FX * P[..., 0] / P[..., 2] + CX, FY * P[..., 1] / P[..., 2] + CY], axis=-1), P[..., 2]


def test_true_state_is_consistent_with_numpy_projection():
    venv = PointServoVectorEnv(8, tier="nominal")
    venv.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(5):
        *_, info = venv.step(rng.uniform(-0.3, 0.3, (8, 6)))
    truth = venv.true_state()
    np.testing.assert_allclose(truth.T_c_o, np.linalg.inv(truth.T_w_c) @ truth.T_w_o, atol=1e-12)
    uv, _ = _true_pixels(truth)
    np.testing.assert_allclose(truth.uv, uv, rtol=1e-12)
    np.testing.assert_array_equal(truth.step, info["step"])


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_latency_delays_the_first_effect_by_exactly_k_steps(latency):
    env = PointServoEnv(action_latency=latency)
    env.reset(seed=1)
    a0 = np.array([0.3, -0.2, 0.5, 0.1, -0.4, 0.2])
    poses = []
    for k in range(latency + 2):
        obs, *_ = env.step(a0 if k == 0 else np.zeros(6))
        poses.append(env.true_state().T_w_c[0])
        if k == 0:
            np.testing.assert_allclose(blocks(obs[None])["action"][0], a0, rtol=1e-6)  # shown at once
    for k in range(latency):
        np.testing.assert_array_equal(poses[k], np.eye(4))  # nothing moved yet
    np.testing.assert_allclose(poses[latency], expm(_hat(a0 * LIMITS * DT)), atol=1e-12)
    np.testing.assert_allclose(poses[latency + 1], poses[latency], atol=0)  # and only once


def test_camera_integrates_the_scaled_action_in_its_own_frame():
    env = PointServoEnv()
    env.reset(seed=2)
    rng = np.random.default_rng(3)
    expected = np.eye(4)
    for _ in range(30):
        a = rng.uniform(-1.5, 1.5, 6)  # beyond [-1, 1] on some axes: clipped
        env.step(a)
        expected = expected @ expm(_hat(np.clip(a, -1, 1) * LIMITS * DT))
    np.testing.assert_allclose(env.true_state().T_w_c[0], expected, atol=1e-10)


def _still_rollout(steps=60, n_envs=64, seed=10, **kwargs):
    """Zero actions on a static target: the true features are constant, only the sensor varies."""
    venv = PointServoVectorEnv(n_envs, tier="nominal", **kwargs)
    obs, _ = venv.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, *_ = venv.step(np.zeros((n_envs, 6)))
        out.append(obs)
    return np.array(out), venv.true_state()


def test_pixel_noise_sigma_matches_within_its_confidence_interval():
    sigma = 1.5
    obs, truth = _still_rollout(pixel_noise=sigma)
    uv, _ = _true_pixels(truth)
    xy = obs[..., :8].astype(np.float64).reshape(obs.shape[0], obs.shape[1], 4, 2)
    residual = (xy * (FX, FY) + (CX, CY) - uv[None]).reshape(-1)
    n = residual.size
    var = residual.var(ddof=1)
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], n - 1) / (n - 1)  # 99.9 % interval of var / sigma^2
    assert lo < var / sigma**2 < hi, var
    assert abs(residual.mean()) < 4 * sigma / math.sqrt(n)


def test_without_noise_the_observation_is_the_projection():
    obs, truth = _still_rollout(steps=3, n_envs=8)
    uv, z = _true_pixels(truth)
    b = blocks(obs[-1])
    np.testing.assert_allclose(b["xy"] * (FX, FY) + (CX, CY), uv, atol=1e-3)  # float32 of normalized units
    np.testing.assert_allclose(b["z"], z, rtol=1e-6)


def test_dropout_rate_matches_and_a_dropped_point_holds_its_last_value():
    p = 0.1
    obs, _ = _still_rollout(feature_dropout=p, pixel_noise=1.0)  # noise: a fresh value never repeats
    flags = obs[..., 24:28]
    assert (flags[0] == 1).all()  # nothing is dropped at the reset
    dropped = int((flags[1:] == 0).sum())
    ci = stats.binomtest(dropped, flags[1:].size).proportion_ci(0.999)
    assert ci.low < p < ci.high, dropped / flags[1:].size
    xy = obs[..., :8].reshape(obs.shape[0], obs.shape[1], 4, 2)
    held = flags[1:] == 0
    np.testing.assert_array_equal(xy[1:][held], xy[:-1][held])  # the previous step's value, exactly
    fresh = flags[1:] == 1
    assert (xy[1:][fresh] != xy[:-1][fresh]).any(axis=-1).all()


def test_depth_bias_is_bounded_constant_per_episode_and_uniform():
    beta = 0.2
    obs, truth = _still_rollout(steps=20, n_envs=128, depth_bias=beta)
    _, z = _true_pixels(truth)
    ratio = obs[..., 16:20].astype(np.float64) / z[None] - 1.0  # (steps, envs, points)
    np.testing.assert_allclose(ratio, np.broadcast_to(ratio[0], ratio.shape), atol=2e-6)  # constant
    b = ratio[0].reshape(-1)
    assert np.abs(b).max() <= beta + 1e-6
    assert stats.kstest(b, "uniform", args=(-beta, 2 * beta)).pvalue > 1e-3


def test_correlated_depth_scale_is_common_to_the_points_bounded_and_uniform():
    scale = 0.2
    obs, truth = _still_rollout(steps=5, n_envs=200, depth_scale=scale)
    _, z = _true_pixels(truth)
    ratio = obs[..., 16:20].astype(np.float64) / z[None] - 1.0  # (steps, envs, points)
    np.testing.assert_allclose(ratio, np.broadcast_to(ratio[:, :, :1], ratio.shape), atol=2e-6)  # one per episode
    np.testing.assert_allclose(ratio, np.broadcast_to(ratio[0], ratio.shape), atol=2e-6)  # constant in time
    c = ratio[0, :, 0]
    assert np.abs(c).max() <= scale + 1e-6
    assert stats.kstest(c, "uniform", args=(-scale, 2 * scale)).pvalue > 1e-3


def test_the_correlated_scale_leaves_the_other_tiers_episodes_unchanged():
    a, _ = _still_rollout(steps=3, n_envs=4, pixel_noise=1.0, depth_bias=0.2)
    b, _ = _still_rollout(steps=3, n_envs=4, pixel_noise=1.0, depth_bias=0.2, depth_scale=0.0)
    np.testing.assert_array_equal(a, b)


def test_believed_intrinsics_are_an_affine_map_of_the_true_features_within_the_bound():
    eps = 0.05
    obs, truth = _still_rollout(steps=2, n_envs=64, intrinsics_error=eps)
    uv, _ = _true_pixels(truth)
    xy_true = (uv - (CX, CY)) / (FX, FY)
    b = blocks(obs[-1])
    slopes = []
    for axis, (f, c) in enumerate(((FX, CX), (FY, CY))):
        for i in range(64):
            # x_obs = (f x + c - c') / f' = (f / f') x + (c - c') / f'
            slope, intercept = np.polyfit(xy_true[i, :, axis], b["xy"][i, :, axis], 1)
            np.testing.assert_allclose(slope * xy_true[i, :, axis] + intercept, b["xy"][i, :, axis], atol=1e-6)
            assert 1 / (1 + eps) - 1e-6 <= slope <= 1 / (1 - eps) + 1e-6
            assert abs(intercept) <= eps * c / (f * (1 - eps)) + 1e-6
            # the desired features are normalized with the same believed intrinsics
            uv_star = truth.uv_star[:, axis]
            np.testing.assert_allclose(b["xy_star"][i, :, axis], slope * (uv_star - c) / f + intercept, atol=1e-6)
            slopes.append(slope)
    assert np.std(slopes) > eps / 5  # drawn per episode, not left at the true intrinsics


def test_tracking_target_follows_its_twist():
    venv = PointTrackingVectorEnv(16)
    venv.reset(seed=21)
    plant = venv.core.plant  # the drawn motion of each row (the oracle integrates it independently)
    const, amp, omega, phase = (
        plant.twist_const.copy(),
        plant.twist_amp.copy(),
        plant.twist_omega.copy(),
        plant.twist_phase.copy(),
    )
    assert (np.abs(const[:, :3]) <= 0.03).all() and (np.abs(const[:, 3:]) <= 0.05).all()
    assert (np.abs(amp[:, :3]) <= 0.06).all() and (np.abs(amp[:, 3:]) <= 0.1).all()
    sinusoidal = omega != 0
    assert sinusoidal.any() and (~sinusoidal).any()
    assert ((2 * np.pi / omega[sinusoidal] >= 4.0) & (2 * np.pi / omega[sinusoidal] <= 10.0)).all()
    expected = venv.true_state().T_w_o.copy()
    alive = np.ones(16, dtype=bool)
    for k in range(40):
        _, _, te, tr, _ = venv.step(np.zeros((16, 6)))
        alive &= ~(te | tr)  # a finished row would be reset at the next step
        for i in range(16):
            xi = const[i] + amp[i] * np.sin(omega[i] * k * DT + phase[i])
            expected[i] = expected[i] @ expm(_hat(xi * DT))
    truth = venv.true_state()
    assert alive.sum() >= 12
    np.testing.assert_allclose(truth.T_w_o[alive], expected[alive], atol=1e-10)
    np.testing.assert_array_equal(truth.T_w_c, np.broadcast_to(np.eye(4), truth.T_w_c.shape))


def test_fov_critical_starts_respect_both_border_limits():
    venv = PointServoVectorEnv(300, tier="fov_critical")
    venv.reset(seed=5)
    uv, _ = _true_pixels(venv.true_state())
    border = np.minimum(np.minimum(uv[..., 0], 639 - uv[..., 0]), np.minimum(uv[..., 1], 479 - uv[..., 1])).min(axis=1)
    assert (border >= 5.0).all() and (border <= 40.0).all(), (border.min(), border.max())


def test_action_cost_has_the_documented_sign_and_weight():
    rng = np.random.default_rng(8)
    for cost in (0.01, 0.5):
        env = PointServoEnv(action_cost=cost)
        env.reset(seed=3)
        for _ in range(20):
            a = rng.uniform(-1.5, 1.5, 6)
            *_, info = env.step(a)
            assert info["reward_action"] == pytest.approx(-cost * np.sum(np.clip(a, -1, 1) ** 2), rel=1e-12)
            assert info["reward_action"] <= 0


def test_success_bonus_and_failure_penalty_are_arguments():
    env = PointServoEnv(success_bonus=3.0)
    policy = IBVSPolicy.from_env(env, gain=4.0)
    obs, _ = env.reset(seed=5)
    for _ in range(250):
        obs, _, te, _, info = env.step(policy.predict(obs)[0])
        if te:
            break
    assert info["is_success"] and info["reward_success"] == 3.0
    env = PointServoEnv(failure_penalty=2.5)
    env.reset(seed=0)
    for _ in range(250):
        *_, te, _, info = env.step(np.array([0, 0, -1.0, 0, 0, 0]))  # backwards until too far
        if te:
            break
    assert info["failure_reason"] and info["reward_failure"] == -2.5
    for name in ("success_bonus", "failure_penalty", "action_cost"):
        with pytest.raises(ValueError, match=rf"^{name} "):
            PointServoEnv(**{name: -1.0})
    env = PointServoEnv(success_bonus=2**64)  # an int beyond int64 is a float weight, not an object array
    env.reset(seed=0)
    assert np.isfinite(env.step(np.zeros(6, dtype=np.float32))[1])
