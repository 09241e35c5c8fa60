"""The env's plant and the simulator ``sim.KinematicSim`` move a camera the same way for the same twists.

They are two front ends (normalized, clipped and delayed actions for the env; saturated twists for the
ViSP-style simulator) over one integration kernel; this test shows that they agree.
"""

import math

import numpy as np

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
