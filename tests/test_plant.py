"""The env's plant and the simulator ``sim.KinematicSim`` move a camera the same way for the same twists.

They are two front ends (normalized, clipped and delayed actions for the env; saturated twists for the
ViSP-style simulator) over one integration kernel; this test shows that they agree.
"""

import math

import numpy as np
import pytest

from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.sim import KinematicSim


def test_env_plant_and_kinematic_sim_give_the_same_poses(rng):
    venv = PointServoVectorEnv(16, max_episode_steps=None, tier="large_rotation")
    venv.reset(seed=0)
    truth = venv.true_state()
    sim = KinematicSim(truth.object_points, dt=0.04, max_linear=1.0, max_angular=math.pi / 2)
    sim.reset(truth.T_c_o, T_w_c=truth.T_w_c)
    limits = np.r_[np.full(3, 1.0), np.full(3, math.pi / 2)]
    alive = np.ones(16, dtype=bool)
    for _ in range(30):
        a = rng.uniform(-0.15, 0.15, (16, 6))
        _, _, te, tr, _ = venv.step(a)
        alive &= ~(te | tr)
        sim.step(a * limits)  # within the limits: the simulator's saturation does not act
    truth = venv.true_state()
    assert alive.sum() >= 8
    np.testing.assert_allclose(truth.T_w_c[alive], sim.T_w_c[alive], rtol=0, atol=1e-12)
    xy, _ = sim.observe()
    uv = truth.uv[alive]
    np.testing.assert_allclose(xy[alive] * 800 + (320, 240), uv, atol=1e-9)


def test_acceleration_limits_ramp_the_twist_as_the_closed_form():
    """A full action from rest under a 2.5 m/s^2 limit (0.1 m/s a step) ramps vx by 0.1 m/s a step to the
    1 m/s limit, then a zero action ramps it down the same way: the camera's x is dt times the sum of the
    ramp. The same on wz under 5 rad/s^2 (0.2 rad/s a step, to pi/2): the angle is dt times its sum."""
    dt = 0.04
    venv = PointServoVectorEnv(1, max_episode_steps=None, max_linear_accel=2.5, max_angular_accel=5.0)
    far = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3.0], [0, 0, 0, 1]])
    for axis, step, top in ((0, 0.1, 1.0), (5, 0.2, math.pi / 2)):
        venv.reset(seed=0, options={"T_c_o": far})
        assert (venv.core.plant.applied == 0).all()  # an episode starts at rest
        up = [min(top, step * (k + 1)) for k in range(12)]
        down = [max(0.0, up[-1] - step * (k + 1)) for k in range(10)]
        moved = 0.0
        for k, speed in enumerate(up + down):
            action = np.zeros((1, 6))
            action[0, axis] = 1.0 if k < len(up) else 0.0
            venv.step(action)
            moved += dt * speed
            T = venv.true_state().T_w_c[0]
            got = T[0, 3] if axis == 0 else math.atan2(T[1, 0], T[0, 0])
            assert got == pytest.approx(moved, abs=1e-12), (axis, k)
        assert venv.core.plant.applied[0, axis] == pytest.approx(0.0, abs=1e-12)


def test_acceleration_limits_are_checked():
    for name in ("max_linear_accel", "max_angular_accel"):
        for bad in (0.0, -1.0, float("nan"), "fast"):
            with pytest.raises((ValueError, TypeError), match=rf"^{name} "):
                PointServoVectorEnv(1, **{name: bad})


def test_both_plants_are_plants():
    """The free-flying camera and the MuJoCo arm satisfy the one ``Plant`` protocol the env composes."""
    import gymnasium as gym

    from ibvs_gym.plants import Plant
    from ibvs_gym.plants.camera import KinematicPlant

    assert isinstance(KinematicPlant(2, np.zeros((4, 3)), np.ones(6), 0.04, 0), Plant)
    arm = gym.make("ibvs_gym/ArmServo-v0")
    try:
        assert isinstance(arm.unwrapped.core.plant, Plant)
    finally:
        arm.close()
    assert not isinstance(object(), Plant)
