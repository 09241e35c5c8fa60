"""Pattern matching on a scene no plane holds: the textured steps (``arm.textured_plane.steps_mesh``), the
essential matrix's front end and laws (``controllers.essential``, ``KeypointEssentialPolicy``) and the keypoint
env's ``scene="steps"``.

The truth is written here apart from the package: a ray cast of the relief (each ray against the tiles' tops
and the walls between them, the nearest hit kept) gives the rendered images' gray levels and, for a desired
pixel, its scene point, whose projection in the current camera is where its match must be."""

import gymnasium as gym
import numpy as np
import pytest
from expm_reference import pose
from scipy.ndimage import map_coordinates, maximum_filter, minimum_filter
from scipy.spatial.transform import Rotation

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.arm.textured_plane import MujocoPlaneRenderer
from ibvs_gym.features.keypoints import KeypointFrontEnd
from ibvs_gym.features.photometric import camera_texture

SIZE, TILE, RELIEF = (1.2, 0.9), 0.2, 0.08


def height(x, y):
    """The relief's height at (x, y), written here: a checkerboard of +-RELIEF, + on the tile [0, TILE)^2."""
    return np.where((np.floor(x / TILE) + np.floor(y / TILE)) % 2 == 0, RELIEF, -RELIEF)


TOP = 100_000  # the tops' ids start here


def cast(T_c_o, K, uv):
    """(points (N, 3) in the target frame, surface id (N,)) where the rays of pixels uv (N, 2) of the camera at
    T_c_o first meet the relief: the tops (id: the tile's index), or a wall (id -1); NaN and id -2 for none."""
    R, t = T_c_o[:3, :3], T_c_o[:3, 3]
    c = -R.T @ t  # the camera's centre in the target frame
    d = np.c_[(uv - K[:2, 2]) / (K[0, 0], K[1, 1]), np.ones(len(uv))] @ R  # R^T d_c, row-wise
    best = np.full(len(uv), np.inf)
    ids = np.full(len(uv), -2)
    sx, sy = SIZE[0] / 2, SIZE[1] / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        for z in (RELIEF, -RELIEF):  # the tops of each level
            s = (z - c[2]) / d[:, 2]
            p = c + s[:, None] * d
            ok = (s > 0) & (np.abs(p[:, 0]) <= sx) & (np.abs(p[:, 1]) <= sy) & (height(p[:, 0], p[:, 1]) == z)
            tile = TOP + (np.floor(p[:, 0] / TILE) + 50) * 100 + np.floor(p[:, 1] / TILE) + 50
            take = ok & (s < best)
            best[take], ids[take] = s[take], np.nan_to_num(tile[take]).astype(int)
        for axis in (0, 1):  # the walls on the tiles' edges x = k TILE, then y = k TILE
            half = (sx, sy)[axis]
            for k in range(-int(half / TILE), int(half / TILE) + 1):
                s = (k * TILE - c[axis]) / d[:, axis]
                p = c + s[:, None] * d
                other = p[:, 1 - axis]
                inside = np.abs(other) <= (sy, sx)[axis]
                ok = (s > 0) & inside & (np.abs(p[:, 2]) <= RELIEF) & (np.abs(p[:, axis]) < half)
                take = ok & (s < best)
                best[take], ids[take] = s[take], -1
    points = c + np.where(np.isfinite(best), best, np.nan)[:, None] * d
    return points, ids


def texture_at(points, texture):
    """The texture's gray level (bilinear) at the tops' points (N, 3): pixel (j, i) at X = -sx/2 + sx (j + 1/2) / w,
    Y = -sy/2 + sy (i + 1/2) / h (the plane's convention)."""
    h, w = texture.shape
    j = (points[:, 0] + SIZE[0] / 2) / SIZE[0] * w - 0.5
    i = (points[:, 1] + SIZE[1] / 2) / SIZE[1] * h - 0.5
    return map_coordinates(texture, [i, j], order=1, mode="nearest")


def test_the_steps_are_rendered_where_the_ray_cast_puts_them():
    """At 640 x 480 (the texture magnified, so the GPU's filtering is bilinear), every pixel well inside one
    top (its 7 x 7 neighbourhood on the same tile) has the texture's gray level at the ray cast's point: mean
    error below 3 gray levels on both levels. Fails with the relief's sign flipped (the tiles swapped) or the
    steps_mesh's texture coordinates taken from another convention (checked)."""
    W, H = 640, 480
    K = np.array([[554.0, 0.0, 319.5], [0.0, 554.0, 239.5], [0.0, 0.0, 1.0]])
    texture = camera_texture()
    r = MujocoPlaneRenderer(K, W, H, texture, SIZE, relief=RELIEF, tile=TILE)
    try:
        for T in (pose([8, -6, 20], [0.03, -0.02, 0.7]), pose([-15, 10, -35], [-0.05, 0.04, 0.65])):
            img = r.render(T)
            v, u = np.mgrid[0:H, 0:W]
            points, ids = cast(T, K, np.c_[u.ravel(), v.ravel()].astype(float))
            ids = ids.reshape(H, W)
            same = (minimum_filter(ids, 7) == ids) & (maximum_filter(ids, 7) == ids) & (ids >= TOP)
            assert same.mean() > 0.5
            truth = texture_at(points[same.ravel()], texture)
            levels = points[same.ravel(), 2]
            for z in (RELIEF, -RELIEF):
                at = np.isclose(levels, z)
                assert at.mean() > 0.2
                assert np.abs(img[same][at] - truth[at]).mean() < 3.0, z
            assert (ids == -1).mean() > 0.005  # the walls are seen too
    finally:
        r.close()


K320 = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])
DESIRED = pose([0, 0, 0], [0.0, 0.0, 0.6])
CURRENT = {
    "tilted": pose([8, -5, 15], [0.04, -0.03, 0.68]),
    "turned": pose([-6, 8, -25], [-0.03, 0.04, 0.55]),
}


@pytest.fixture(scope="module")
def steps_images():
    r = MujocoPlaneRenderer(K320, 320, 240, None, SIZE, relief=RELIEF, tile=TILE)
    try:
        yield r.render_gray(DESIRED), {name: r.render_gray(T) for name, T in CURRENT.items()}
    finally:
        r.close()


def true_error(c, T_c):
    """Each match's distance (px) from its desired pixel's scene point projected in the current camera, and
    the point's level (+1, -1; 0 on a wall)."""
    points, ids = cast(DESIRED, K320, c.desired)
    p = points @ T_c[:3, :3].T + T_c[:3, 3]
    px = p[:, :2] / p[:, 2:] * (K320[0, 0], K320[1, 1]) + K320[:2, 2]
    level = np.where(ids >= TOP, np.sign(points[:, 2]), 0.0)
    return np.linalg.norm(px - c.current, axis=1), level


@pytest.mark.parametrize("view", list(CURRENT))
def test_the_essential_front_end_keeps_both_levels_and_the_homography_half(steps_images, view):
    """On the steps, RANSAC's essential matrix keeps the true matches of both levels (precision and recall
    against the ray cast), while a homography drops about half of them: what the homography laws lose of the
    scene. Measured at ransac_px 2: E's precision 0.97-0.98, recall 0.83-1.0, 43-57 % of its inliers on
    each level; the homography's recall 0.55-0.56."""
    desired, current = steps_images
    T_c = CURRENT[view]
    out = {}
    for model in ("essential", "homography"):
        fe = KeypointFrontEnd(K320, model=model, ransac_px=2.0)
        fe.set_desired(desired)
        c = fe.match(current[view])
        out[model] = (c, *true_error(c, T_c))
    c, err, level = out["essential"]
    assert c.inlier.sum() >= 40
    assert np.mean(err[c.inlier] < 3.0) >= 0.95 and np.median(err[c.inlier]) < 1.0
    assert np.mean(c.inlier[err < 1.0]) >= 0.8
    tops = level[c.inlier]
    assert min(np.mean(tops == 1), np.mean(tops == -1)) > 0.3
    ch, err_h, _ = out["homography"]
    assert np.mean(err_h[ch.inlier] < 3.0) >= 0.95
    assert np.mean(ch.inlier[err_h < 1.0]) < 0.7


# --- the essential matrix's displacement and laws ------------------------------------------------------------------


def relief_views(T_c, rng, n=30, noise=0.0):
    """Normalized views (xy, xy*), depths (Z, Z*) of n points on two levels (+-RELIEF about z = 0.75 in the
    desired camera, which is the world's), seen from T_c (the current camera in the world), and the prior: the
    points' desired depths' mean, 10 % trimmed at each end (what the law scales its translation to)."""
    from scipy.stats import trim_mean

    P = np.c_[rng.uniform(-0.3, 0.3, (n, 2)), 0.75 + RELIEF * rng.choice([-1.0, 1.0], n)]
    Pc = (P - T_c[:3, 3]) @ T_c[:3, :3]  # T_c^-1 applied to the rows
    xy = Pc[:, :2] / Pc[:, 2:] + rng.normal(0.0, noise, (n, 2))
    return (xy, Pc[:, 2]), (P[:, :2] / P[:, 2:], P[:, 2]), float(trim_mean(P[:, 2], 0.1))


def test_the_essential_displacement_is_the_true_pose_and_depths():
    """Noise-free views: R, t (the desired camera in the current one) and every depth equal the truth, and the
    model is the essential matrix (to 1e-5: OpenCV's USAC stops its local optimisation there). With noise of
    1e-3 (0.3 px at f = 300) over 30 points: measured median errors 0.2 deg and 1.7 % of the translation, worst
    0.63 deg and 4.3 % (plain RANSAC, before the local optimisation, gave 0.97 deg and 8 %, worst 4.6 deg and
    40 %, and a wrong pose on one noise-free view). Fails with t's sign or the scale's mean swapped for a
    median (checked)."""
    from ibvs_gym.controllers.essential import displacement

    rng = np.random.default_rng(0)
    rotation_deg, translation = [], []
    for k in range(20):
        # a lateral translation of 8 cm at least: parallax (about 0.03) well above the homography test's 0.01
        lateral = rng.choice([-1.0, 1.0], 2) * rng.uniform(0.08, 0.15, 2)
        T_c = pose(rng.uniform(-20, 20, 3), (*lateral, rng.uniform(-0.15, 0.15)))
        (xy, z), (xy_star, z_star), prior = relief_views(T_c, rng)
        T = np.linalg.inv(T_c)  # desired (world) -> current
        d = displacement(xy, xy_star, prior)
        assert d.model == "essential", k
        np.testing.assert_allclose(d.R, T[:3, :3], atol=1e-5, err_msg=f"view {k}")
        np.testing.assert_allclose(d.t, T[:3, 3], atol=1e-5, err_msg=f"view {k}")
        np.testing.assert_allclose(d.z_star, z_star, rtol=1e-4, err_msg=f"view {k}")
        np.testing.assert_allclose(d.z, z, rtol=1e-4, err_msg=f"view {k}")
        (xy, z), (xy_star, z_star), prior = relief_views(T_c, rng, noise=1e-3)
        d = displacement(xy, xy_star, prior, threshold=0.005)
        rotation_deg.append(np.rad2deg(Rotation.from_matrix(d.R @ T[:3, :3].T).magnitude()))
        translation.append(np.linalg.norm(d.t - T[:3, 3]) / np.linalg.norm(T[:3, 3]))
    assert np.median(rotation_deg) < 0.5 and max(rotation_deg) < 1.5
    assert np.median(translation) < 0.04 and max(translation) < 0.1


def test_no_parallax_takes_the_homography():
    """A pure rotation: one homography explains every point, E is undefined: the displacement is the rotation,
    t = 0, every depth at the prior. A plane seen from a translated camera: the homography too, the exact
    pose (the prior its depth on the axis). Too few points, a wrong depth: clear errors."""
    from ibvs_gym.controllers.essential import displacement

    rng = np.random.default_rng(1)
    T_c = pose([3, -2, 30], [0.0, 0.0, 0.0])
    (xy, _), (xy_star, _), prior = relief_views(T_c, rng)
    d = displacement(xy, xy_star, prior)
    assert d.model == "homography"
    np.testing.assert_allclose(d.R, T_c[:3, :3].T, atol=1e-7)
    np.testing.assert_allclose(d.t, 0.0, atol=1e-9)
    np.testing.assert_allclose(d.z_star, prior)
    P = np.c_[rng.uniform(-0.3, 0.3, (20, 2)), np.full(20, 0.75)]
    T_c = pose([5, -4, 12], [0.05, -0.02, 0.1])
    Pc = (P - T_c[:3, 3]) @ T_c[:3, :3]
    d = displacement(Pc[:, :2] / Pc[:, 2:], P[:, :2] / P[:, 2:], 0.75)
    T = np.linalg.inv(T_c)
    assert d.model == "homography"
    np.testing.assert_allclose(d.t, T[:3, 3], atol=1e-6)
    np.testing.assert_allclose(d.z, Pc[:, 2], rtol=1e-6)
    with pytest.raises(ValueError, match="N >= 5"):
        displacement(xy[:4], xy_star[:4], prior)
    with pytest.raises(ValueError, match="depth"):
        displacement(xy, xy_star, 0.0)


M = 40
SPACE = gym.spaces.Box(-10, 10, (7 * M + 2,), np.float32)
ACT = gym.spaces.Box(-1, 1, (6,), np.float32)


def observation(xy, xy_star, prior, inlier=None):
    from test_keypoint_servo import observation as rows

    return rows(xy, xy_star, prior, inlier, m=M)


def test_the_essential_laws_are_pbvs_and_ibvs_on_the_true_pose_and_depths():
    """KeypointEssentialPolicy's twist is (lambda t, -lambda theta u(c*Rc)) of the true pose (scipy's rotation
    vectors); KeypointIBVSPolicy(depth="essential") is the point law at the true depths (its interaction matrix
    written here); an outlier row changes neither; fewer than five points stop both."""
    from ibvs_gym.policies.keypoints import KeypointEssentialPolicy, KeypointIBVSPolicy

    rng = np.random.default_rng(2)
    pbvs = KeypointEssentialPolicy(SPACE, ACT, M, 100.0, 100.0, gain=0.6)
    ibvs = KeypointIBVSPolicy(SPACE, ACT, M, 100.0, 100.0, 0.7, "mean", depth="essential")
    for _ in range(10):
        lateral = rng.choice([-1.0, 1.0], 2) * rng.uniform(0.08, 0.15, 2)
        T_c = pose(rng.uniform(-25, 25, 3), (*lateral, rng.uniform(-0.15, 0.15)))
        (xy, z), (xy_star, z_star), prior = relief_views(T_c, rng)
        T = np.linalg.inv(T_c)
        wrong = np.r_[xy, [[0.2, -0.1]]]
        star = np.r_[xy_star, [[-0.3, 0.25]]]
        obs = observation(wrong, star, prior, np.r_[np.ones(len(xy)), 0.0])[None]
        expected = np.r_[0.6 * T[:3, 3], -0.6 * Rotation.from_matrix(T_c[:3, :3]).as_rotvec()]
        np.testing.assert_allclose(pbvs.twist(obs)[0], expected, atol=1e-5)
        Ls = []
        for p, d in ((xy, z), (xy_star, z_star)):
            x, y = p[:, 0], p[:, 1]
            Li = np.zeros((2 * len(x), 6))
            Li[0::2] = np.c_[-1 / d, np.zeros_like(x), x / d, x * y, -(1 + x**2), y]
            Li[1::2] = np.c_[np.zeros_like(x), -1 / d, y / d, 1 + y**2, -x * y, -x]
            Ls.append(Li)
        want = -0.7 * np.linalg.pinv((Ls[0] + Ls[1]) / 2) @ (xy - xy_star).reshape(-1)
        np.testing.assert_allclose(ibvs.twist(obs)[0], want, rtol=1e-4, atol=1e-5)
    few = observation(xy[:4], xy_star[:4], prior)[None]
    assert not pbvs.twist(few).any()
    with pytest.raises(ValueError, match="min_points"):
        KeypointEssentialPolicy(SPACE, ACT, M, 1.0, 1.0, min_points=4)


# --- the env ---------------------------------------------------------------------------------------------------

ENV = "ibvs_gym/KeypointServo-v0"


def test_the_steps_env_serves_the_relief_target_and_checks_its_arguments():
    """Both checkers on the steps scene; its target is the relief's corners (on the four tiles' centres, at the
    tiles' heights); its inliers are mostly true matches of the relief (the ray cast in the env's own camera,
    within 3 px at 160 x 120), over 20 starts. The essential matrix is a weaker test than a homography (a point
    need only lie near its epipolar line): measured, 87 % of its inliers are true pooled over these starts,
    and a start with 7 matches had none true; a scene or a model outside the lists is refused by name."""
    from vector_check import check_env_both

    from ibvs_gym.envs.keypoint_servo import rows_of

    check_env_both(ENV, scene="steps", model="essential")
    env = gym.make(ENV, scene="steps", model="essential")
    u = env.unwrapped
    pts = u.config.object_points
    np.testing.assert_allclose(pts[:, 2], height(pts[:, 0], pts[:, 1]))
    np.testing.assert_allclose(np.abs(pts[:, :2]), TILE / 2)
    K, errors, shares = u.K, [], []
    for seed in range(4, 24):
        r = rows_of(env.reset(seed=seed)[0], u.max_matches)
        ok = r["inlier"]
        points, _ = cast(u.config.T_cd_o, K, r["desired"][ok] * (K[0, 0], K[1, 1]) + K[:2, 2])
        T = u.core.T_c_o()[0]
        p = points @ T[:3, :3].T + T[:3, 3]
        px = p[:, :2] / p[:, 2:] * (K[0, 0], K[1, 1]) + K[:2, 2]
        errors.append(np.linalg.norm(px - (r["current"][ok] * (K[0, 0], K[1, 1]) + K[:2, 2]), axis=1))
        shares.append(np.mean(errors[-1] < 3.0))
    err = np.concatenate(errors)
    assert len(err) >= 300 and np.mean(err < 3.0) >= 0.8 and np.median(shares) >= 0.85
    env.close()
    with pytest.raises(ValueError, match="scene"):
        gym.make(ENV, scene="cube")
    with pytest.raises(ValueError, match="model"):
        gym.make(ENV, model="affine")


@pytest.mark.parametrize("name", ["keypoint PBVS (essential matrix)", "keypoint IBVS mean (essential depths)"])
def test_the_essential_laws_servo_the_steps(name):
    """Registered and served on the steps scene's nominal starts with the essential front end."""
    from test_keypoint_servo import served

    from ibvs_gym import baselines

    venv = gym.make_vec(ENV, num_envs=8, vectorization_mode="vector_entry_point", scene="steps", model="essential")
    assert served(venv, baselines.get(name).policy(venv, 4.0)) >= 0.75


IMAGES = "ibvs_gym/KeypointServoImages-v0"


def test_the_image_variant_sees_the_steps_and_the_photometric_law_servoes_them():
    """KeypointServoImages-v0 with scene="steps": both checkers; its observation's desired image is the steps'
    render at the desired pose (``MujocoPlaneRenderer`` with the relief, whose pixels the ray cast checks above),
    not the plane's, which differs by more than 10 gray levels on average; its target is the relief's corners;
    and the photometric law (the features part's image law, at its tuned gain on near, 100) brings 6 of 8
    near starts within tolerance on the steps (measured: 9 of 10)."""
    from test_keypoint_servo import served
    from vector_check import check_env_both

    from ibvs_gym import baselines
    from ibvs_gym.envs.appearance import texture as appearance_texture
    from ibvs_gym.envs.keypoint_views import PLANE_SIZE

    check_env_both(IMAGES, scene="steps")
    env = gym.make(IMAGES, scene="steps", tier="near")
    u = env.unwrapped
    obs, _ = env.reset(seed=3)
    desired = obs[..., 1].astype(float)
    h, w = desired.shape
    pts = u.config.object_points
    np.testing.assert_allclose(pts[:, 2], height(pts[:, 0], pts[:, 1]))
    for relief, close in ((RELIEF, True), (0.0, False)):
        r = MujocoPlaneRenderer(u.K, w, h, appearance_texture("camera"), PLANE_SIZE, relief=relief, tile=TILE)
        try:
            diff = np.abs(r.render_gray(u.config.T_cd_o).astype(float) - desired).mean()
        finally:
            r.close()
        assert (diff < 0.5) if close else (diff > 10.0), (relief, diff)
    env.close()
    venv = gym.make_vec(IMAGES, num_envs=8, vectorization_mode="vector_entry_point", scene="steps", tier="near")
    assert served(venv, baselines.get("photometric VS (Levenberg-Marquardt)").policy(venv, 100.0)) >= 0.75
