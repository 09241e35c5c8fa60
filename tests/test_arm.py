"""The MuJoCo eye-in-hand arm (ArmServo-v0) against independent facts: Universal Robots' DH forward
kinematics written here in numpy, finite differences of it for the Jacobian, the free-flying camera's
exp integration, the pinhole projection against marker centroids detected in MuJoCo's rendered images."""

import math

import gymnasium as gym
import numpy as np
import pytest
from vector_check import assert_registered_vector_equals_singles, check_env_both

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.arm.detect import detect
from ibvs_gym.arm.ik import IKFailed, solve_ik
from ibvs_gym.arm.plant import HOME
from ibvs_gym.arm.scene import T_F_C, T_W_O, build_scene, mujoco, site_pose
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.envs.core import polygon_target
from ibvs_gym.envs.scenarios import get_tier

# Universal Robots' published DH parameters of the UR5e (standard convention)
DH_D = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
DH_A = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
DH_ALPHA = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]
T_W_BASE = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.8], [0, 0, 0, 1]])  # the pedestal's top


def dh_flange(q):
    T = T_W_BASE.copy()
    for th, d, a, al in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(al), math.sin(al)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d],
                          [0, 0, 0, 1]])  # fmt: skip
    return T


@pytest.fixture(scope="module")
def scene():
    return build_scene(PinholeCamera(), polygon_target(4))


def test_flange_and_camera_follow_the_ur5e_dh_model(scene, rng):
    d = mujoco.MjData(scene.model)
    for _ in range(50):
        q = rng.uniform(-math.pi, math.pi, 6)
        d.qpos[:] = q
        mujoco.mj_kinematics(scene.model, d)
        np.testing.assert_allclose(site_pose(d, scene.flange_site), dh_flange(q), atol=1e-9)
        np.testing.assert_allclose(site_pose(d, scene.camera_site), dh_flange(q) @ T_F_C, atol=1e-9)


def test_camera_jacobian_is_the_finite_difference_of_the_dh_model(scene, rng):
    """MuJoCo's site Jacobian (world frame, as the plant uses it) against central differences of the
    numpy DH model: the linear rows differentiate the position, the angular rows log(R(q+h) R(q-h)^T)."""
    from ibvs_gym.arm.ik import camera_jacobian

    d = mujoco.MjData(scene.model)
    J = np.empty((6, 6))
    for _ in range(10):
        q = rng.uniform(-math.pi, math.pi, 6)
        d.qpos[:] = q
        mujoco.mj_kinematics(scene.model, d)
        mujoco.mj_comPos(scene.model, d)
        camera_jacobian(scene.model, d, scene.camera_site, J)
        h = 1e-6
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = h
            Tp, Tm = dh_flange(q + dq) @ T_F_C, dh_flange(q - dq) @ T_F_C
            lin = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            W = (Tp[:3, :3] @ Tm[:3, :3].T - np.eye(3)) / (2 * h)  # skew(w) to first order
            ang = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2
            np.testing.assert_allclose(J[:3, j], lin, atol=1e-6)
            np.testing.assert_allclose(J[3:, j], ang, atol=1e-6)


def test_ik_reaches_the_desired_pose_and_keeps_its_branch(scene):
    d = mujoco.MjData(scene.model)
    T_cd_o = np.eye(4)
    T_cd_o[2, 3] = 0.75
    T_w_cd = T_W_O @ np.linalg.inv(T_cd_o)
    q = solve_ik(scene, d, T_w_cd, HOME)
    np.testing.assert_allclose(dh_flange(q) @ T_F_C, T_w_cd, atol=1e-6)
    np.testing.assert_allclose(T_w_cd[:3, 3], [0.55, 0.0, 0.754], atol=1e-12)  # 0.75 m above the plate
    assert np.abs(q - HOME).max() < 0.01  # the elbow-up, wrist-down branch of HOME


def test_compiled_least_squares_and_singularity_check_against_numpy(rng):
    """The plant's kernels against numpy written apart: qdot = J^T solve(J J^T + mu^2 I, (R v, R w)),
    scaled to the joint speed; the smallest singular value's test against the SVD; the site pose."""
    from ibvs_gym.arm.kernels import dls_joint_velocities, singular_below, site_pose_in
    from ibvs_gym.geometry import se3

    out = np.empty(6)
    for trial in range(200):
        J = rng.normal(size=(6, 6)) * rng.uniform(0.05, 2.0)
        R = se3.exp(np.r_[0.0, 0.0, 0.0, rng.normal(size=3)])[:3, :3]
        twist, mu, speed = rng.normal(size=6), rng.uniform(0.0, 0.1), rng.uniform(0.5, 20.0)
        xi = np.r_[R @ twist[:3], R @ twist[3:]]
        want = J.T @ np.linalg.solve(J @ J.T + mu**2 * np.eye(6), xi)
        want = want / max(np.abs(want).max() / speed, 1.0)
        dls_joint_velocities(J, R, twist, mu, speed, out)
        np.testing.assert_allclose(out, want, rtol=1e-9, atol=1e-12, err_msg=str(trial))
        # J with a chosen smallest singular value, either side of the threshold
        U, _, Vt = np.linalg.svd(rng.normal(size=(6, 6)))
        sv = np.r_[rng.uniform(0.5, 2.0, 5), rng.choice([0.0099, 0.0101, 1e-5])]
        Js = U @ np.diag(sv) @ Vt
        assert singular_below(Js, 0.01) == (np.linalg.svd(Js, compute_uv=False)[-1] < 0.01), sv
        T_inv, T = (se3.exp(rng.normal(size=6)) for _ in range(2))
        pose = np.empty((4, 4))
        site_pose_in(T_inv, T[:3, :3].ravel(), T[:3, 3].copy(), pose)
        np.testing.assert_allclose(pose, T_inv @ T, atol=1e-12)
    with pytest.raises(ValueError, match="damping"):
        dls_joint_velocities(np.zeros((6, 6)), np.eye(3), np.ones(6), 0.0, 1.0, out)


def test_kinematic_mode_moves_the_camera_as_the_free_flying_camera():
    """The same actions from the same start: ArmServo's kinematic camera stays within 1 mm and 0.1 deg of
    PointServo's exp(twist dt) integration over 20 steps (the Jacobian re-evaluated at 8 substeps)."""
    arm = gym.make("ibvs_gym/ArmServo-v0", mode="kinematic", substeps=8, damping=0.0).unwrapped
    free = PointServoVectorEnv(1, max_episode_steps=None)
    arm.reset(seed=3)
    start = arm.true_state().T_c_o
    free.reset(seed=0, options={"T_c_o": start[0]})
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (20, 6))
    for a in actions:
        arm.step(a.astype(np.float32))
        free.step(a[None].astype(np.float32))
        Ta, Tf = arm.true_state().T_w_c[0], free.true_state().T_w_c[0]
        assert np.linalg.norm(Ta[:3, 3] - Tf[:3, 3]) < 1e-3
        assert math.degrees(math.acos(min(1.0, (np.trace(Ta[:3, :3].T @ Tf[:3, :3]) - 1) / 2))) < 0.1


@pytest.mark.parametrize(
    "f, cx, cy, width, height", [(800, 320.0, 240.0, 640, 480), (800, 300.0, 255.0, 640, 480), (80, 30.0, 33.0, 64, 64)]
)
def test_rendered_marker_centroids_agree_with_the_pinhole_projection(f, cx, cy, width, height, rng):
    """Over 100 random nominal starts (that the arm reaches), each marker's centroid detected in MuJoCo's
    image (``detect``: its hue, OpenCV connected components; pixel index i covers [i, i + 1) in
    continuous coordinates, so its centre is i + 0.5) lies within 0.5 px of the pinhole projection of
    its site with the PinholeCamera's intrinsics, centred and off-centre, and in a 64x64 image (its
    markers larger: ``marker_radius_for``). Measured at 640x480: the mean offset 0.003 px, the largest
    0.18 px; a principal point of the wrong sign fails it."""
    cam = PinholeCamera(fx=f, fy=f, cx=cx, cy=cy, width=width, height=height)
    pts = polygon_target(4)
    sc = build_scene(cam, pts)
    d = mujoco.MjData(sc.model)
    T_cd_o = np.eye(4)
    T_cd_o[2, 3] = 0.75
    q_home = solve_ik(sc, d, T_W_O @ np.linalg.inv(T_cd_o), HOME)
    tier = get_tier("nominal")
    renderer = mujoco.Renderer(sc.model, cam.height, cam.width)
    worst, done = 0.0, 0
    try:
        for i in range(200):
            T_c_o = tier.sample_poses([np.random.default_rng(i)], cam, pts, T_cd_o, 20.0)[0]
            try:
                d.qpos[:] = solve_ik(sc, d, T_W_O @ np.linalg.inv(T_c_o), q_home)
            except IKFailed:
                continue  # out of the arm's reach (the env redraws these)
            mujoco.mj_kinematics(sc.model, d)
            mujoco.mj_camlight(sc.model, d)
            T_c_w = np.linalg.inv(site_pose(d, sc.camera_site))
            P = (T_c_w @ np.c_[d.site_xpos[sc.marker_sites], np.ones(4)].T).T[:, :3]
            uv = cam.to_pixels(P[:, :2] / P[:, 2:])
            renderer.update_scene(d, camera=sc.eye_camera)
            found, ok = detect(renderer.render(), 4)
            assert ok.all(), i
            worst = max(worst, float(np.linalg.norm(found - uv, axis=1).max()))  # point by point
            done += 1
            if done == 100:
                break
    finally:
        renderer.close()
    assert done == 100 and worst < 0.5, worst


def test_env_checkers_determinism_and_bad_input():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("ibvs_gym/ArmServo-v0")
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(gym.make("ibvs_gym/ArmServo-v0").unwrapped)
    runs = []
    for _ in range(2):
        e = gym.make("ibvs_gym/ArmServo-v0")
        obs, _ = e.reset(seed=11)
        trace = [obs]
        rng = np.random.default_rng(1)
        for _ in range(15):
            trace.append(e.step(rng.uniform(-0.5, 0.5, 6).astype(np.float32))[0])
        runs.append(np.array(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    with pytest.raises(ValueError, match=r"^mode "):
        gym.make("ibvs_gym/ArmServo-v0", mode="dynamic")
    with pytest.raises(ValueError, match=r"^substeps "):
        gym.make("ibvs_gym/ArmServo-v0", substeps=0)
    far = np.eye(4)
    far[2, 3] = 3.0  # 3 m from the plate: beyond the arm's reach
    with pytest.raises(ValueError, match=r"^options\['T_c_o'\]: .*reach"):
        gym.make("ibvs_gym/ArmServo-v0").reset(seed=0, options={"T_c_o": far})
    with pytest.raises(ValueError, match=r"^tier: .*fixed"):
        gym.make("ibvs_gym/ArmServo-v0", tier="tracking").reset(seed=0)


@pytest.mark.parametrize("mode", ["kinematic", "physics"])
def test_rolling_about_the_optical_axis_ends_at_the_wrist_joint_limit(mode):
    """wz alone turns the last joint (its axis is the optical axis): from the desired pose at pi/2 rad/s
    it reaches its 2 pi range in 4 s, where the episode ends with reason joint_limit."""
    env = gym.make("ibvs_gym/ArmServo-v0", mode=mode, max_episode_steps=None)
    T_cd_o = np.eye(4)
    T_cd_o[2, 3] = 0.75
    env.reset(seed=0, options={"T_c_o": T_cd_o})
    q0 = env.unwrapped.core.plant.datas[0].qpos[5]
    steps = 0
    for _ in range(200):
        _, _, term, _, info = env.step(np.array([0, 0, 0, 0, 0, 1.0], dtype=np.float32))
        steps += 1
        if term:
            break
    assert info["failure_reason"] == "joint_limit"
    assert info["joint_positions"][5] == pytest.approx(2 * math.pi - 0.01, abs=0.07)
    assert (2 * math.pi - q0) / (math.pi / 2) == pytest.approx(steps * 0.04, abs=0.1)


def test_mink_ik_is_the_least_squares_inside_the_limits_and_stops_the_arm_at_them():
    """ik="mink" (a QP with the joint ranges and speeds as constraints): away from the limits its joint
    velocities are the damped least squares' (to first order in the substep: measured 3e-6 relative);
    rolled about the optical axis, the last joint stops short of its 2 pi range instead of ending the
    episode there (with ik="dls" it ends with joint_limit, the test above), and servoing converges."""
    from ibvs_gym import baselines
    from ibvs_gym.arm.ik import MinkIK

    env = gym.make("ibvs_gym/ArmServo-v0", mode="kinematic", ik="mink", max_episode_steps=None)
    T_cd_o = np.eye(4)
    T_cd_o[2, 3] = 0.75
    env.reset(seed=0, options={"T_c_o": T_cd_o})
    plant = env.unwrapped.core.plant
    d = plant.datas[0]
    solver = MinkIK(plant.scene, plant.dt / plant.substeps, plant.damping, 0.02)
    rng = np.random.default_rng(5)
    for _ in range(20):
        twist = rng.uniform(-0.2, 0.2, 6)
        dls = ArmPlant_dls(plant, d, twist)
        np.testing.assert_allclose(solver.solve(d, twist), dls, atol=2e-5 * np.abs(dls).max())
    q5, steps, term = [], 0, False
    while not term and steps < 150:  # 6 s at pi/2 rad/s: beyond the 4 s to the range
        _, _, term, _, info = env.step(np.array([0, 0, 0, 0, 0, 1.0], dtype=np.float32))
        q5.append(info["joint_positions"][5])
        steps += 1
    # the wrist stops 0.02 rad short of its range; the QP then rolls the camera with the other joints,
    # which translates it, until the target leaves the image: an image failure, not the arm's
    assert steps > 105 and info["failure_reason"] == "out_of_view", (steps, info["failure_reason"])
    assert 2 * math.pi - 0.03 < max(q5) < 2 * math.pi - 0.01, max(q5)
    with pytest.raises(ValueError, match=r"^ik must be"):
        gym.make("ibvs_gym/ArmServo-v0", ik="qp")
    env = gym.make("ibvs_gym/ArmServo-v0", ik="mink")
    gain = baselines.tuned_gain("IBVS mean", "nominal", "ibvs_gym/ArmServo-v0")
    policy = baselines.policy("IBVS mean", env, gain)
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        for _ in range(250):
            obs, _, term, trunc, info = env.step(policy.predict(obs, deterministic=True)[0])
            if term or trunc:
                break
        assert info["is_success"], (seed, info.get("failure_reason"))


def ArmPlant_dls(plant, d, twist):
    """The plant's damped least squares (ik="dls") at d, computed by numpy apart from the kernel."""
    J = np.empty((6, plant.model.nv))
    mujoco.mj_jacSite(plant.model, d, J[:3], J[3:], plant.scene.control_site)
    R = d.site_xmat[plant.scene.control_site].reshape(3, 3)
    qdot = J.T @ np.linalg.solve(J @ J.T + plant.damping**2 * np.eye(6), np.r_[R @ twist[:3], R @ twist[3:]])
    return qdot / max(np.abs(qdot).max() / math.pi, 1.0)


def test_ibvs_converges_on_the_nominal_tier_as_on_the_free_camera():
    from ibvs_gym import baselines

    env = gym.make("ibvs_gym/ArmServo-v0")
    policy = baselines.tuned_policy("IBVS current", env, "nominal")
    ok = []
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        for _ in range(250):
            obs, _, term, trunc, info = env.step(policy.predict(obs, deterministic=True)[0])
            if term or trunc:
                break
        ok.append(info["is_success"])
    assert np.mean(ok) >= 0.95


def test_no_mujoco_warnings_under_random_actions():
    env = gym.make("ibvs_gym/ArmServo-v0", max_episode_steps=None)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(2000):
        _, _, term, _, _ = env.step(rng.uniform(-1, 1, 6).astype(np.float32))
        if term:
            env.reset()
    d = env.unwrapped.core.plant.datas[0]
    assert sum(int(w.number) for w in d.warning) == 0


def _point_interaction(xy, Z):
    """The point interaction matrix (2N, 6), written here from the formula (Chaumette & Hutchinson 2006)."""
    rows = []
    for (x, y), z in zip(xy, Z, strict=True):
        rows.append([-1 / z, 0, x / z, x * y, -(1 + x * x), y])
        rows.append([0, -1 / z, y / z, 1 + y * y, -x * y, -x])
    return np.array(rows)


def _twist_transform(T):
    """[[R, [t]x R], [0, R]] of T_a_b: a twist in b to the same motion in a."""
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.block([[R, tx @ R], [np.zeros((3, 3)), R]])


def test_eye_to_hand_features_move_as_minus_l_cve_ve():
    """An effector twist v_e (the action) moves the features of the fixed camera by s' = -L cVe v_e: the
    finite difference of one small kinematic step against the formula written here (cVe of the true
    T_c_e = T_c_o T_o_e), while the camera does not move."""
    env = gym.make("ibvs_gym/EyeToHand-v0", mode="kinematic", substeps=16, damping=0.0).unwrapped
    env.reset(seed=2)
    s0 = env.true_state()
    T_c_e = s0.T_c_o[0] @ env.config.T_o_e
    P = s0.points_c[0]
    xy0, Z = P[:, :2] / P[:, 2:], P[:, 2]
    a = np.array([0.02, -0.01, 0.015, 0.01, 0.02, -0.015])
    env.step(a.astype(np.float32))
    s1 = env.true_state()
    np.testing.assert_array_equal(s1.T_w_c, s0.T_w_c)  # the camera is fixed
    P1 = s1.points_c[0]
    measured = ((P1[:, :2] / P1[:, 2:]) - xy0).reshape(-1) / 0.04
    v_e = a.astype(np.float32).astype(np.float64) * env.config.limits
    predicted = -_point_interaction(xy0, Z) @ _twist_transform(T_c_e) @ v_e
    np.testing.assert_allclose(measured, predicted, atol=2e-3 * np.abs(predicted).max())


def test_eye_to_hand_ibvs_is_the_visp_law_and_converges():
    """IBVSPolicy.from_env on EyeToHand-v0 commands v_e = lambda (L cVe)^+ e (ViSP's
    EYETOHAND_L_cVe_eJe, computed here with numpy's pinv from the true pose, the PnP estimate being
    exact without noise), and it converges on the nominal tier; the eye-in-hand law (no transform)
    does not."""
    from ibvs_gym.policies import IBVSPolicy

    env = gym.make("ibvs_gym/EyeToHand-v0")
    policy = IBVSPolicy.from_env(env, "current", 4.0)
    obs, _ = env.reset(seed=0)
    s = env.unwrapped.true_state()
    P = s.points_c[0]
    xy, Z = P[:, :2] / P[:, 2:], P[:, 2]
    xy_star = (s.uv_star - (320, 240)) / 800
    L_cVe = _point_interaction(xy, Z) @ _twist_transform(s.T_c_o[0] @ env.unwrapped.config.T_o_e)
    v_e = 4.0 * np.linalg.pinv(L_cVe) @ (xy - xy_star).reshape(-1)
    expected = v_e / env.unwrapped.config.limits
    expected /= max(1.0, np.abs(expected).max())
    np.testing.assert_allclose(policy.predict(obs, deterministic=True)[0], expected, atol=1e-5)

    def success(policy, episodes=40):
        ok = []
        for seed in range(episodes):
            obs, info = env.reset(seed=seed)
            for _ in range(250):
                obs, _, term, trunc, info = env.step(policy.predict(obs, deterministic=True)[0])
                if term or trunc:
                    break
            ok.append(info["is_success"])
        return np.mean(ok)

    assert success(policy) >= 0.95
    in_hand = IBVSPolicy(
        env.observation_space, env.action_space, "current", 4.0, max_linear=1.0, max_angular=math.pi / 2
    )
    assert success(in_hand, 10) == 0.0


def test_eye_to_hand_env_checkers_and_other_baselines():
    from ibvs_gym import baselines

    check_env_both("ibvs_gym/EyeToHand-v0")
    with pytest.raises(ValueError, match=r"^env: eye-to-hand .* IBVS baselines only"):
        baselines.policy("PBVS camera", gym.make("ibvs_gym/EyeToHand-v0"))


@pytest.mark.parametrize("env_id", ["ibvs_gym/ArmServo-v0", "ibvs_gym/EyeToHand-v0"])
def test_vector_arm_env_equals_single_envs(env_id):
    """gym.make_vec's native vector env (one ServoCore of B arms) against B single envs with the same
    seeds and actions, through autoresets (NEXT_STEP): bitwise the same observations and rewards."""
    assert_registered_vector_equals_singles(env_id, 3, 50, 60, np.random.default_rng(4), 0.3, max_episode_steps=25)


def test_evaluate_and_tuned_gains_reach_the_arm_envs():
    """evaluate(env_id=...) runs the arm's native vector env: episode i is the single env seeded seed + i
    (same outcome and steps); the tuned tables are per env, and a bad env id is refused by name."""
    from ibvs_gym import baselines
    from ibvs_gym.evaluation import evaluate, vector_env

    policy = baselines.policy("IBVS mean", vector_env(1, "nominal", 250, None, env_id="ibvs_gym/ArmServo-v0"), 8.0)
    recs = evaluate(policy, "mean", "nominal", 4, 70, env_id="ibvs_gym/ArmServo-v0")
    env = gym.make("ibvs_gym/ArmServo-v0")
    for i, rec in enumerate(recs):
        obs, info = env.reset(seed=70 + i)
        steps = 0
        for _ in range(250):
            obs, _, term, trunc, info = env.step(policy.predict(obs, deterministic=True)[0])
            steps += 1
            if term or trunc:
                break
        assert (rec.success, rec.steps) == (info["is_success"], steps)
    assert baselines.tuned_path("ibvs_gym/ArmServo-v0").name == "tuned_baselines_ArmServo-v0.json"
    with pytest.raises(ValueError, match=r"^env_id "):
        baselines.tuned_path("ArmServo")
    for bad in ("CartPole-v1", "ibvs_gym/NoSuchEnv-v0"):
        with pytest.raises(ValueError, match=r"^env_id: "):
            vector_env(1, "nominal", 250, None, env_id=bad)


def test_rendered_features_match_the_projected_ones_and_report_what_is_hidden():
    """features="rendered": the observation's features (detected in the rendered image) agree with
    "projected" (the pinhole model) within 0.5 px, step by step along an IBVS episode that converges;
    a marker the detector cannot see is reported not found and unobserved (visibility 0, held)."""
    from ibvs_gym import baselines

    rendered = gym.make("ibvs_gym/ArmServo-v0", features="rendered")
    projected = gym.make("ibvs_gym/ArmServo-v0")
    policy = baselines.policy("IBVS mean", rendered, 8.0)
    o_r, info = rendered.reset(seed=5)
    o_p, _ = projected.reset(seed=5)
    layout = rendered.unwrapped.config.layout
    assert info["features_found"] == 4
    for _ in range(60):
        xy_r, xy_p = layout.split(o_r[None])["xy"][0], layout.split(o_p[None])["xy"][0]
        assert np.abs(xy_r - xy_p).max() * 800 < 0.5
        a = policy.predict(o_r, deterministic=True)[0]
        o_r, _, term, _, info = rendered.step(a)
        o_p, *_ = projected.step(a)
        if term:
            break
    assert info["is_success"]
    # marker 2 painted the plate's colour (as if hidden): not found, so not observed and held
    plant = rendered.unwrapped.core.plant
    o_r, _ = rendered.reset(seed=6)
    before = layout.split(o_r[None])["xy"][0, 2].copy()
    plant.model.geom_rgba[mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_GEOM, "marker2")] = [0.95, 0.95, 0.95, 1]
    o_r, _, _, _, info = rendered.step(np.array([0.05, 0, 0, 0, 0, 0], dtype=np.float32))
    blocks = layout.split(o_r[None])
    assert info["features_found"] == 3
    assert blocks["visible"][0].tolist() == [1, 1, 0, 1]
    np.testing.assert_array_equal(blocks["xy"][0, 2], before)
    rendered.close()


def test_pixel_env_checkers_and_a_cnn_policy_saved_as_tensors(tmp_path):
    """ArmServoPixels-v0: uint8 channel-last images (and the Dict variant) pass both checkers; SB3's
    CnnPolicy on it is saved as tensors plus JSON and loaded back (no pickle) acting identically."""
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    from stable_baselines3.common.policies import ActorCriticCnnPolicy

    from ibvs_gym.rl.policy_io import load_policy_files, save_policy

    env = gym.make("ibvs_gym/ArmServoPixels-v0")
    assert env.observation_space == gym.spaces.Box(0, 255, (84, 112, 3), np.uint8)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(gym.make("ibvs_gym/ArmServoPixels-v0").unwrapped)
    sb3_check_env(gym.make("ibvs_gym/ArmServoPixels-v0", observation="dict").unwrapped)
    obs, _ = env.reset(seed=1)
    assert obs.std() > 10  # a real image: the plate, the markers, the table
    with pytest.raises(ValueError, match=r"^observation "):
        gym.make("ibvs_gym/ArmServoPixels-v0", observation="gray")
    from stable_baselines3.common.preprocessing import is_image_space
    from stable_baselines3.common.vec_env import DummyVecEnv, VecTransposeImage

    venv = VecTransposeImage(DummyVecEnv([lambda: gym.make("ibvs_gym/ArmServoPixels-v0")]))
    assert is_image_space(venv.observation_space)
    policy = ActorCriticCnnPolicy(venv.observation_space, venv.action_space, lambda _: 1e-4)
    save_policy(policy, tmp_path / "p.safetensors", tmp_path / "p.json")
    from safetensors.torch import load_file

    keys = set(load_file(str(tmp_path / "p.safetensors")))  # the shared extractor written once
    assert any(k.startswith("features_extractor.") for k in keys)
    assert not any(k.startswith(("pi_features_extractor.", "vf_features_extractor.")) for k in keys)
    loaded = load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")
    act = [p.predict(obs, deterministic=True)[0] for p in (loaded, policy)]
    np.testing.assert_array_equal(*act)
    env.close()


def test_eye_to_hand_policy_survives_a_degenerate_view():
    """Collinear observed points (as an ended episode's clipped features) fall back to the desired view's
    pose for cVe instead of failing the whole batch; the other rows are unchanged."""
    from ibvs_gym.policies import IBVSPolicy

    env = gym.make("ibvs_gym/EyeToHand-v0")
    policy = IBVSPolicy.from_env(env, "current", 4.0)
    obs, _ = env.reset(seed=0)
    bad = obs.copy()
    bad[:8] = np.repeat([0.1, 0.1, 0.2, 0.2, 0.3, 0.3, 0.4, 0.4], 1)  # four points on a line
    both = policy.predict(np.stack([obs, bad]), deterministic=True)[0]
    np.testing.assert_array_equal(both[0], policy.predict(obs[None], deterministic=True)[0][0])
    assert np.isfinite(both[1]).all()


@pytest.mark.slow
def test_no_mujoco_warnings_in_a_hundred_thousand_random_action_steps():
    """The issue's bar: 10^5 steps of uniform random actions (full twist limits), physics mode, episodes
    reset as they end; MuJoCo counts no warning of any kind (instability, contact or constraint overflow)."""
    venv = gym.make_vec("ibvs_gym/ArmServo-v0", num_envs=20, vectorization_mode="vector_entry_point")
    rng = np.random.default_rng(0)
    venv.reset(seed=0)
    for _ in range(5000):
        venv.step(rng.uniform(-1, 1, (20, 6)).astype(np.float32))
    counts = [int(w.number) for d in venv.unwrapped.core.plant.datas for w in d.warning]
    assert sum(counts) == 0


def test_render_gives_the_external_view_and_records_video(tmp_path):
    """render_mode="rgb_array": an external view of the arm (render_width x render_height) that changes
    as the arm moves; RecordVideo writes an episode with it."""
    env = gym.make("ibvs_gym/ArmServo-v0", render_mode="rgb_array", render_width=160, render_height=120)
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (120, 160, 3) and first.dtype == np.uint8
    for _ in range(10):
        env.step(np.array([0.5, 0, 0, 0, 0, 0], dtype=np.float32))
    assert np.abs(env.render().astype(int) - first).sum() > 0
    env.close()
    env = gym.make(
        "ibvs_gym/ArmServo-v0", render_mode="rgb_array", render_width=160, render_height=120, max_episode_steps=8
    )
    env = gym.wrappers.RecordVideo(env, str(tmp_path / "video"), episode_trigger=lambda _: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.zeros(6, dtype=np.float32))
        done = term or trunc
    env.close()
    (video,) = (tmp_path / "video").glob("*.mp4")
    assert video.stat().st_size > 1000


def test_the_shipped_arm_ppo_loads_as_tensors_and_servos_the_arm():
    """checkpoints/ArmServo-v0: the PPO trained on the arm (manifest, weights only) converges on its own
    nominal episodes; its manifest says where it came from."""
    from ibvs_gym._io import shipped_path
    from ibvs_gym.rl.shipped import load_policies, read_manifest

    folder = shipped_path("checkpoints", "ArmServo-v0")
    (entry,) = read_manifest(folder)
    assert entry["env_id"] == "ibvs_gym/ArmServo-v0" and entry["validation_success"] >= 0.95
    ((seed, policy),) = load_policies(folder)["PPO"]
    env = gym.make("ibvs_gym/ArmServo-v0")
    ok = []
    for s in range(10):
        obs, info = env.reset(seed=10**6 + s)
        for _ in range(250):
            obs, _, term, trunc, info = env.step(policy.predict(obs, deterministic=True)[0])
            if term or trunc:
                break
        ok.append(info["is_success"])
    assert seed == 0 and np.mean(ok) >= 0.9


def test_the_pixel_policy_result_is_recorded():
    """checkpoints/ArmServoPixels-v0 keeps the CnnPolicy run's result (its weights, 9.5 MB, stay out of
    the repository: agents/train_pixels.py makes them again): budget, commit, and the IBVS reference."""
    import json

    from ibvs_gym._io import shipped_path

    folder = shipped_path("checkpoints", "ArmServoPixels-v0")
    result = json.loads((folder / "ppo_pixels_seed0_result.json").read_text())
    assert result["timesteps"] >= 100_000 and result["episodes"] == 100 and not result["commit"].endswith("dirty")
    assert set(result["cnn_ppo"]) == set(result["ibvs_current_rendered_tuned"])


_HUMAN_SCRIPT = """
import warnings
warnings.simplefilter("ignore")
import gymnasium as gym
import numpy as np
import ibvs_gym
for env_id in ("ibvs_gym/ArmServo-v0", "ibvs_gym/EyeToHand-v0", "ibvs_gym/ArmServoPixels-v0", "ibvs_gym/PointServo-v0"):
    env = gym.make(env_id, render_mode="human")  # gymnasium's HumanRendering: a pygame window
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(env.action_space.shape, np.float32))
    env.close()
    print("human", env_id, flush=True)
env = gym.make("ibvs_gym/ArmServo-v0", render_mode="rgb_array")  # offscreen after the windows closed
env.reset(seed=0)
print("offscreen", env.render().shape, flush=True)
env.close()
"""


@pytest.mark.parametrize("display", ["none", "xvfb"])
def test_human_mode_of_the_arm_envs_shows_frames_and_offscreen_rendering_survives_it(display, tmp_path):
    """render_mode="human" on the MuJoCo envs, in a fresh process: without a display (pygame's offscreen
    driver) and on a real X server (Xvfb, from .ci/run's packages). SDL's accelerated window surface
    clashed with MuJoCo's EGL context: EGL_BAD_DISPLAY at the first step, BadAccess (GLX) under Xvfb, and
    every MuJoCo render failing after a pygame window had been closed."""
    import os
    import shutil
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "SDL_VIDEODRIVER", "MUJOCO_GL")}
    cmd = [sys.executable, "-c", _HUMAN_SCRIPT]
    if display == "xvfb":
        assert shutil.which("xvfb-run"), "xvfb-run is missing: .ci/run installs Debian's xvfb"
        cmd = ["xvfb-run", "-a", *cmd]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.splitlines()
    assert [ln.split()[1] for ln in lines if ln.startswith("human")] == [
        "ibvs_gym/ArmServo-v0",
        "ibvs_gym/EyeToHand-v0",
        "ibvs_gym/ArmServoPixels-v0",
        "ibvs_gym/PointServo-v0",
    ]
    assert lines[-1].startswith("offscreen (")


def test_mujoco_imported_first_without_mujoco_gl_is_reported_clearly(tmp_path):
    """import mujoco before ibvs_gym with MUJOCO_GL unset makes MuJoCo pick GLFW, which needs a display:
    the first render says so and what to do, instead of MuJoCo's "an OpenGL platform library has not been
    loaded" FatalError; with MUJOCO_GL=egl set first the same script renders."""
    import os
    import subprocess
    import sys

    script = (
        "import mujoco\nimport gymnasium as gym\nimport ibvs_gym\n"
        "env = gym.make('ibvs_gym/ArmServo-v0', render_mode='rgb_array')\nenv.reset(seed=0)\n"
        "print(env.render().shape)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MUJOCO_GL")}
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300
    )
    assert out.returncode != 0
    assert (
        "RuntimeError: MuJoCo renders through GLFW, which needs a display: mujoco was imported before "
        "ibvs_gym with MUJOCO_GL unset. Set MUJOCO_GL=egl" in out.stderr
    ), out.stderr[-2000:]
    out = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        env={**env, "MUJOCO_GL": "egl"},
        cwd=tmp_path,
        timeout=300,
    )
    assert out.returncode == 0 and out.stdout.strip() == "(360, 480, 3)", out.stderr[-2000:]


@pytest.mark.parametrize("bound", ["set_point", "joint_angle"])
def test_mink_ik_keeps_the_servos_inside_the_joint_ranges_in_physics_mode(bound, monkeypatch):
    """In physics mode the servos lag their set points; mink's range limit bounds the set points, so a
    constant roll at the angular limit ends no episode on joint_limit (the docstring's promise). Bounding
    the measured joint angles instead (the old behaviour, the second case) lets the set point run past
    the range and ends episodes there."""
    from ibvs_gym.arm.ik import MinkIK

    if bound == "joint_angle":
        solve = MinkIK.solve
        monkeypatch.setattr(MinkIK, "solve", lambda self, d, twist, set_point=None: solve(self, d, twist))
    n = 8
    venv = gym.make_vec(
        "ibvs_gym/ArmServo-v0",
        num_envs=n,
        vectorization_mode="vector_entry_point",
        ik="mink",
        tier="large_rotation",
        autoreset_mode="Disabled",
    )
    venv.reset(seed=0)
    plant = venv.unwrapped.core.plant
    hi = plant.model.jnt_range[:, 1]
    action = np.zeros((n, 6), np.float32)
    action[:, 5] = 1.0
    reasons, done, peak = [], np.zeros(n, dtype=bool), -np.inf
    for _ in range(250):
        _, _, term, trunc, info = venv.step(action)
        live = ~done
        peak = max(peak, max(d.act[5] - hi[5] for d, ok in zip(plant.datas, live, strict=True) if ok))
        new = (term | trunc) & live
        reasons += list(info["failure_reason"][new])
        done |= term | trunc
        if done.all():
            break
    venv.close()
    if bound == "set_point":
        assert "joint_limit" not in reasons, reasons
        assert peak <= -0.02 + 1e-9, peak  # mink's margin: 2 x the episode's 0.01 rad
    else:
        assert "joint_limit" in reasons, reasons


def test_eye_to_hand_with_a_plate_transform_that_is_not_its_own_inverse(monkeypatch):
    """The shipped T_F_O (pi about x, 0.2 m along z) is its own inverse, so using it where its inverse belongs
    cannot show; with a plate also turned 35 deg about z and offset sideways: the target sits at the DH
    model's flange times T_F_O (seen from the fixed camera), the features move as -L cVe v_e with T_c_e
    from the DH flange and the fixed camera (not from the env's config), the env's T_o_e is T_F_O's
    inverse, and eye-to-hand IBVS converges."""
    from scipy.spatial.transform import Rotation

    from ibvs_gym.arm import scene as arm_scene
    from ibvs_gym.policies import IBVSPolicy

    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 35, degrees=True).as_matrix()
    turn[:3, 3] = [0.03, -0.02, 0.0]
    T_F_O = arm_scene.T_F_O @ turn
    assert not np.allclose(T_F_O, np.linalg.inv(T_F_O), atol=1e-3)
    monkeypatch.setattr(arm_scene, "T_F_O", T_F_O)
    env = gym.make("ibvs_gym/EyeToHand-v0", mode="kinematic", substeps=16, damping=0.0).unwrapped
    np.testing.assert_allclose(env.config.T_o_e, np.linalg.inv(T_F_O), atol=1e-12)
    env.reset(seed=2)
    d = env.core.plant.datas[0]
    s0 = env.true_state()
    flange = dh_flange(d.qpos[:6].copy())  # in MuJoCo's world
    T_c_w = np.linalg.inv(site_pose(d, env.core.plant.scene.camera_site))  # the fixed camera
    np.testing.assert_allclose(s0.T_c_o[0], T_c_w @ flange @ T_F_O, atol=1e-9)
    T_c_e = T_c_w @ flange
    P = s0.points_c[0]
    xy0, Z = P[:, :2] / P[:, 2:], P[:, 2]
    a = np.array([0.02, -0.01, 0.015, 0.01, 0.02, -0.015], np.float32)
    env.step(a)
    P1 = env.true_state().points_c[0]
    measured = ((P1[:, :2] / P1[:, 2:]) - xy0).reshape(-1) / 0.04
    predicted = -_point_interaction(xy0, Z) @ _twist_transform(T_c_e) @ (a.astype(np.float64) * env.config.limits)
    np.testing.assert_allclose(measured, predicted, atol=2e-3 * np.abs(predicted).max())
    env = gym.make("ibvs_gym/EyeToHand-v0")
    policy = IBVSPolicy.from_env(env, "current", 4.0)
    ok = []
    for seed in range(12):
        obs, info = env.reset(seed=seed)
        for _ in range(250):
            obs, _, term, trunc, info = env.step(policy.predict(obs, deterministic=True)[0])
            if term or trunc:
                break
        ok.append(info["is_success"])
    assert np.mean(ok) >= 0.9, ok


def _reference_advance(plant, action):
    """The physics step written plainly (an independent model of ``ArmPlant._advance_physics``): per row
    and substep, the positions refreshed, the Jacobian, the damped least squares into the servos' set
    points, mj_step; then the poses and the events through the plant's own general methods."""
    from ibvs_gym.arm.ik import refresh_kinematics

    twist = plant._actuate(action)
    m, per = plant.model, plant._mj_steps // plant.substeps
    for r, d in enumerate(plant.datas):
        for _ in range(plant.substeps):
            refresh_kinematics(m, d)
            d.ctrl[:] = plant.joint_velocities(d, twist[r])
            mujoco.mj_step(m, d, per)
        refresh_kinematics(m, d)
        plant._poses(r, d)
        plant.failure[r] = plant._event(d)
    plant.step_count += 1
    return True


@pytest.mark.parametrize("direct", [True, False], ids=["mujoco_direct", "bindings"])
@pytest.mark.parametrize("env_id", ["ibvs_gym/ArmServo-v0", "ibvs_gym/EyeToHand-v0"])
def test_the_fast_physics_step_gives_the_plain_steps_states_bit_for_bit(env_id, direct):
    """Both paths of ``ArmPlant._advance_physics``: MuJoCo's C library called from one compiled loop
    (``arm.mujoco_direct``, which must be available here: the mujoco wheel ships the library), and the
    bindings."""
    from ibvs_gym.arm import mujoco_direct

    assert mujoco_direct.available()
    envs = [gym.make_vec(env_id, num_envs=6, vectorization_mode="vector_entry_point") for _ in range(2)]
    envs[0].unwrapped.core.plant.direct = direct
    plain = envs[1].unwrapped.core.plant
    plain.advance = lambda action: _reference_advance(plain, action)
    rng = np.random.default_rng(5)
    seen_failure = set()
    for env in envs:
        env.reset(seed=11)
    for _ in range(200):  # the envs reset the rows whose episodes end
        action = rng.uniform(-1, 1, (6, 6)).astype(np.float32)
        action[:2] = [0, 0, 0, 0, 0, 1]  # a roll about the optical axis: the wrist's joint limit
        action[2:4, :3] = [0, 0.3, 1]  # towards the plate
        action[4:, :] = [0, 1, 0, 0, 0, 0]  # sideways until the arm meets the scene (a collision)
        out = [env.step(action) for env in envs]
        (o0, r0, t0, u0, _), (o1, r1, t1, u1, _) = out
        assert np.array_equal(o0, o1) and np.array_equal(r0, r1)
        assert np.array_equal(t0, t1) and np.array_equal(u0, u1)
        p0, p1 = (env.unwrapped.core.plant for env in envs)
        assert np.array_equal(p0.joint_positions(), p1.joint_positions())
        assert np.array_equal(p0.failure, p1.failure)
        seen_failure |= set(p0.failure.tolist())
    # the event kernel's reasons were exercised: joint limit, singular and (eye in hand) collision
    from ibvs_gym.arm.plant import COLLISION, JOINT_LIMIT, SINGULAR

    assert {JOINT_LIMIT, SINGULAR} <= seen_failure
    assert COLLISION in seen_failure or env_id.endswith("EyeToHand-v0")
    for env in envs:
        env.close()


def test_the_arm_steps_use_a_sliver_of_mujocos_arena():
    """The margin ``arm.mujoco_direct`` relies on (an arena overflow is a MuJoCo error, which a direct call
    cannot turn into an exception): under joint limits, singular poses and collisions, the most any step
    used stays under 1 % of the arena."""
    env = gym.make_vec("ibvs_gym/ArmServo-v0", num_envs=12, vectorization_mode="vector_entry_point")
    env.reset(seed=11)
    plant = env.unwrapped.core.plant
    pushes = np.repeat(np.eye(6, dtype=np.float32), 2, axis=0) * np.tile([1, -1], 6)[:, None]
    from ibvs_gym.arm.plant import COLLISION, JOINT_LIMIT

    rng = np.random.default_rng(0)
    seen = set()
    for t in range(300):
        action = pushes.copy() if t % 2 else rng.uniform(-1, 1, (12, 6)).astype(np.float32)
        action[:2] = [0, 0, 0, 0, 0, 1]  # a roll about the optical axis: the wrist's joint limit
        env.step(action)
        seen |= set(plant.failure.tolist())
    assert {JOINT_LIMIT, COLLISION} <= seen
    used = max(max(d.maxuse_arena, d.maxuse_stack) for d in plant.datas)
    assert 0 < used < 0.01 * plant.datas[0].narena
    env.close()
