"""The tiers that break the analytic laws' assumptions (``envs.scenarios.ASSUMPTION_TIERS``) and the
sensor models behind them, against independent models: OpenCV's ``projectPoints`` for the lens, plain
numpy geometry for the occluder's disc, binomial intervals for the wrong correspondences, and the depth
sensor's own bias for the measured desired depths.
"""

import math

import cv2
import numpy as np
import pytest
from layout_reference import blocks
from scipy import stats

from ibvs_gym.envs import PointServoEnv, PointServoVectorEnv
from ibvs_gym.envs.scenarios import (
    ASSUMPTION_TIERS,
    NOISY,
    OCCLUDER_SPEED,
    OCCLUDER_WAIT,
    TIERS,
    Noise,
    cube_target,
    relief_target,
)

FX, FY, CX, CY, W, H = 800.0, 800.0, 320.0, 240.0, 640, 480


def _run(venv, steps, seed=0, action=None):
    """(observation, true state, the sensor's episode draws) after the reset and each of ``steps`` steps of
    a constant action (the draws with each step: an episode that ends is reset with new ones)."""
    obs, _ = venv.reset(seed=seed)
    a = np.zeros((venv.num_envs, 6)) if action is None else np.broadcast_to(action, (venv.num_envs, 6))
    sensor = venv.core.sensor
    out = [(obs.copy(), venv.true_state(), sensor.lens.copy(), sensor.occluder.copy())]
    for _ in range(steps):
        obs, *_ = venv.step(a)
        out.append((obs.copy(), venv.true_state(), sensor.lens.copy(), sensor.occluder.copy()))
    return out


def test_the_lens_distorts_as_opencvs_radial_model():
    venv = PointServoVectorEnv(64, tier="nominal", distortion=0.4)
    for obs, truth, k1, _ in _run(venv, 3, action=np.r_[0.1, -0.1, 0.2, 0.05, 0.0, 0.1]):
        for b in range(venv.num_envs):
            R, t = truth.T_c_o[b, :3, :3], truth.T_c_o[b, :3, 3]
            uv, _ = cv2.projectPoints(
                truth.object_points, cv2.Rodrigues(R)[0], t, np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]]),
                np.array([k1[b], 0.0, 0.0, 0.0]),
            )  # fmt: skip
            expected = (uv.reshape(-1, 2) - (CX, CY)) / (FX, FY)
            np.testing.assert_allclose(blocks(obs)["xy"][b], expected, atol=2e-7)  # the float32 observation
    # k1 ~ U(-0.4, 0.4) per episode; the desired features are seen through the same lens
    assert stats.kstest(k1, stats.uniform(-0.4, 0.8).cdf).pvalue > 1e-3
    uv_star = truth.uv_star
    x = (uv_star - (CX, CY)) / (FX, FY)
    for b in range(3):
        expected = x * (1 + k1[b] * (x**2).sum(axis=1, keepdims=True))
        np.testing.assert_allclose(blocks(obs)["xy_star"][b], expected, atol=2e-7)


def test_without_the_new_sources_the_sensor_draws_as_before():
    # the draws a reset takes per row: only the sources in use add theirs
    sensor = PointServoVectorEnv(1, tier="noisy").core.sensor
    assert sensor.draws == 4 + 4
    assert PointServoVectorEnv(1, tier="noisy", distortion=0.1, occluder=0.1).core.sensor.draws == 4 + 4 + 1 + 3
    # a zero setting is the tier without it, observation for observation
    plain = _run(PointServoVectorEnv(16, tier="noisy"), 20, seed=3)
    zeros = _run(PointServoVectorEnv(16, tier="noisy", distortion=0.0, occluder=0.0, outliers=0.0), 20, seed=3)
    for (a, *_), (b, *_) in zip(plain, zeros, strict=True):
        np.testing.assert_array_equal(a, b)


def _disc_centres(u, steps):
    """The occluder's centre (k, 2) at ``steps`` from its path's uniforms (k, 3), by the documented rule."""
    radius, speed = 0.15 * W, OCCLUDER_SPEED * W
    theta = 2 * math.pi * u[:, 0]
    d = np.c_[np.cos(theta), np.sin(theta)]
    n = np.c_[-d[:, 1], d[:, 0]]
    lead = 0.5 * math.hypot(W, H) + radius + u[:, 2] * OCCLUDER_WAIT * speed
    return (W / 2, H / 2) + ((u[:, 1] - 0.5) * 0.5 * H)[:, None] * n + (speed * steps - lead)[:, None] * d


def test_the_occluder_hides_the_points_under_its_disc_in_bursts():
    venv = PointServoVectorEnv(32, tier="nominal", occluder=0.15, max_episode_steps=None)
    rollout = _run(venv, 220)  # the zero action: no episode ends
    path = rollout[0][3]
    np.testing.assert_array_equal(rollout[-1][3], path)
    radius = 0.15 * W
    # at step 0 the disc covers no pixel of the image: its centre is farther than the radius from the image
    centre0 = path[:, :2]
    nearest = np.clip(centre0, (0, 0), (W, H))
    assert (np.linalg.norm(centre0 - nearest, axis=1) > radius).all()
    hidden_any = 0
    for b in range(venv.num_envs):
        covered = []
        for step, (obs, truth, *_) in enumerate(rollout):
            centre = path[b, :2] + step * path[b, 2:]
            inside = np.linalg.norm(truth.uv[b] - centre, axis=1) < radius  # an independent disc test
            covered.append(inside)
            if step > 0:
                np.testing.assert_array_equal(blocks(obs)["visible"][b] == 0, inside)
        covered = np.array(covered)
        for k in range(4):  # one burst at most per point: a straight pass of a convex disc
            steps = np.flatnonzero(covered[:, k])
            if steps.size:
                hidden_any += 1
                assert steps[-1] - steps[0] + 1 == steps.size
    assert hidden_any > 20  # the disc crosses the target in most episodes of 220 steps
    # the path is the documented one: recover its uniforms from the drawn direction, offset and wait
    d = path[:, 2:] / (OCCLUDER_SPEED * W)
    theta = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * math.pi)
    rel = path[:, :2] - (W / 2, H / 2)
    offset = (rel * np.c_[-d[:, 1], d[:, 0]]).sum(axis=1)
    lead = -(rel * d).sum(axis=1)
    u = np.c_[theta / (2 * math.pi), offset / (0.5 * H) + 0.5,
              (lead - 0.5 * math.hypot(W, H) - radius) / (OCCLUDER_WAIT * OCCLUDER_SPEED * W)]  # fmt: skip
    assert ((u >= 0) & (u <= 1)).all()
    np.testing.assert_allclose(_disc_centres(u, 10), path[:, :2] + 10 * path[:, 2:], atol=1e-9)


def test_wrong_correspondences_come_at_their_rate_half_swaps_half_clutter():
    rate = 0.3
    venv = PointServoVectorEnv(64, tier="nominal", outliers=rate)
    wrong = swaps = total = 0
    for obs, truth, *_ in _run(venv, 30)[1:]:
        seen = blocks(obs)
        assert (seen["visible"] == 1).all()  # a mismatch is not flagged
        xy_true = (truth.uv - (CX, CY)) / (FX, FY)
        off = np.abs(seen["xy"] - xy_true).max(axis=-1) > 1e-5
        for b, k in zip(*np.nonzero(off), strict=True):
            others = np.delete(xy_true[b], k, axis=0)
            swaps += bool((np.abs(others - seen["xy"][b, k]).max(axis=-1) < 1e-5).any())
        wrong += int(off.sum())
        total += off.size
    lo, hi = stats.binomtest(wrong, total).proportion_ci(0.999)
    # a clutter pixel lands within 1e-5 of the true one with negligible probability
    assert lo < rate < hi, (wrong, total)
    lo, hi = stats.binomtest(swaps, wrong).proportion_ci(0.999)
    assert lo < 0.5 < hi, (swaps, wrong)


def test_measured_desired_depths_carry_the_depth_sensors_bias():
    venv = PointServoVectorEnv(32, tier="nominal", depth_bias=0.2, measured_z_star=True)
    (obs, truth, *_), (obs1, *_) = _run(venv, 1)
    seen = blocks(obs)
    z_true = truth.points_c[..., 2]
    z_star_true = (truth.T_cd_o[:3, :3] @ truth.object_points.T + truth.T_cd_o[:3, 3:]).T[:, 2]
    bias_current = seen["z"] / z_true  # 1 + b_k, the point's own bias (no depth noise here)
    np.testing.assert_allclose(seen["z_star"] / z_star_true, bias_current, rtol=1e-6)
    assert np.ptp(bias_current) > 0.1  # the biases differ between points and episodes
    np.testing.assert_array_equal(blocks(obs1)["z_star"], seen["z_star"])  # measured once an episode
    # exact by default
    plain = blocks(_run(PointServoVectorEnv(4, tier="nominal", depth_bias=0.2), 0)[0][0])
    np.testing.assert_allclose(plain["z_star"], np.broadcast_to(z_star_true, (4, 4)), rtol=1e-6)


def test_measured_desired_depth_noise_is_one_normal_draw_per_point():
    venv = PointServoVectorEnv(512, tier="nominal", depth_noise=0.05, measured_z_star=True)
    obs, truth, *_ = _run(venv, 0)[0]
    z_star_true = (truth.T_cd_o[:3, :3] @ truth.object_points.T + truth.T_cd_o[:3, 3:]).T[:, 2]
    rel = (blocks(obs)["z_star"] / z_star_true - 1.0).ravel() / 0.05
    assert stats.kstest(rel, "norm").pvalue > 1e-3


def test_the_new_tiers_break_one_assumption_each():
    assert not set(ASSUMPTION_TIERS) & set(TIERS)
    for name, tier in ASSUMPTION_TIERS.items():
        assert tier.name == name
        assert tier.noise.measured_z_star  # the desired depths from the same biased sensor
        assert tier.noise.pixel_noise == NOISY.pixel_noise and tier.noise.depth_bias == NOISY.depth_bias
    # depth relief: no plane holds the points
    for pts in (relief_target(0.08), cube_target(0.1)):
        assert np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)[2] > 0.05
    env = PointServoEnv(tier="relief_noisy")
    np.testing.assert_array_equal(env.unwrapped._config.object_points, relief_target(0.08))
    assert PointServoEnv(tier="cube_noisy").observation_space.shape == (7 * 8 + 6,)
    assert PointServoEnv(tier="relief_noisy", object_points=cube_target()).unwrapped._config.n_points == 8
    with pytest.raises(ValueError, match=r"n_points.*tier 'cube_noisy'"):
        PointServoEnv(tier="cube_noisy", n_points=6)
    # the sluggish plant: its limits unless the arguments give others
    c = PointServoEnv(tier="sluggish_noisy").unwrapped._config
    assert (c.max_linear_accel, c.max_angular_accel, c.noise.action_latency) == (2.0, 4.0, 3)
    assert PointServoEnv(tier="sluggish_noisy", max_linear_accel=5.0).unwrapped._config.max_linear_accel == 5.0
    assert ASSUMPTION_TIERS["miscalibrated_noisy"].noise.intrinsics_error == 0.25
    assert ASSUMPTION_TIERS["tracking_noisy"].tracking


@pytest.mark.parametrize("tier", sorted(ASSUMPTION_TIERS))
def test_every_new_tier_gives_finite_observations_in_its_space(tier):
    venv = PointServoVectorEnv(16, tier=tier)
    rng = np.random.default_rng(0)
    obs, _ = venv.reset(seed=1)
    for _ in range(60):
        obs, *_ = venv.step(rng.uniform(-0.3, 0.3, (16, 6)))
        assert np.isfinite(obs).all() and venv.single_observation_space.contains(obs[0])


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("distortion", 0.5, "distortion must be in"),
        ("occluder", -0.1, "occluder must be in"),
        ("outliers", 1.0, "outliers must be in"),
        ("outliers", "0.1", "outliers must be a real number"),
        ("measured_z_star", 1, "measured_z_star must be a bool"),
    ],
)
def test_bad_settings_name_their_parameter(name, value, message):
    with pytest.raises((ValueError, TypeError), match=message):
        Noise(**{name: value})
    with pytest.raises((ValueError, TypeError), match=message):
        PointServoEnv(**{name: value})
