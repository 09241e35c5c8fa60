"""2 1/2 D visual servoing (Malis, Chaumette & Boudet 1999) against its published properties, with an
independent expm simulator (numpy + scipy, apart from ibvs_gym.geometry and ibvs_gym.sim)."""

import math

import numpy as np
import pytest
from expm_reference import hat, pose
from scipy.linalg import expm

from ibvs_gym.controllers import HybridVS
from ibvs_gym.controllers.hybrid import homography_motion

SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
Z_STAR, DT = 0.75, 0.04


T_W_O = pose(t=(0, 0, Z_STAR))  # the desired camera is the world frame


def observe(T_w_c):
    P = (np.linalg.inv(T_w_c) @ T_W_O @ np.c_[SQUARE, np.ones(4)].T).T[:, :3]
    return P[:, :2] / P[:, 2:], P[:, 2]


def simulate(ctrl, T_w_c, steps):
    xy_star, z_star = observe(np.eye(4))
    poses, errors = [T_w_c], []
    for _ in range(steps):
        xy, _ = observe(poses[-1])
        twist = ctrl.control(xy, None, xy_star, z_star)
        errors.append(ctrl.error.copy())
        poses.append(poses[-1] @ expm(hat(twist) * DT))
    return np.array(poses), np.array(errors)


def test_homography_gives_the_true_rotation_and_depth_ratio():
    rng = np.random.default_rng(0)
    xy_star, z_star = observe(np.eye(4))
    for _ in range(30):
        T = pose(rng.uniform(-25, 25, 3) * [1, 1, 6], (*rng.uniform(-0.15, 0.15, 2), rng.uniform(-0.4, 0.3)))
        xy, z = observe(T)
        R, H = homography_motion(xy, xy_star)
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-6)  # c*Rc: the current camera in the desired one
        rho = (H @ np.c_[xy_star, np.ones(4)].T)[2]
        np.testing.assert_allclose(rho, z / z_star, rtol=1e-6)  # Z / Z* of every point


@pytest.mark.parametrize("start", [pose((10, -10, 50), (0.15, -0.1, -0.25)), pose((20, 20, 90), (0.3, 0.3, -0.45))])
def test_rotation_follows_the_closed_form_and_the_reference_point_a_straight_line(start):
    """w = -lambda L_w^-1 theta u keeps the axis and shrinks the angle by lambda dt a step exactly (for a
    constant axis, L_w u = u); the reference point's image moves on the chord from its start to its goal."""
    gain = 0.5
    _, errors = simulate(HybridVS(gain), start, 400)
    angle = np.linalg.norm(errors[:, 3:], axis=1)
    # the floor: OpenCV's decomposition of a near-identity homography is good to about 1e-5 rad
    np.testing.assert_allclose(angle, angle[0] * (1 - gain * DT) ** np.arange(len(angle)), rtol=1e-5, atol=2e-4)
    axes = errors[:, 3:] / angle[:, None]
    big = angle > 0.05
    np.testing.assert_allclose(axes[big], np.broadcast_to(axes[0], axes[big].shape), atol=1e-4)
    p = errors[:, :2]  # x_r - x_r*: from p[0] towards 0
    chord = p[0] / np.linalg.norm(p[0])
    off = np.abs(p[:, 0] * chord[1] - p[:, 1] * chord[0])  # distance to the line through p[0] and 0
    assert off.max() < 5e-3 * np.linalg.norm(p[0])  # 0.25 % measured: the discrete steps (lambda dt = 0.02)
    assert np.linalg.norm(errors[-1]) < 1e-3


@pytest.mark.parametrize("deg", [170.0, 180.0])
def test_converges_about_the_optical_axis_without_moving_off_it(deg):
    poses, errors = simulate(HybridVS(1.0), pose((0, 0, deg)), 400)
    assert np.linalg.norm(errors[-1]) < 1e-6
    np.testing.assert_allclose(poses[:, :3, 3], 0.0, atol=1e-6)


def test_a_pure_rotation_gives_its_rotation():
    """With no translation H is a rotation (all singular values equal), where OpenCV's decomposition
    returns NaN; the rotation is then H's nearest rotation (the Gans et al. task 3 start)."""
    xy_star, z_star = observe(np.eye(4))
    for rotvec in ((0, 30, 0), (10, -5, 40), (0, 0, 180)):
        xy, z = observe(pose(rotvec))
        R, H = homography_motion(xy, xy_star)
        np.testing.assert_allclose(R, pose(rotvec)[:3, :3], atol=1e-6)
        np.testing.assert_allclose((H @ np.c_[xy_star, np.ones(4)].T)[2], z / z_star, rtol=1e-6)


def test_degenerate_views_raise_or_get_a_zero_twist():
    xy_star, z_star = observe(np.eye(4))
    line = np.c_[np.linspace(-0.1, 0.1, 4), np.zeros(4)]
    xy = np.stack([observe(pose((0, 0, 20)))[0], line])
    ctrl = HybridVS(1.0, on_failure="zero")
    out = ctrl.control(xy, None, xy_star, z_star)
    assert (out[1] == 0).all() and np.abs(out[0]).max() > 0 and ctrl.failed.tolist() == [False, True]
    with pytest.raises(ValueError, match=r"^xy: no homography"):
        HybridVS(1.0).control(xy, None, xy_star, z_star)
    with pytest.raises(ValueError, match=r"^on_failure "):
        HybridVS(on_failure="skip")


def test_needs_no_current_depth():
    xy_star, z_star = observe(np.eye(4))
    xy, z = observe(pose((5, -5, 30), (0.05, 0.02, -0.2)))
    ctrl = HybridVS(1.0)
    a = ctrl.control(xy, None, xy_star, z_star)
    np.testing.assert_array_equal(a, ctrl.control(xy, 3.0 * z, xy_star, z_star))
    # the desired depth is a scale of the translation only
    b = ctrl.control(xy, None, xy_star, 2.0 * z_star)
    np.testing.assert_allclose(b[3:], a[3:], atol=1e-12)
    assert not np.allclose(b[:3], a[:3])


def test_batched_rows_equal_single_calls():
    xy_star, z_star = observe(np.eye(4))
    rng = np.random.default_rng(2)
    xy = np.stack([observe(pose(rng.uniform(-20, 20, 3), rng.uniform(-0.1, 0.1, 3)))[0] for _ in range(5)])
    ctrl = HybridVS(0.8, max_linear=0.2, max_angular=0.3)
    batch = ctrl.control(xy, None, xy_star, z_star)
    for i in range(5):
        np.testing.assert_array_equal(batch[i], ctrl.control(xy[i], None, xy_star, z_star))


def test_bad_input_names_the_parameter():
    xy_star, z_star = observe(np.eye(4))
    with pytest.raises(ValueError, match=r"^xy: the homography needs at least 4 points"):
        HybridVS().control(xy_star[:3], None, xy_star[:3], z_star[:3])
    with pytest.raises(ValueError, match=r"^gain "):
        HybridVS(gain=0.0)
    with pytest.raises(ValueError, match=r"^Z_star: a point is behind"):
        HybridVS().control(xy_star, None, xy_star, -z_star)
    with pytest.raises(ValueError, match=r"^xy: no homography"):
        line = np.c_[np.linspace(-0.1, 0.1, 4), np.zeros(4)]
        HybridVS().control(line, None, line, z_star)
    assert math.isfinite(HybridVS().control(xy_star, None, xy_star, z_star).sum())


def test_the_error_decays_at_the_gain_for_a_tilted_target_too():
    """The law makes de/dt = -lambda e (Malis et al. 1999): checked by a small expm step of the true camera,
    with the target plane tilted 10 deg in the desired view (the reference point's depth then differs from
    the desired points' mean depth; every other test's desired view is fronto-parallel, where the two agree;
    much more tilt leaves the homography decomposition's choice of solution, which assumes a plane facing
    the desired camera),
    and the rotation part L_w(theta u) theta u = theta u that makes w = -lambda theta u."""
    from ibvs_gym.controllers.hybrid import l_thetau

    T_w_o = pose((10, -6, 10), (0.02, -0.03, Z_STAR))  # the desired camera is the world frame
    P_star = (T_w_o @ np.c_[SQUARE, np.ones(4)].T).T[:, :3]
    z_star = P_star[:, 2]
    assert np.ptp(z_star) > 0.03  # tilted: the depths differ by more than 3 cm

    def see(T_w_c):
        P = (np.linalg.inv(T_w_c) @ T_w_o @ np.c_[SQUARE, np.ones(4)].T).T[:, :3]
        return P[:, :2] / P[:, 2:]

    xy_star, gain, h = see(np.eye(4)), 0.7, 1e-3
    for start in (pose((8, -5, 30), (0.05, -0.04, -0.2)), pose((-12, 6, -70), (-0.08, 0.05, 0.15))):
        ctrl = HybridVS(gain)
        twist = ctrl.control(see(start), None, xy_star, z_star)
        e0 = ctrl.error.copy()
        ctrl.control(see(start @ expm(hat(twist) * h)), None, xy_star, z_star)
        np.testing.assert_allclose((ctrl.error - e0) / h, -gain * e0, rtol=2e-3, atol=1e-6)
    rng = np.random.default_rng(4)
    for tu in rng.uniform(-1.5, 1.5, (20, 3)):
        np.testing.assert_allclose(l_thetau(tu) @ tu, tu, atol=1e-12)


def _observe_target(points, T_w_c):
    P = (np.linalg.inv(T_w_c) @ T_W_O @ np.c_[points, np.ones(len(points))].T).T[:, :3]
    return P[:, :2] / P[:, 2:], P[:, 2]


def test_the_model_based_law_equals_the_homography_law_on_the_square():
    """PBVS(translation="image") takes the rotation and depth ratio from PnP on the model, the homography law
    from the plane's homography: on exact views of the fronto-parallel square's desired pose (whose centroid
    projects to the desired image's centroid, the homography law's reference point) the two twists agree."""
    from ibvs_gym.controllers import PBVS

    rng = np.random.default_rng(3)
    xy_star, z_star = observe(np.eye(4))
    homography, model = HybridVS(2.0), PBVS(SQUARE, 2.0, translation="image")
    for _ in range(40):
        T = pose(rng.uniform(-30, 30, 3), t=rng.uniform(-0.1, 0.1, 3))
        xy, _ = observe(T)
        a = homography.control(xy, None, xy_star, z_star)
        b = model.control(xy, None, xy_star)
        np.testing.assert_allclose(b, a, atol=1e-9)
        np.testing.assert_allclose(model.error, homography.error, atol=1e-9)


def test_the_model_based_law_servos_a_target_with_relief_on_straight_lines():
    """On four points off any plane (where the homography law has no model) the centroid's image error and
    theta u decay as exp(-lambda t) along fixed directions (expm simulator, dt = 1 ms)."""
    from ibvs_gym.controllers import PBVS

    relief = SQUARE + np.array([[0, 0, 0.08], [0, 0, -0.08], [0, 0, 0.08], [0, 0, -0.08]])
    model = PBVS(relief, 1.0, translation="image")
    xy_star, _ = _observe_target(relief, np.eye(4))
    T, dt, errors = pose((10, -8, 40), t=(0.05, -0.04, -0.1)), 2e-3, []
    for _ in range(301):
        xy, _ = _observe_target(relief, T)
        twist = model.control(xy, None, xy_star)
        errors.append(model.error.copy())
        T = T @ expm(hat(twist) * dt)
    errors = np.array(errors)
    # each entry of s - s* decays as exp(-lambda t): to O(dt) over 0.6 s
    np.testing.assert_allclose(errors[300], errors[0] * math.exp(-300 * dt), rtol=2e-2, atol=1e-6)
    for block in (slice(0, 2), slice(3, 6)):  # the centroid's image path and the rotation axis stay put
        first, later = errors[0, block], errors[300, block]
        assert first @ later / (np.linalg.norm(first) * np.linalg.norm(later)) > 1 - 1e-5
