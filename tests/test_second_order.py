"""Second-order IBVS against the critically damped closed form, with an independent expm simulator."""

import math

import numpy as np
import pytest
from expm_reference import hat
from scipy.linalg import expm

from ibvs_gym.controllers import SecondOrderIBVS

SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
T_W_O = np.eye(4)
T_W_O[2, 3] = 0.75


def observe(T_w_c):
    P = (np.linalg.inv(T_w_c) @ T_W_O @ np.c_[SQUARE, np.ones(4)].T).T[:, :3]
    return P[:, :2] / P[:, 2:], P[:, 2]


@pytest.mark.parametrize("kp", [1.0, 9.0])
def test_small_errors_follow_the_critically_damped_closed_form(kp):
    """From rest at a small offset, e(t) = e0 (1 + w t) exp(-w t), w = sqrt(Kp) (e'0 = 0), on a camera
    that applies the commanded twist (dt = 2 ms, so the sampled loop is close to the continuous one)."""
    dt, w = 0.002, math.sqrt(kp)
    ctrl = SecondOrderIBVS(kp, dt=dt)
    xy_star, _ = observe(np.eye(4))
    T = expm(hat(np.array([0.004, -0.003, 0.01, 0.005, -0.004, 0.02])))
    e0 = None
    for k in range(int(3 / w / dt)):
        xy, z = observe(T)
        e = (xy - xy_star).reshape(-1)
        e0 = e if e0 is None else e0
        expected = e0 * (1 + w * k * dt) * math.exp(-w * k * dt)
        assert np.linalg.norm(e - expected) < 0.02 * np.linalg.norm(e0), k
        T = T @ expm(hat(ctrl.control(xy, z, xy_star)) * dt)


def test_acceleration_and_twist_limits_hold():
    ctrl = SecondOrderIBVS(25.0, max_linear_accel=0.5, max_angular_accel=1.0, max_linear=0.2, max_angular=0.3)
    xy_star, _ = observe(np.eye(4))
    T = expm(hat(np.array([0.1, -0.1, 0.3, 0.2, -0.1, 1.0])))
    prev = np.zeros(6)
    for _ in range(100):
        xy, z = observe(T)
        v = ctrl.control(xy, z, xy_star)
        assert (np.abs(v - prev)[:3] <= 0.5 * 0.04 + 1e-12).all() and (np.abs(v - prev)[3:] <= 0.04 + 1e-12).all()
        assert (np.abs(v[:3]) <= 0.2 + 1e-12).all() and (np.abs(v[3:]) <= 0.3 + 1e-12).all()
        prev = v
        T = T @ expm(hat(v) * 0.04)


def test_reset_restarts_from_rest_and_bad_input():
    xy_star, _ = observe(np.eye(4))
    xy, z = observe(expm(hat(np.array([0.05, 0, 0, 0, 0, 0.1]))))
    ctrl = SecondOrderIBVS(4.0)
    first = ctrl.control(xy, z, xy_star)
    ctrl.control(xy, z, xy_star)
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.control(xy, z, xy_star), first)
    with pytest.raises(ValueError, match=r"^kp "):
        SecondOrderIBVS(0.0)
    with pytest.raises(ValueError, match=r"^max_linear_accel "):
        SecondOrderIBVS(max_linear_accel=-1.0)


def test_policy_on_an_acceleration_limited_camera_respects_the_limits_and_converges():
    """On PointServo with 2 m/s^2 and 6 rad/s^2 limits, the second-order policy (the env's limits passed
    by from_env) commands twists the camera follows exactly (each change within the limits, checked every
    step against its previous action), and converges on the nominal tier."""
    from ibvs_gym.envs import PointServoVectorEnv
    from ibvs_gym.policies import SecondOrderIBVSPolicy

    n, dt = 64, 0.04
    venv = PointServoVectorEnv(n, max_episode_steps=None, max_linear_accel=2.0, max_angular_accel=6.0)
    policy = SecondOrderIBVSPolicy.from_env(venv, 64.0)
    assert policy.controller.accel_limits.tolist() == [2.0] * 3 + [6.0] * 3
    obs, _ = venv.reset(seed=5)
    start = np.ones(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    prev = np.zeros((n, 6))
    steps = np.full(n, 250)
    for k in range(250):
        action, _ = policy.predict(obs, episode_start=start, deterministic=True)
        start[:] = False
        change = np.abs(action - prev)[~done] * venv.config.limits / dt
        # float32 actions: within their rounding (1e-7 relative) of the limits
        assert (change[:, :3] <= 2.0 * (1 + 1e-6)).all() and (change[:, 3:] <= 6.0 * (1 + 1e-6)).all(), k
        obs, _, term, _, info = venv.step(action)
        np.testing.assert_allclose(venv.core.plant.applied[~done], action[~done].clip(-1, 1), rtol=0, atol=1e-6)
        steps[term & ~done & info["is_success"]] = k + 1
        done |= term
        prev = action
        if done.all():
            break
    assert (steps < 250).mean() >= 0.95
