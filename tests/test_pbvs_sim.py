"""PBVS on estimated poses, and the kinematic simulator."""

import numpy as np
import pytest

from ibvs_gym.controllers import IBVS, PBVS, estimate_pose
from ibvs_gym.geometry import se3
from ibvs_gym.sim import KinematicSim, desired_features, run_servo, run_servo_batch, square_target
from ibvs_gym.sim.kinematic import VISP_MAX_ANGULAR

TARGET = square_target(0.2)
T_CD_O = se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0])
T_C_O = se3.from_translation_thetau([0.15, -0.1, 1.0], np.radians([10.0, -10.0, 50.0]))


def test_pose_estimate_is_exact_without_noise(rng):
    for _ in range(20):
        T = se3.from_translation_thetau(
            np.r_[rng.uniform(-0.2, 0.2, 2), rng.uniform(0.5, 2.0)], rng.uniform(-0.5, 0.5, 3)
        )
        xy, _ = desired_features(TARGET, T)
        np.testing.assert_allclose(estimate_pose(TARGET, xy), T, atol=1e-8)
    cube = np.array([[x, y, z] for x in (-0.1, 0.1) for y in (-0.1, 0.1) for z in (0.0, 0.2)])
    xy, _ = desired_features(cube, T_C_O)
    np.testing.assert_allclose(estimate_pose(cube, xy), T_C_O, atol=1e-8)  # non-coplanar: SQPnP


def test_pbvs_camera_law_moves_on_a_straight_line():
    result = run_servo(
        PBVS(TARGET, 0.5, translation="camera"),
        TARGET,
        T_C_O,
        T_CD_O,
        dt=0.004,
        max_linear=None,
        max_angular=None,
        max_iterations=5000,
    )
    assert result.converged
    assert result.path_length == pytest.approx(result.straight_line, rel=1e-6)
    # and it ends at the desired pose
    final_T_c_o = se3.inverse(result.poses[-1]) @ T_C_O
    np.testing.assert_allclose(final_T_c_o, T_CD_O, atol=0.02)  # ||s - s*||^2 < 1e-4 leaves ~0.01


def test_pbvs_object_law_moves_the_target_origin_on_a_straight_image_line():
    result = run_servo(
        PBVS(TARGET, 0.5, translation="object"),
        TARGET,
        T_C_O,
        T_CD_O,
        dt=0.004,
        max_linear=None,
        max_angular=None,
        max_iterations=5000,
    )
    assert result.converged
    origin = np.array([(se3.inverse(T) @ T_C_O)[:3, 3] for T in result.poses])
    xy0 = origin[:, :2] / origin[:, 2:]
    d = xy0[-1] - xy0[0]
    normal = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    assert np.abs((xy0 - xy0[0]) @ normal).max() < 1e-3 * np.linalg.norm(d)


def test_pbvs_batched_equals_single(rng):
    xys, _ = desired_features(TARGET, T_CD_O)
    poses = se3.from_translation_thetau(
        np.c_[rng.uniform(-0.1, 0.1, (8, 2)), rng.uniform(0.6, 1.2, 8)], rng.uniform(-0.4, 0.4, (8, 3))
    )
    xy = np.array([desired_features(TARGET, T)[0] for T in poses])
    for translation in ("camera", "object"):
        ctrl = PBVS(TARGET, 0.5, translation=translation)
        single = np.array([ctrl.control(x, None, xys) for x in xy])
        np.testing.assert_allclose(ctrl.control(xy, None, xys), single, atol=1e-12)


def test_pbvs_rejects_bad_input():
    with pytest.raises(ValueError, match=r"^translation "):
        PBVS(TARGET, translation="world")
    with pytest.raises(ValueError, match=r"^object_points"):
        PBVS(TARGET[:3])
    with pytest.raises(ValueError, match=r"^gain "):
        PBVS(TARGET, gain=-1.0)
    with pytest.raises(ValueError, match=r"^xy must have 4 points"):
        PBVS(TARGET).control(np.zeros((5, 2)), None, np.zeros((5, 2)))


def test_sim_integrates_in_the_body_frame():
    sim = KinematicSim(TARGET, dt=0.5, max_linear=None, max_angular=None)
    sim.reset(T_C_O)
    twist = np.array([[0.1, -0.2, 0.3, 0.2, 0.1, -0.3]])
    sim.step(twist)
    np.testing.assert_allclose(sim.T_w_c[0], se3.exp(twist[0] * 0.5), atol=1e-15)
    np.testing.assert_allclose(sim.T_c_o[0], se3.inverse(se3.exp(twist[0] * 0.5)) @ T_C_O, atol=1e-14)
    xy, Z = sim.observe()
    P_c = (sim.T_c_o[0] @ np.c_[TARGET, np.ones(4)].T).T[:, :3]
    np.testing.assert_allclose(Z[0], P_c[:, 2], rtol=1e-14)
    np.testing.assert_allclose(xy[0], P_c[:, :2] / P_c[:, 2:], rtol=1e-13)


def test_sim_saturates_by_one_factor():
    sim = KinematicSim(TARGET)
    sim.reset(T_C_O)
    applied = sim.step(np.array([[2.0, 0.5, 0.0, 0.0, 0.0, 3.0]]))
    scale = min(1.0 / 2.0, VISP_MAX_ANGULAR / 3.0)
    np.testing.assert_allclose(applied[0], np.array([2.0, 0.5, 0.0, 0.0, 0.0, 3.0]) * scale)


def test_sim_batched_equals_single(rng):
    b = 16
    T = se3.from_translation_thetau(
        np.c_[rng.uniform(-0.2, 0.2, (b, 2)), rng.uniform(0.6, 1.5, b)], rng.uniform(-0.5, 0.5, (b, 3))
    )
    batch = KinematicSim(TARGET)
    batch.reset(T)
    singles = [KinematicSim(TARGET) for _ in range(b)]
    for s, t in zip(singles, T, strict=True):
        s.reset(t)
    xys, Zs = desired_features(TARGET, T_CD_O)
    ctrl = IBVS("current", 0.5)
    for _ in range(30):
        xy, Z = batch.observe()
        batch.step(ctrl.control(xy, Z, xys, Zs))
        for s in singles:
            x1, z1 = s.observe()
            s.step(ctrl.control(x1[0], z1[0], xys, Zs)[None])
    np.testing.assert_allclose(batch.T_w_c, np.array([s.T_w_c[0] for s in singles]), atol=1e-9)


def test_moving_target_follows_its_twist():
    sim = KinematicSim(TARGET, dt=0.1)
    tw = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.1])
    sim.reset(T_C_O, target_twist=tw)
    for _ in range(10):
        sim.step(np.zeros((1, 6)))
    np.testing.assert_allclose(sim.T_w_o[0], T_C_O @ se3.exp(tw * 1.0), atol=1e-12)


def test_run_servo_failure_reasons():
    r = run_servo(IBVS("current", 0.5), TARGET, T_C_O, T_CD_O, max_iterations=5)
    assert (r.reason, r.converged, r.iterations) == ("max_iterations", False, 5)
    behind = se3.from_translation_thetau([0, 0, -1.0], [0, 0, 0])
    assert run_servo(IBVS(), TARGET, behind, T_CD_O).reason == "behind_camera"
    far = se3.from_translation_thetau([0, 0, 150.0], [0, 0, 0])
    assert run_servo(IBVS(), TARGET, far, T_CD_O).reason == "too_far"
    with pytest.raises(ValueError, match=r"^max_iterations "):
        run_servo(IBVS(), TARGET, T_C_O, T_CD_O, max_iterations=-1)
    with pytest.raises(ValueError, match=r"^dt "):
        KinematicSim(TARGET, dt=0.0)
    with pytest.raises(ValueError, match=r"^twist must be finite"):
        sim = KinematicSim(TARGET)
        sim.reset(T_C_O)
        sim.step(np.full((1, 6), np.nan))


@pytest.mark.parametrize("deg", [0.0, 45.0, 90.0, 170.0, 180.0])
def test_pose_estimate_of_fronto_parallel_rotations(deg):
    """IPPE alone returns NaN for some of these (OpenCV 5.1); the estimate must not."""
    T = se3.from_translation_thetau([0, 0, 0.75], [0, 0, np.radians(deg)])
    xy, _ = desired_features(TARGET, T)
    np.testing.assert_allclose(estimate_pose(TARGET, xy), T, atol=1e-7)


@pytest.mark.parametrize(
    "name",
    [
        "IBVS current",
        "IBVS mean",
        "IBVS current continuous",
        "IBVS current DLS",
        "IBVS current adaptive",
        "PBVS camera",
    ],
)
def test_run_servo_batch_equals_separate_runs(name):
    """One batched loop over starts that end differently (converged early, out of view, max
    iterations, behind the camera at the start) gives each run's record of run_servo, bit for bit."""
    from ibvs_gym.baselines import controller
    from ibvs_gym.camera import PinholeCamera

    target = square_target(0.2)
    T_cd_o = se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0])
    starts = np.stack([
        se3.from_translation_thetau([0.02, -0.01, 0.8], [0.05, -0.03, 0.3]),  # easy
        se3.from_translation_thetau([0.0, 0.0, 0.75], [0.0, 0.0, np.radians(170)]),  # large rotation
        se3.from_translation_thetau([0.25, 0.1, 0.6], [0.1, 0.2, 0.5]),  # near the border
        se3.from_translation_thetau([0.0, 0.0, -0.5], [0.0, 0.0, 0.0]),  # target behind the camera
    ])  # fmt: skip
    cam = PinholeCamera(fx=800, fy=800, cx=320, cy=240, width=640, height=480)
    ctrl = controller(name, target)
    kw = {"max_iterations": 120, "camera": cam}
    batch = run_servo_batch(ctrl, target, starts, T_cd_o, **kw)
    reasons = set()
    for T, got in zip(starts, batch, strict=True):
        want = run_servo(controller(name, target), target, T, T_cd_o, **kw)
        reasons.add(want.reason)
        assert (got.reason, got.iterations) == (want.reason, want.iterations)
        for field in ("errors", "poses", "twists", "xy"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
        assert (got.min_depth, got.max_depth, got.path_length) == (want.min_depth, want.max_depth, want.path_length)
    assert len(reasons) >= 3, reasons  # the runs really end differently


def test_pbvs_gives_a_zero_twist_for_a_view_without_a_pose_when_asked(rng):
    """on_failure="zero": a degenerate view (collinear points) in a batch gets a zero twist, marked in
    ``failed``; the other rows are exactly those of the default law; on_failure="raise" still raises."""
    from ibvs_gym.controllers import PBVS
    from ibvs_gym.geometry import se3
    from ibvs_gym.sim import desired_features, square_target

    target = square_target(0.2)
    xy_star, _ = desired_features(target, se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0]))
    views = np.stack([desired_features(target, se3.from_translation_thetau(
        [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.6, 1.2)], rng.uniform(-0.3, 0.3, 3)))[0]
        for _ in range(4)])  # fmt: skip
    bad = views.copy()
    bad[2] = np.linspace([-0.1, -0.05], [0.1, 0.05], 4)  # four points on one line
    law = PBVS(target, 1.0, on_failure="zero")
    twist = law.control(bad, None, xy_star)
    assert law.failed.tolist() == [False, False, True, False]
    np.testing.assert_array_equal(twist[2], np.zeros(6))
    good = PBVS(target, 1.0).control(views[[0, 1, 3]], None, xy_star)
    np.testing.assert_array_equal(twist[[0, 1, 3]], good)
    with pytest.raises(ValueError, match="collinear"):
        PBVS(target, 1.0).control(bad, None, xy_star)
    with pytest.raises(ValueError, match="on_failure"):
        PBVS(target, 1.0, on_failure="ignore")


def test_pbvs_policy_acts_on_a_degenerate_view_instead_of_aborting_the_batch():
    """Non-coplanar points with 25 % intrinsics error (where PnP met coincident or collinear views and
    PBVSPolicy aborted the whole evaluation): the episodes now run to their ends."""
    from ibvs_gym.envs import PointServoVectorEnv
    from ibvs_gym.evaluation import evaluate_batch
    from ibvs_gym.policies import PBVSPolicy

    relief = np.array([[-0.1, -0.1, 0.08], [0.1, -0.1, -0.08], [0.1, 0.1, 0.08], [-0.1, 0.1, -0.08]])
    kwargs = {"object_points": relief, "intrinsics_error": 0.25}
    policy = PBVSPolicy.from_env(PointServoVectorEnv(1, tier="large_rotation_noisy", **kwargs), gain=4.0)
    flat = policy.predict(np.zeros((1, policy.layout.dim), np.float32))[0]  # every point at the centre
    np.testing.assert_array_equal(flat, np.zeros((1, 6)))
    # a view of four points on a line, among ordinary ones: the batch's other rows still get their twists
    venv = PointServoVectorEnv(3, tier="large_rotation_noisy", **kwargs)
    obs, _ = venv.reset(seed=0)
    line = obs.copy()
    line[1, : 2 * 4] = np.c_[np.linspace(-0.1, 0.1, 4), np.zeros(4)].ravel()
    acts = policy.predict(line)[0]
    assert (acts[1] == 0).all() and np.abs(acts[[0, 2]]).max() > 0 and policy.controller.failed.tolist() == [0, 1, 0]
    (recs,) = evaluate_batch(policy, "PBVS", [("large_rotation_noisy", kwargs)], 130, 4 * 10**6)
    assert len(recs) == 130 and all(r.steps >= 1 for r in recs)
    policy.controller.on_failure = "raise"  # what aborted the batch before
    with pytest.raises(ValueError, match="collinear"):
        policy.predict(line)


def test_pnp_of_a_target_with_relief_recovers_every_exact_view():
    """Four points off any plane, 2000 exact views: the pose of least reprojection error among OpenCV's
    solvers is the true one (SQPnP alone returns, with ok = True, a pose far off on some of them)."""
    from scipy.spatial.transform import Rotation

    from ibvs_gym.controllers.pbvs import estimate_poses

    relief = np.array([[-0.1, -0.1, 0.08], [0.1, -0.1, -0.08], [0.1, 0.1, 0.08], [-0.1, 0.1, -0.08]])
    rng = np.random.default_rng(5)
    R = Rotation.from_rotvec(rng.uniform(-1, 1, (2000, 3)) * [0.4, 0.4, 1.5]).as_matrix()
    t = np.c_[rng.uniform(-0.15, 0.15, (2000, 2)), rng.uniform(0.5, 1.2, 2000)]
    P = np.einsum("bij,nj->bni", R, relief) + t[:, None]
    T = estimate_poses(relief, P[..., :2] / P[..., 2:])
    np.testing.assert_allclose(T[:, :3, :3], R, atol=1e-6)
    np.testing.assert_allclose(T[:, :3, 3], t, atol=1e-6)
