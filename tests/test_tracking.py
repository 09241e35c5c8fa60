"""Moving targets: plain IBVS's closed-form steady-state error, and the Kalman and integral compensations.

The target's own feature motion d is computed here apart from the env: numpy projection of
T_c_o expm(hat(xi) h) p_o (the plant moves the target by T_w_o <- T_w_o exp(xi dt), in its own frame).
"""

import numpy as np
import pytest
from expm_reference import hat
from scipy.linalg import expm

from ibvs_gym.controllers import TrackingIBVS
from ibvs_gym.envs import PointTrackingVectorEnv
from ibvs_gym.features import point_interaction_matrix
from ibvs_gym.policies import IBVSPolicy, TrackingIBVSPolicy

N_ENVS, STEPS = 60, 500


def project(T_c_o, p_o):
    P = (T_c_o @ np.c_[p_o, np.ones(len(p_o))].T).T[:, :3]
    return (P[:, :2] / P[:, 2:]).reshape(-1)


def closed_loop(make, seed=3, steps=STEPS):
    """(final observation errors e (B, 2N), the envs' target motions, final true state, env) of a loop."""
    env = PointTrackingVectorEnv(N_ENVS, max_episode_steps=steps, autoreset_mode="Disabled")
    obs, _ = env.reset(seed=seed)
    policy, start = make(env), np.ones(N_ENVS, dtype=bool)
    errors = []
    for _ in range(steps):
        action, _ = policy.predict(obs, episode_start=start)
        start[:] = False
        obs, _, _, _, info = env.step(action)
        errors.append(info["pixel_error_max"])
    blocks = policy.layout.split(obs.astype(np.float64))
    e = (blocks["xy"] - blocks["xy_star"]).reshape(N_ENVS, -1)
    return e, np.array(errors), env


def constant_rows(env):
    return np.flatnonzero(np.abs(env.core.plant.twist_amp).sum(axis=1) == 0)


@pytest.mark.parametrize("gain", [1.0, 2.0])
def test_plain_ibvs_keeps_the_closed_form_steady_state_error(gain):
    """Constant target twist: e_ss = (L L^+) d / lambda, d the features' motion with the camera still
    (Chaumette & Hutchinson 2007, target tracking). Measured at the end of a 500-step loop."""
    e, _, env = closed_loop(lambda v: IBVSPolicy.from_env(v, "current", gain))
    st = env.true_state()
    h = 1e-6
    checked = 0
    for b in constant_rows(env):
        xi = env.core.plant.twist_const[b]
        d = (project(st.T_c_o[b] @ expm(hat(xi) * h), st.object_points) - project(st.T_c_o[b], st.object_points)) / h
        L = point_interaction_matrix(st.points_c[b][:, :2] / st.points_c[b][:, 2:], st.points_c[b][:, 2])
        expected = L @ np.linalg.pinv(L) @ d / gain
        # d itself drifts as the target moves (the geometry changes), so e lags the frozen-d closed form a
        # little: within 3 % of its norm plus 1e-4 (0.08 px), for errors up to 0.04 (32 px)
        assert np.linalg.norm(e[b] - expected) <= 0.03 * np.linalg.norm(expected) + 1e-4, (e[b], expected)
        checked += 1
    assert checked >= 20


@pytest.mark.parametrize("estimator", ["kalman", "integral"])
def test_compensation_drives_the_constant_target_error_below_the_tolerance(estimator):
    """At lambda = 1 plain IBVS settles about 30 px off a constant-twist target; with the estimate of d
    every constant-target episode ends within the 2 px success tolerance."""
    _, plain, env = closed_loop(lambda v: IBVSPolicy.from_env(v, "current", 1.0))
    rows = constant_rows(env)
    _, comp, _ = closed_loop(lambda v: TrackingIBVSPolicy.from_env(v, 1.0, estimator))
    assert np.median(plain[-1, rows]) > 10.0
    assert comp[-1, rows].max() < 2.0, comp[-1, rows].max()


def test_kalman_reduces_the_sinusoidal_residual():
    """Sinusoidal targets (period 4-10 s): the residual over the last 100 steps, against plain IBVS
    (measured at lambda = 1: median 26.6 px plain, 1.6 px Kalman)."""
    _, plain, env = closed_loop(lambda v: IBVSPolicy.from_env(v, "current", 1.0))
    rows = np.setdiff1d(np.arange(N_ENVS), constant_rows(env))
    _, kalman, _ = closed_loop(lambda v: TrackingIBVSPolicy.from_env(v, 1.0, "kalman"))
    p, k = np.median(plain[-100:, rows].mean(axis=0)), np.median(kalman[-100:, rows].mean(axis=0))
    assert k < p / 5, (p, k)


def test_kalman_filter_equals_the_textbook_matrices():
    """The vectorized filter against one signal's filter written with full matrices and an inverse."""
    rng = np.random.default_rng(0)
    ctrl = TrackingIBVS(1.0, process_var=0.3, measure_var=0.01)
    st = {"x": np.zeros((1, 1, 2)), "P": np.tile(np.eye(2), (1, 1, 1, 1)), "d": np.zeros((1, 1)), "e": np.zeros((1, 1))}
    F, Q, H, R = ctrl._F, ctrl._Q, np.array([[1.0, 0.0]]), np.array([[0.01]])
    x, P = np.zeros(2), np.eye(2)
    e_prev = 0.0
    for _ in range(30):
        e = rng.normal()
        L = np.zeros((1, 1, 6))
        ctrl._kalman(st, np.array([True]), np.array([[e]]), L, np.zeros((1, 6)))
        st["e"] = np.array([[e]])
        z = (e - e_prev) / ctrl.dt
        e_prev = e
        x, P = F @ x, F @ P @ F.T + Q
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        x, P = x + (K @ (z - H @ x)), (np.eye(2) - K @ H) @ P
        np.testing.assert_allclose(st["x"][0, 0], x, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(st["P"][0, 0], P, rtol=1e-12, atol=1e-14)


def test_rows_are_independent_and_episode_start_resets_them():
    """B rows of one controller equal B controllers run alone; restarting a row restores its first output."""
    rng = np.random.default_rng(4)
    xy_star = np.array([[-0.13, -0.13], [0.13, -0.13], [0.13, 0.13], [-0.13, 0.13]])
    seq = [xy_star + rng.normal(0, 0.01, (3, 4, 2)) for _ in range(6)]
    z = np.full((3, 4), 0.8)
    batch = TrackingIBVS(2.0)
    alone = [TrackingIBVS(2.0) for _ in range(3)]
    first = None
    for k, xy in enumerate(seq):
        out = batch.control(xy, z, xy_star)
        first = out.copy() if k == 0 else first
        for i in range(3):
            np.testing.assert_array_equal(out[i], alone[i].control(xy[i], z[i], xy_star))
    batch.reset(np.array([False, True, False]))
    again = batch.control(seq[0], z, xy_star)
    np.testing.assert_array_equal(again[1], first[1])
    with pytest.raises(ValueError, match=r"^xy: 2 cameras"):
        batch.control(seq[0][:2], z[:2], xy_star)


def test_bad_input_names_the_parameter():
    with pytest.raises(ValueError, match=r"^estimator "):
        TrackingIBVS(estimator="ekf")
    with pytest.raises(ValueError, match=r"^measure_var "):
        TrackingIBVS(measure_var=0.0)
    with pytest.raises(ValueError, match=r"^applied "):
        TrackingIBVS().control(np.zeros((4, 2)) + 0.1, 1.0, np.zeros((4, 2)), applied=np.zeros(5))


@pytest.mark.parametrize("estimator", ["kalman", "integral"])
def test_a_partial_reset_restarts_its_rows_and_leaves_the_others_running(estimator):
    """After reset(mask) the masked row computes, call after call, what a fresh controller computes on the
    same inputs (its filter's covariance P and state restarted, not only the first call's), and the other
    rows what a controller never reset computes."""
    rng = np.random.default_rng(6)
    xy_star = np.array([[-0.13, -0.13], [0.13, -0.13], [0.13, 0.13], [-0.13, 0.13]])
    z = np.full((3, 4), 0.8)
    before = [xy_star + rng.normal(0, 0.004, (3, 4, 2)) for _ in range(8)]
    after = [xy_star + rng.normal(0, 0.004, (3, 4, 2)) for _ in range(8)]
    kwargs = {"estimator": estimator, "switch": 1.0}  # the integrator on from the first steps
    reset, kept, fresh = TrackingIBVS(1.5, **kwargs), TrackingIBVS(1.5, **kwargs), TrackingIBVS(1.5, **kwargs)
    for xy in before:
        reset.control(xy, z, xy_star)
        kept.control(xy, z, xy_star)
    reset.reset(np.array([False, True, False]))
    for xy in after:
        out, ref = reset.control(xy, z, xy_star), kept.control(xy, z, xy_star)
        np.testing.assert_array_equal(out[[0, 2]], ref[[0, 2]])
        np.testing.assert_allclose(out[1], fresh.control(xy[1], z[1], xy_star), rtol=1e-12, atol=1e-15)


def test_the_integrator_accumulates_mu_lambda_e_per_step():
    """d^ <- d^ + mu lambda e once ||e||_inf < switch, from the second call of an episode (the first has no
    previous error): for a constant error, d^ after k calls is (k - 1) mu lambda e, at lambda = 2.5 (a
    lambda of 1 would hide a missing gain)."""
    xy_star = np.array([[-0.13, -0.13], [0.13, -0.13], [0.13, 0.13], [-0.13, 0.13]])
    xy = xy_star + np.array([[0.01, -0.004], [0.003, 0.0], [-0.006, 0.002], [0.0, 0.008]])
    ctrl = TrackingIBVS(2.5, estimator="integral", integral_gain=0.03, switch=0.05)
    e = (xy - xy_star).reshape(-1)
    for k in range(1, 6):
        twist = ctrl.control(xy, 0.8, xy_star)
        np.testing.assert_allclose(ctrl.estimate, (k - 1) * 0.03 * 2.5 * e, rtol=1e-12, atol=1e-16)
    L = point_interaction_matrix(xy, np.full(4, 0.8))
    np.testing.assert_allclose(twist, -np.linalg.pinv(L) @ (2.5 * e + ctrl.estimate), rtol=1e-9, atol=1e-12)
    far = TrackingIBVS(2.5, estimator="integral", integral_gain=0.03, switch=0.005)  # ||e||_inf = 0.01
    for _ in range(3):
        far.control(xy, 0.8, xy_star)
    np.testing.assert_array_equal(far.estimate, 0.0)
