"""The feature depth observer against an independent expm simulator, and IBVS on its depths in the envs."""

import math

import numpy as np
import pytest
from expm_reference import hat
from scipy.linalg import expm

from ibvs_gym.controllers import DepthObserver, ObservedDepthIBVS
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.evaluation import evaluate
from ibvs_gym.policies import IBVSPolicy, ObservedDepthIBVSPolicy

P_O = np.array([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0], [0.0, 0.05, 0.05]])
DT = 0.04


def trajectory(twist_of, steps, noise_px=0.0, seed=0):
    """(features, depths, twists) seen by a camera moving by T_c_o <- expm(hat(twist) dt)^-1 T_c_o."""
    rng = np.random.default_rng(seed)
    T_c_o = np.eye(4)
    T_c_o[2, 3] = 0.8
    out = []
    for k in range(steps):
        P = (T_c_o @ np.c_[P_O, np.ones(len(P_O))].T).T[:, :3]
        xy = P[:, :2] / P[:, 2:] + rng.normal(0, noise_px / 800, (len(P_O), 2))
        twist = twist_of(k * DT)
        out.append((xy, P[:, 2], twist))
        T_c_o = np.linalg.inv(expm(hat(twist) * DT)) @ T_c_o
    return out


def exciting(t):
    return np.array(
        [
            0.1 * math.sin(2 * t),
            0.1 * math.cos(1.3 * t),
            0.05 * math.sin(0.7 * t),
            0.1 * math.sin(t),
            0.1 * math.cos(0.9 * t),
            0.2 * math.sin(0.5 * t),
        ]
    )


@pytest.mark.parametrize("noise_px", [0.0, 0.5])
def test_estimate_converges_within_2_percent_on_a_persistently_exciting_trajectory(noise_px):
    """From a 20 % depth error, every point's estimate is within 2 % of the true depth after 4 s and stays."""
    obs = DepthObserver(DT)
    prev = None
    for k, (xy, z, twist) in enumerate(trajectory(exciting, 300, noise_px)):
        est = obs.update(xy[None], (1.2 * z)[None], prev)[0]
        prev = twist[None]
        if k >= 100:
            assert np.abs(est / z - 1).max() < 0.02, (k, est / z - 1)


def test_without_translation_nothing_is_measured_and_the_prediction_follows_the_depth():
    """Pure rotation: A v = 0, so no measurement; the prediction d theta/dt = -theta (w_y x - w_x y) alone
    keeps the estimate's ratio to the true depth (here 1.2) to within 1 % over 8 s (its coefficients are
    taken at each step's midpoint features: second order in dt), on a rocking rotation that keeps the points
    in view."""
    obs = DepthObserver(DT)
    prev = None
    for xy, z, twist in trajectory(lambda t: np.r_[0, 0, 0, 0.3 * math.sin(t), 0.1 * math.cos(t), 0.1], 200):
        est = obs.update(xy[None], (1.2 * z)[None], prev)[0]
        prev = twist[None]
        np.testing.assert_allclose(est / z, 1.2, rtol=1e-2)


def test_windowed_controller_converges_on_the_same_trajectory_and_rows_reset():
    ctrl = ObservedDepthIBVS(1.0, window=6)
    data = trajectory(exciting, 300)
    xy_star = data[0][0]
    for k, (xy, z, _) in enumerate(data):
        ctrl.control(xy, 1.2 * z, xy_star, applied=None if k == 0 else data[k - 1][2])
        if k >= 150:
            assert np.abs(ctrl.depths / z - 1).max() < 0.02, k
    two = ObservedDepthIBVS(1.0, window=6)
    xy2 = np.stack([data[0][0], data[0][0]])
    two.control(xy2, np.full((2, 5), 0.9), xy_star)
    two.reset(np.array([False, True]))
    two.control(xy2, np.stack([np.full(5, 0.9), np.full(5, 0.7)]), xy_star, applied=np.zeros((2, 6)))
    np.testing.assert_allclose(two.depths[1], 0.7)  # the restarted row starts from its new prior at once


def test_observed_depths_beat_the_biased_sensor_depths_on_the_noisy_tier():
    """The noisy tier's per-point depth bias is up to 20 %: IBVS on observed depths succeeds more often than
    IBVS current on the sensor's depths at its gain tuned for the tier (8), on 200 tuning-free episodes."""
    template = PointServoVectorEnv(1)
    plain = evaluate(IBVSPolicy.from_env(template, "current", 8.0), "plain", "noisy", 200, 2 * 10**6 + 500)
    observed = evaluate(ObservedDepthIBVSPolicy.from_env(template, 4.0), "obs", "noisy", 200, 2 * 10**6 + 500)
    p, o = np.mean([r.success for r in plain]), np.mean([r.success for r in observed])
    assert o >= p + 0.1, (p, o)


def test_bad_input_names_the_parameter():
    with pytest.raises(ValueError, match=r"^interaction "):
        ObservedDepthIBVS(interaction="desired")
    with pytest.raises(ValueError, match=r"^window "):
        ObservedDepthIBVS(window=0)
    with pytest.raises(ValueError, match=r"^measure_std "):
        DepthObserver(measure_std=0.0)
    with pytest.raises(ValueError, match=r"^prior_Z: a point is behind"):
        DepthObserver().update(np.zeros((1, 4, 2)), -np.ones((1, 4)), None)
