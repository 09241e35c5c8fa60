"""KeypointServo-v0: PointServo's task through the keypoint front end; IBVS on the RANSAC inliers."""

import gymnasium as gym
import numpy as np
import pytest
from vector_check import assert_registered_vector_equals_singles, check_env_both

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.envs.keypoint_servo import rows_of
from ibvs_gym.policies.keypoints import KeypointHomographyPolicy, KeypointIBVSPolicy

ENV = "ibvs_gym/KeypointServo-v0"


def project(T, points, K):
    """Pixels of the target's points (N, 3) seen from the target pose T (4, 4): written here, apart from the env."""
    p = points @ T[:3, :3].T + T[:3, 3]
    uv = p[:, :2] / p[:, 2:]
    return uv * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])


def served(venv, policy, seed=100):
    """The share of the vector env's first episodes (from ``seed``) that ``policy`` ends in success; the env
    is closed."""
    obs, _ = venv.reset(seed=seed)
    done, success = np.zeros(venv.num_envs, bool), np.zeros(venv.num_envs, bool)
    for _ in range(250):
        obs, _, te, tr, info = venv.step(policy.predict(obs)[0])
        success |= te & info["is_success"] & ~done
        done |= te | tr
        if done.all():
            break
    venv.close()
    return success.mean()


def test_checkers_determinism_and_the_correspondences_are_the_views():
    check_env_both(ENV)
    runs = []
    for _ in range(2):
        env = gym.make(ENV, image_noise=2.0)
        out = [env.reset(seed=3)[0]]
        for a in np.random.default_rng(0).uniform(-0.1, 0.1, (6, 6)).astype(np.float32):
            out.append(env.step(a)[0])
        runs.append(np.array(out))
        env.close()
    np.testing.assert_array_equal(*runs)
    # the inlier rows are the plane's true correspondences: a desired point's plane point seen from the
    # current pose lands at its current point, within ORB's precision at 160 x 120 (checked here apart from the
    # front end: back-projection onto the plane z_o = 0 and projection)
    env = gym.make(ENV)
    obs, _ = env.reset(seed=5)
    u = env.unwrapped
    K, m = u.K, u.max_matches
    r = rows_of(obs, m)
    assert r["count"] >= 8 and r["inlier"].sum() >= 8 and abs(r["depth"] - 0.75) < 1e-6
    T_d, T_c = u.config.T_cd_o, u.core.T_c_o()[0]
    ok = r["inlier"]
    rays = np.c_[r["desired"][ok], np.ones(ok.sum())]  # desired normalized rays, in the desired camera frame
    R, t = T_d[:3, :3], T_d[:3, 3]
    # the ray s * ray meets the plane z_o = 0: (R^T (s ray - t))_z = 0
    s = (R.T @ t)[2] / (rays @ R)[:, 2]
    plane = (s[:, None] * rays - t) @ R  # the points in the target frame
    assert np.abs(plane[:, 2]).max() < 1e-9
    current_px = r["current"][ok] * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])
    err = np.linalg.norm(project(T_c, plane, K) - current_px, axis=1)
    assert np.median(err) < 1.0 and np.mean(err < 3.0) >= 0.95
    env.close()


def test_the_vector_form_equals_single_envs():
    """Bitwise, through autoresets (15-step episodes), the image noise included."""
    kw = {"max_episode_steps": 15, "image_noise": 1.0}
    assert_registered_vector_equals_singles(ENV, 3, 7, 40, np.random.default_rng(1), 0.3, **kw)


def test_the_task_is_judged_in_the_images_pixels():
    env = gym.make(ENV, image_width=320, image_height=240)
    cam = env.unwrapped.config.camera
    assert (cam.width, cam.height) == (320, 240) and abs(cam.fx - 320 * 0.5 / np.tan(np.pi / 6)) < 1e-9
    np.testing.assert_allclose(env.unwrapped.K[:2, 2], (159.5, 119.5))
    env.close()
    with pytest.raises(ValueError, match="give camera or image_width"):
        gym.make(ENV, camera=cam, image_width=200)
    with pytest.raises(ValueError, match="max_matches"):
        gym.make(ENV, max_matches=2)


def test_ibvs_on_the_inliers_servoes_the_nominal_tier():
    venv = gym.make_vec(ENV, num_envs=8, vectorization_mode="vector_entry_point")
    policy = KeypointIBVSPolicy.from_env(venv, gain=1.0)
    assert served(venv, policy) >= 0.75


def test_the_policy_uses_the_inliers_at_the_depth_prior():
    """On a made-up observation the twist is -lambda L^+ e over the inlier rows only, L at the prior depth
    (written here with the point interaction matrix's formula); an outlier row changes nothing; fewer
    than four points give a zero twist."""
    m = 8
    space = gym.spaces.Box(-10, 10, (7 * m + 2,), np.float32)
    act = gym.spaces.Box(-1, 1, (6,), np.float32)
    pol = KeypointIBVSPolicy(space, act, m, max_linear=100.0, max_angular=100.0, gain=0.5)
    rng = np.random.default_rng(0)
    rows = np.zeros((m, 7))
    rows[:, :4] = rng.uniform(-0.3, 0.3, (m, 4))
    rows[:, 4], rows[:, 6] = 0.5, 1.0
    rows[:6, 5] = 1.0  # six inliers, two outliers
    obs = np.r_[rows.reshape(-1), 1.0, 0.8].astype(np.float32)
    x, y = rows[:6, 0], rows[:6, 1]
    Z = 0.8
    L = np.zeros((12, 6))
    L[0::2] = np.c_[-1 / Z * np.ones(6), np.zeros(6), x / Z, x * y, -(1 + x**2), y]
    L[1::2] = np.c_[np.zeros(6), -1 / Z * np.ones(6), y / Z, 1 + y**2, -x * y, -x]
    e = (rows[:6, :2] - rows[:6, 2:4]).reshape(-1)
    expected = -0.5 * np.linalg.pinv(L) @ e
    obs32 = obs.astype(np.float64)  # the policy reads float32 observations
    np.testing.assert_allclose(pol.twist(obs32[None])[0], expected, rtol=1e-4, atol=1e-6)
    moved = obs.copy()
    moved[7 * 7 : 7 * 7 + 2] += 0.2  # the last (outlier) row's current point
    np.testing.assert_allclose(pol.twist(moved[None].astype(np.float64))[0], pol.twist(obs32[None])[0])
    few = rows.copy()
    few[3:, 5] = 0.0
    assert not pol.twist(np.r_[few.reshape(-1), 1.0, 0.8][None]).any()


# --- the homography laws on the correspondences ---------------------------------------------------------------

M = 12
SPACE = gym.spaces.Box(-10, 10, (7 * M + 2,), np.float32)
ACT = gym.spaces.Box(-1, 1, (6,), np.float32)


def plane_views(T_w_c, T_w_cd, rng, n=10, tilt_deg=0.0):
    """Exact normalized views (xy, xy*), depths (Z, Z*) and the prior (the plane's depth on the desired
    optical axis) of n points of a plane tilted by ``tilt_deg``, seen from two camera poses in the world
    (the plane through (0, 0, 0.75), written here apart from the package)."""
    from expm_reference import pose

    T_w_o = pose((tilt_deg, 0.0, 0.0), (0.0, 0.0, 0.75))
    P_o = np.c_[rng.uniform(-0.15, 0.15, (n, 2)), np.zeros(n), np.ones(n)]
    views = []
    for T in (T_w_c, T_w_cd):
        P = (np.linalg.inv(T) @ T_w_o @ P_o.T).T[:, :3]
        views.append((P[:, :2] / P[:, 2:], P[:, 2]))
    T_cd_o = np.linalg.inv(T_w_cd) @ T_w_o
    normal, point = T_cd_o[:3, 2], T_cd_o[:3, 3]
    prior = (normal @ point) / normal[2]  # the plane meets the desired optical axis (0, 0, s) at s
    return views, prior


def observation(xy, xy_star, prior, inlier=None, m=M):
    """A KeypointServo observation of m rows holding these correspondences (all inliers unless ``inlier``)."""
    rows = np.zeros((m, 7))
    n = len(xy)
    rows[:n, 0:2], rows[:n, 2:4], rows[:n, 4], rows[:n, 6] = xy, xy_star, 0.5, 1.0
    rows[:n, 5] = 1.0 if inlier is None else inlier
    return np.r_[rows.reshape(-1), n / m, prior]


def test_homography_depths_are_the_true_depths():
    """Z and Z* from the decomposed homography and the axis-depth prior alone equal the true depths, with the
    desired view fronto-parallel (every tier's); the prior is not the current points' depth. With the plane
    tilted 10 deg in the desired view (so the prior is no point's depth either) they are exact where the
    decomposition's two solutions are told apart right (the normal nearest the desired optical axis,
    hybrid.py): the other solution's normal comes near the axis too when the translation runs along it, and
    the rule then picks it in 10 of these 200 views (measured)."""
    from expm_reference import pose

    from ibvs_gym.policies.keypoints import homography_depths

    def views(rng, tilt):
        T_c = pose(rng.uniform(-20, 20, 3), (*rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.2, 0.2)))
        return plane_views(T_c, np.eye(4), rng, tilt_deg=tilt)

    rng = np.random.default_rng(3)
    spread = []
    for k in range(50):
        ((xy, z), (xy_star, z_star)), prior = views(rng, 0.0)
        got_z, got_star = homography_depths(xy, xy_star, prior)
        # OpenCV's decomposition is good to about 1e-6 here (test_hybrid.py: 1e-5 rad near the identity)
        np.testing.assert_allclose(got_star, z_star, rtol=1e-5, err_msg=f"view {k}")
        np.testing.assert_allclose(got_z, z, rtol=1e-5, err_msg=f"view {k}")
        spread.append(np.abs(z / prior - 1).max())
    assert np.median(spread) > 0.05  # the prior is far from the current depths
    exact = 0
    for _ in range(200):
        ((xy, z), (xy_star, z_star)), prior = views(rng, 10.0)
        assert np.abs(z_star / prior - 1).max() > 1e-3
        got_z, got_star = homography_depths(xy, xy_star, prior)
        exact += np.allclose(got_star, z_star, rtol=1e-5) and np.allclose(got_z, z, rtol=1e-5)
    assert exact >= 185, exact


def test_ibvs_at_the_homography_depths_is_the_law_at_the_true_depths():
    from expm_reference import pose

    rng = np.random.default_rng(4)
    ((xy, z), (xy_star, z_star)), prior = plane_views(pose((5, -8, 12), (0.05, -0.03, 0.1)), np.eye(4), rng)
    for interaction in ("current", "desired", "mean"):
        got = KeypointIBVSPolicy(SPACE, ACT, M, 100.0, 100.0, 0.7, interaction, depth="homography")
        L = {"current": [(xy, z)], "desired": [(xy_star, z_star)], "mean": [(xy, z), (xy_star, z_star)]}[interaction]
        Ls = []
        for p, d in L:  # the point interaction matrix written here
            x, y = p[:, 0], p[:, 1]
            Li = np.zeros((2 * len(x), 6))
            Li[0::2] = np.c_[-1 / d, np.zeros_like(x), x / d, x * y, -(1 + x**2), y]
            Li[1::2] = np.c_[np.zeros_like(x), -1 / d, y / d, 1 + y**2, -x * y, -x]
            Ls.append(Li)
        expected = -0.7 * np.linalg.pinv(sum(Ls) / len(Ls)) @ (xy - xy_star).reshape(-1)
        obs = observation(xy, xy_star, prior)[None]
        np.testing.assert_allclose(got.twist(obs)[0], expected, rtol=1e-5, atol=1e-6, err_msg=interaction)


def test_pbvs_on_the_decomposed_homography_is_pbvs_on_the_true_pose():
    """v = lambda t, w = -lambda theta u(c*Rc) of the true (R, t) of the desired camera in the current one
    (rotation vectors from scipy), from the correspondences and the axis-depth prior alone."""
    from expm_reference import pose
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    pol = KeypointHomographyPolicy(SPACE, ACT, M, 100.0, 100.0, gain=0.6, law="pbvs")
    for _ in range(20):
        T_w_c = pose(rng.uniform(-30, 30, 3), (*rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.2, 0.2)))
        ((xy, _), (xy_star, _)), prior = plane_views(T_w_c, np.eye(4), rng)
        T_c_cd = np.linalg.inv(T_w_c)
        expected = np.r_[0.6 * T_c_cd[:3, 3], -0.6 * Rotation.from_matrix(T_w_c[:3, :3]).as_rotvec()]
        # OpenCV's decomposition is good to about 1e-6 here (test_hybrid.py: 1e-5 rad near the identity)
        np.testing.assert_allclose(pol.twist(observation(xy, xy_star, prior)[None])[0], expected, atol=1e-5)


def test_the_homography_laws_use_the_inliers_only_and_stop_below_four():
    from expm_reference import pose

    from ibvs_gym.controllers import HybridVS
    from ibvs_gym.controllers.homography import HomographyVS

    rng = np.random.default_rng(6)
    ((xy, _), (xy_star, _)), prior = plane_views(pose((4, 6, 30), (0.04, 0.02, 0.1)), np.eye(4), rng)
    inlier = np.r_[np.ones(8), 0.0, 0.0]
    wrong = xy.copy()
    wrong[8:] += 0.3  # the two outliers: wrong matches
    for law, ctrl in (("homography", HomographyVS(0.8)), ("hybrid", HybridVS(0.8))):
        pol = KeypointHomographyPolicy(SPACE, ACT, M, 100.0, 100.0, gain=0.8, law=law)
        got = pol.twist(observation(wrong, xy_star, prior, inlier)[None])[0]
        np.testing.assert_allclose(got, ctrl.control(xy[:8], None, xy_star[:8], prior), atol=1e-10, err_msg=law)
        assert not pol.twist(observation(xy, xy_star, prior, np.r_[np.ones(3), np.zeros(7)])[None]).any()
        everything = KeypointHomographyPolicy(SPACE, ACT, M, 100.0, 100.0, gain=0.8, law=law, inliers_only=False)
        assert np.abs(everything.twist(observation(wrong, xy_star, prior, inlier)[None])[0] - got).max() > 1e-3


@pytest.mark.parametrize(
    ("make", "kwargs"),
    [
        (KeypointIBVSPolicy, {"depth": "homography"}),
        (KeypointHomographyPolicy, {"law": "homography"}),
        (KeypointHomographyPolicy, {"law": "hybrid"}),
        (KeypointHomographyPolicy, {"law": "pbvs"}),
    ],
)
def test_the_homography_laws_servo_the_nominal_tier(make, kwargs):
    venv = gym.make_vec(ENV, num_envs=8, vectorization_mode="vector_entry_point")
    policy = make.from_env(venv, gain=1.0, **kwargs)
    assert served(venv, policy) >= 0.75


# --- the image variant ----------------------------------------------------------------------------------------

IMAGES = "ibvs_gym/KeypointServoImages-v0"


def test_the_image_variant_observes_the_renders_of_the_same_scene():
    """Both checkers; channel 0 is the current view rendered from the current pose (with its seeded noise),
    channel 1 the desired image; the same start as KeypointServo-v0's; no front end arguments."""
    check_env_both(IMAGES)
    env, ref = gym.make(IMAGES, image_noise=0.0), gym.make(ENV)
    obs, _ = env.reset(seed=7)
    ref.reset(seed=7)
    u = env.unwrapped
    assert obs.shape == (120, 160, 2) and obs.dtype == np.uint8
    np.testing.assert_array_equal(u.core.T_c_o(), ref.unwrapped.core.T_c_o())  # the task's start
    np.testing.assert_array_equal(obs[..., 1], u.desired_image)
    np.testing.assert_array_equal(obs[..., 0], u.views.renderer.render_gray(u.core.T_c_o()[0]))
    assert np.abs(obs[..., 0].astype(int) - obs[..., 1]).mean() > 5  # the start is not the goal
    assert (u.image_size, u.plane_depth) == ((160, 120), pytest.approx(0.75))
    env.close()
    ref.close()
    with pytest.raises(TypeError, match="max_matches: KeypointServoImages-v0 observes the images"):
        gym.make(IMAGES, max_matches=8)


def test_the_image_variants_vector_form_equals_single_envs():
    kw = {"max_episode_steps": 15, "image_noise": 1.0}
    assert_registered_vector_equals_singles(IMAGES, 3, 7, 40, np.random.default_rng(2), 0.3, **kw)


def test_the_photometric_law_servoes_the_image_variant_near_its_goal():
    """Photometric servoing (ViSP's law) on the image variant's `near` tier, the direct method's basin."""
    from ibvs_gym.policies import PhotometricVSPolicy

    venv = gym.make_vec(IMAGES, num_envs=8, vectorization_mode="vector_entry_point", tier="near")
    policy = PhotometricVSPolicy.from_env(venv, gain=40.0, mu=0.01)
    assert served(venv, policy) >= 0.75
