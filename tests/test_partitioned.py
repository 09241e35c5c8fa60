"""Partitioned IBVS (Corke & Hutchinson, IEEE T-RA 2001) against closed forms and an independent simulator.

The simulator here is numpy + scipy.linalg.expm on 4x4 matrices (the camera moves by
T_w_c <- T_w_c expm(hat(twist) dt)), written apart from ibvs_gym.geometry and ibvs_gym.sim.
"""

import math

import gymnasium as gym
import numpy as np
import pytest
from expm_reference import hat
from scipy.linalg import expm

from ibvs_gym.controllers import IBVS, PartitionedIBVS
from ibvs_gym.controllers.partitioned import polygon_sigma, segment_angle
from ibvs_gym.policies import PartitionedIBVSPolicy

Z_STAR = 0.75
SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
DT = 0.04


def rot(axis, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def pose(R=None, t=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.eye(3) if R is None else R, t
    return T


#: the target in the world; the desired camera is the world frame (the target 0.75 m ahead)
T_W_O = pose(t=(0, 0, Z_STAR))


def observe(T_w_c, points=SQUARE):
    P = (np.linalg.inv(T_w_c) @ T_W_O @ np.c_[points, np.ones(len(points))].T).T[:, :3]
    return P[:, :2] / P[:, 2:], P[:, 2]


def simulate(controller, T_w_c, steps=600, tol=1e-10):
    """(poses, observations) of the closed loop from the camera pose T_w_c; no saturation."""
    xy_star, z_star = observe(np.eye(4))
    poses, obs = [T_w_c], []
    for _ in range(steps):
        xy, z = observe(poses[-1])
        obs.append((xy, z))
        if np.sum((xy - xy_star) ** 2) < tol:
            break
        twist = controller.control(xy, z, xy_star, z_star)
        poses.append(poses[-1] @ expm(hat(twist) * DT))
    return np.array(poses), obs


#: Gans, Corke & Hutchinson's canonical tasks (ICRA 2002, "Performance tests for partitioned
#: approaches to visual servo control"), as camera start poses in the desired camera's frame.
CANONICAL = {
    "optical-axis rotation 160 deg": pose(rot(2, 160)),
    "optical-axis translation 0.75 m back": pose(t=(0, 0, -0.75)),
    "rotation 30 deg about the camera's y axis": pose(rot(1, 30)),
    "combined": pose(rot(2, 120) @ rot(0, 15) @ rot(1, -10), t=(0.1, -0.05, -0.3)),
}


@pytest.mark.parametrize("deg", [30.0, 90.0, 170.0, 180.0])
def test_optical_axis_rotation_follows_the_closed_form_without_moving_the_camera_centre(deg):
    """A pure rotation about the optical axis turns every image segment by -w_z dt a step, so with
    w_z = gain_rz * alpha the angle error is alpha_k = (1 - gain_rz dt)^k alpha_0, while the area
    (hence v_z) and, by the square's symmetry, the four-axis part stay zero: the camera never moves
    off its centre (plain IBVS retreats to Z*/cos(theta/2) here)."""
    ctrl = PartitionedIBVS(gain=1.0, gain_rz=2.0)
    xy_star, _ = observe(np.eye(4))
    pair = np.array([[0, 2]])  # the longest desired segment: a diagonal
    poses, obs = simulate(ctrl, pose(rot(2, deg)), steps=200)
    alpha0 = None
    for k, (xy, _) in enumerate(obs):
        a = segment_angle(xy[None], pair)[0] - segment_angle(xy_star[None], pair)[0]
        a = abs(math.remainder(a, 2 * math.pi))
        alpha0 = a if alpha0 is None else alpha0
        assert a == pytest.approx(alpha0 * (1 - 2.0 * DT) ** k, abs=1e-9)
    assert alpha0 == pytest.approx(math.radians(deg), abs=1e-9)
    np.testing.assert_allclose(poses[:, :3, 3], 0.0, atol=1e-9)


@pytest.mark.parametrize("deg", [170.0, 180.0])
def test_170_and_180_degrees_converge_with_the_depth_within_2_percent(deg):
    from ibvs_gym.sim import run_servo, square_target

    T_c_o = pose(rot(2, deg), (0, 0, Z_STAR))
    result = run_servo(PartitionedIBVS(0.5), square_target(0.2), T_c_o, pose(t=(0, 0, Z_STAR)), max_iterations=3000)
    assert result.converged
    assert 0.98 * Z_STAR <= result.min_depth and result.max_depth <= 1.02 * Z_STAR
    plain = run_servo(IBVS("current", 0.5), square_target(0.2), T_c_o, pose(t=(0, 0, Z_STAR)), max_iterations=3000)
    assert plain.max_depth > 5 * Z_STAR  # the retreat that the partition removes


def test_the_papers_residual_leaves_the_axis_from_170_degrees_and_the_consistent_one_does_not():
    """The module docstring's measurement: Corke & Hutchinson's literal four-axis residual
    gain e + L_z (v_z, w_z) keeps a tangential pattern after a large rotation that drives the camera
    sideways; the consistent residual s - k R(alpha) s* does not."""
    from ibvs_gym.sim import run_servo, square_target

    T_c_o, T_cd_o = pose(rot(2, 170), (0, 0, Z_STAR)), pose(t=(0, 0, Z_STAR))
    paper = run_servo(PartitionedIBVS(0.5, residual="paper"), square_target(0.2), T_c_o, T_cd_o, max_iterations=3000)
    ours = run_servo(PartitionedIBVS(0.5), square_target(0.2), T_c_o, T_cd_o, max_iterations=3000)
    assert paper.converged and ours.converged
    assert np.abs(paper.poses[:, :2, 3]).max() > 0.4 and paper.min_depth < 0.6
    assert np.abs(ours.poses[:, :2, 3]).max() < 1e-9


def test_translation_along_the_axis_follows_its_recurrence():
    """From 0.75 m behind the goal the camera moves along the axis only, and its depth follows
    Z_{k+1} = Z_k - gain_z dt Z* ln(Z_k / Z*) exactly (v_z = gain_z Z* ln(sigma*/sigma), sigma ~ 1/Z)."""
    ctrl = PartitionedIBVS(gain=1.0, gain_z=1.5)
    poses, _ = simulate(ctrl, pose(t=(0, 0, -0.75)), steps=300)
    z = Z_STAR - poses[:, 2, 3]
    expected = [z[0]]
    for _ in range(len(z) - 1):
        expected.append(expected[-1] - 1.5 * DT * Z_STAR * math.log(expected[-1] / Z_STAR))
    np.testing.assert_allclose(z, expected, rtol=1e-9)
    np.testing.assert_allclose(poses[:, :2, 3], 0.0, atol=1e-12)
    np.testing.assert_allclose(poses[:, :3, :3], np.broadcast_to(np.eye(3), (len(poses), 3, 3)), atol=1e-12)


@pytest.mark.parametrize("task", list(CANONICAL))
def test_canonical_tasks_converge(task):
    _, obs = simulate(PartitionedIBVS(0.5), CANONICAL[task], steps=1500, tol=1e-8)
    xy_star, _ = observe(np.eye(4))
    assert np.sum((obs[-1][0] - xy_star) ** 2) < 1e-8, task
    depths = np.array([z.mean() for _, z in obs])
    assert depths.max() < 1.1 * max(depths[0], Z_STAR), task  # no retreat beyond the start or the goal


def test_feature_jacobians_by_finite_differences():
    """theta_z and ln sigma under the z-axis twists, by finite differences of an expm motion from
    random fronto-parallel views: d theta / d w_z = -1 and d theta / d v_z = 0 (any view);
    d ln sigma / d v_z = 1 / Z and d ln sigma / d w_z = 0 (a target parallel to the image)."""
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(20):
        T = pose(rot(2, rng.uniform(-180, 180)), (*rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.5, 0.3)))
        xy, z = observe(T)
        pair, order = np.array([[0, 2]]), np.array([[0, 1, 2, 3]])
        theta, log_s = segment_angle(xy[None], pair)[0], math.log(polygon_sigma(xy[None], order)[0])
        for axis, d_theta, d_log_s in ((2, 0.0, 1.0 / z.mean()), (5, -1.0, 0.0)):
            twist = np.zeros(6)
            twist[axis] = 1.0
            moved, _ = observe(T @ expm(hat(twist) * h))
            dt_ = (segment_angle(moved[None], pair)[0] - theta) / h
            ds_ = (math.log(polygon_sigma(moved[None], order)[0]) - log_s) / h
            assert dt_ == pytest.approx(d_theta, abs=1e-5) and ds_ == pytest.approx(d_log_s, rel=1e-5, abs=1e-5)


def test_batched_rows_equal_single_calls():
    rng = np.random.default_rng(1)
    xy_star, z_star = observe(np.eye(4))
    views = [
        observe(
            pose(
                rot(2, rng.uniform(-180, 180)) @ rot(0, rng.uniform(-15, 15)),
                (*rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.5, 0.2)),
            )
        )
        for _ in range(6)
    ]
    xy, z = np.stack([v[0] for v in views]), np.stack([v[1] for v in views])
    for interaction in ("current", "desired", "mean"):
        ctrl = PartitionedIBVS(0.7, interaction=interaction, max_linear=0.3, max_angular=0.5)
        batch = ctrl.control(xy, z, xy_star, z_star)
        for i in range(len(views)):
            np.testing.assert_array_equal(batch[i], ctrl.control(xy[i], z[i], xy_star, z_star))
        assert np.abs(batch[:, :3]).max() <= 0.3 + 1e-12 and np.abs(batch[:, 3:]).max() <= 0.5 + 1e-12


def test_bad_input_names_the_parameter():
    xy_star, z_star = observe(np.eye(4))
    with pytest.raises(ValueError, match=r"^interaction "):
        PartitionedIBVS(interaction="mpj")
    with pytest.raises(ValueError, match=r"^residual "):
        PartitionedIBVS(residual="literal")
    with pytest.raises(ValueError, match=r"^gain "):
        PartitionedIBVS(gain=-1.0)
    with pytest.raises(ValueError, match=r"^gain_z "):
        PartitionedIBVS(gain_z=0.0)
    with pytest.raises(ValueError, match=r"^xy: partitioned IBVS needs at least 3 points"):
        PartitionedIBVS().control(xy_star[:2], z_star[:2], xy_star[:2], z_star[:2])
    with pytest.raises(ValueError, match=r"^Z is required"):
        PartitionedIBVS().control(xy_star, None, xy_star, None)
    with pytest.raises(ValueError, match=r"^Z_star is required"):
        PartitionedIBVS(interaction="mean").control(xy_star, z_star, xy_star, None)
    with pytest.raises(ValueError, match=r"^Z: a point is behind"):
        PartitionedIBVS().control(xy_star, -z_star, xy_star, z_star)
    with pytest.raises(ValueError, match=r"^xy must be finite"):
        PartitionedIBVS().control(np.full((4, 2), np.nan), z_star, xy_star, z_star)


def test_policy_from_env_servoes_the_nominal_tier():
    env = gym.make("ibvs_gym/PointServo-v0")
    policy = PartitionedIBVSPolicy.from_env(env, gain=4.0)
    successes = 0
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
            done = term or trunc
        successes += info["is_success"]
    assert successes == 10


@pytest.mark.parametrize("interaction", ["current", "desired", "mean"])
def test_the_four_axis_part_is_the_pseudo_inverse_of_the_chosen_matrix_in_closed_form(interaction):
    """A camera offset parallel to the target keeps area and angle (v_z = w_z = 0), so the four-axis part is
    -lambda L_xy^+ (s - s*) of the chosen matrix: L(s, Z), L(s*, Z*) or their mean, (L + L*) / 2, each built
    here from the point matrix's rows by numpy alone. A mean without its 1/2 doubles the matrix and halves
    the twist; a gain != 1 and unequal current and desired views tell every choice apart."""

    def rows(xy, Z):
        return np.concatenate([[[-1 / z, 0, x / z, x * y, -(1 + x * x), y], [0, -1 / z, y / z, 1 + y * y, -x * y, -x]]
                               for (x, y), z in zip(xy, Z, strict=True)])  # fmt: skip

    xy_star, z_star = observe(np.eye(4))
    xy, z = observe(pose(t=(0.07, -0.04, 0.0)))
    np.testing.assert_allclose(z, z_star)  # parallel to the plane: the same depths, area and angle
    L = {"current": rows(xy, z), "desired": rows(xy_star, z_star)}
    L["mean"] = 0.5 * (L["current"] + L["desired"])
    gain = 0.6
    expected = -np.linalg.pinv(L[interaction][:, [0, 1, 3, 4]]) @ (gain * (xy - xy_star).reshape(-1))
    twist = PartitionedIBVS(gain=gain, interaction=interaction).control(xy, z, xy_star, z_star)
    np.testing.assert_allclose(twist[[2, 5]], 0.0, atol=1e-12)
    np.testing.assert_allclose(twist[[0, 1, 3, 4]], expected, rtol=1e-9, atol=1e-12)
    assert np.abs(expected[:2]).min() > 1e-3  # a real translation to get right
