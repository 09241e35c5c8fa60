"""The compiled homography kernels against OpenCV's calls, their oracle, on 10^4 random views each:
general views, near-pure rotations (OpenCV's rotation branch), exact half-turns, noisy points, views with
three points collinear (no homography) and points behind the camera."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ibvs_gym.controllers import homography_kernels as hk
from ibvs_gym.controllers.hybrid import HybridVS, homography_motion
from ibvs_gym.geometry import se3
from ibvs_gym.sim import desired_features, square_target

TARGET = square_target(0.2)
XY_STAR, Z_STAR = desired_features(TARGET, se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0]))
CASES = 10_000


COLLINEAR_KIND = 4


def random_views(rng: np.random.Generator, count: int) -> np.ndarray:
    """(count, 4, 2) current views of the target: a mix of the kinds in the module docstring, view i of
    kind i % 6 (COLLINEAR_KIND: three points on a line)."""
    views = []
    while len(views) < count:
        kind = len(views) % 6
        ang = rng.uniform(-np.pi, np.pi) * np.array([0.3, 0.3, 1.0])
        pos = [*rng.uniform(-0.3, 0.3, 2), rng.uniform(0.3, 2.5)]
        if kind == 1:  # the camera turned about its centre (and moved by 1e-6 m): H^T H near I
            turn = se3.from_translation_thetau(rng.normal(0, 1e-6, 3), rng.normal(0, 0.3, 3))
            T_c_o = turn @ se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0])
            pos, ang = T_c_o[:3, 3], se3.log(T_c_o)[3:]
        elif kind == 2:  # a half-turn about the optical axis, within 1e-9
            ang = np.array([0.0, 0.0, np.pi]) + rng.normal(0, 1e-9, 3)
        xy, z = desired_features(TARGET, se3.from_translation_thetau(pos, ang))
        if kind == 3:
            xy = xy + rng.normal(0, 0.003, xy.shape)
        elif kind == 4:  # three points on a line
            xy[2] = xy[0] + rng.uniform(-2, 2) * (xy[1] - xy[0])
        elif kind == 5 and (z > 0).all():  # a point behind the camera (the image of its mirror)
            xy[rng.integers(4)] *= -1.0
        views.append(xy)
    return np.array(views)


@pytest.fixture(scope="module")
def views() -> np.ndarray:
    return random_views(np.random.default_rng(20261217), CASES)


def test_thetau_is_cv2_rodrigues_on_random_and_half_turn_rotations(rng):
    """theta u of rotations, of near-rotations (OpenCV orthonormalizes them) and of half-turns (where
    OpenCV's sign convention decides the axis): equal to cv2.Rodrigues."""
    for k in range(CASES):
        w = rng.normal(size=3)
        w *= (np.pi - 10.0 ** rng.uniform(-12, -3) if k % 3 == 0 else rng.uniform(0, np.pi)) / np.linalg.norm(w)
        R = se3.exp(np.r_[0.0, 0.0, 0.0, w])[:3, :3]
        if k % 3 == 1:
            R = R + rng.normal(0, 1e-4, (3, 3))
        # within 1e-3 of pi, theta = acos(c) turns a rounding of c into up to 1e-16 / sin(theta): looser there
        tol = 1e-6 if k % 3 == 0 else 1e-10
        np.testing.assert_allclose(hk.opencv_thetau(R), cv2.Rodrigues(R)[0].ravel(), rtol=0, atol=tol, err_msg=f"{k}")


def test_decompose_is_opencvs_step_by_step(views):
    """The same homography in, OpenCV's solutions out (same order, signs and the rotation branch), to 1e-5:
    the scale (OpenCV's SVD here, numpy's there) differs by rounding, which the square roots of the
    decomposition's minors amplify where a minor nears zero."""
    rs, ts, ns = np.empty((4, 3, 3)), np.empty((4, 3)), np.empty((4, 3))
    ours, theirs, counts = [], [], []
    for k, xy in enumerate(views):
        H, _ = cv2.findHomography(XY_STAR, xy, 0)
        if k % 6 == COLLINEAR_KIND or H is None or not np.isfinite(H).all():
            continue  # a homography of float32 rounding: its minors' signs are the rounding's
        hn = H / np.linalg.svd(H, compute_uv=False)[1]
        count = hk.decompose(hn, rs, ts, ns)
        _, Rs, Ts, Ns = cv2.decomposeHomographyMat(H, np.eye(3))
        assert count == len(Rs), f"view {k}"
        counts.append(count)
        for j in range(count):
            ours.append(np.r_[rs[j].ravel(), ts[j], ns[j]])
            theirs.append(np.r_[Rs[j].ravel(), Ts[j].ravel(), Ns[j].ravel()])
    np.testing.assert_allclose(np.array(ours), np.array(theirs), rtol=0, atol=1e-5)
    assert counts.count(1) > 1000 and counts.count(4) > 5000  # both of OpenCV's branches


def test_four_point_homography_is_exact_and_opencvs_within_its_float32(views):
    """Every homography maps the four desired points onto the current ones (to 1e-9: exact, where
    OpenCV's float32 leaves residuals); where the points are far from degenerate (|H| < 100) it is OpenCV's
    findHomography within that rounding; three points collinear: the kernel finds none (OpenCV's float32
    sometimes finds one)."""
    h = np.empty((3, 3))
    compared = 0
    m_star = np.c_[XY_STAR, np.ones(4)].T
    for k, xy in enumerate(views):
        ok = hk.four_point_homography(XY_STAR, np.ascontiguousarray(xy), h)
        if k % 6 == COLLINEAR_KIND:
            assert not ok
            continue
        assert ok, f"view {k}"
        mapped = h @ m_star
        np.testing.assert_allclose((mapped[:2] / mapped[2]).T, xy, rtol=0, atol=1e-9 * np.abs(xy).max())
        H, _ = cv2.findHomography(XY_STAR, xy, 0)
        if np.abs(H).max() < 100:
            tol = 1e-5 * np.abs(H).max() * np.linalg.cond(H)
            np.testing.assert_allclose(h, H, rtol=0, atol=tol, err_msg=f"view {k}")
            compared += 1
    assert compared > 7000


def test_homography_motion_chooses_as_the_opencv_path(views):
    """The solution chosen (c*Rc and H): the kernel's equal to hybrid.homography_motion's (OpenCV) within
    OpenCV's float32 precision, and both say "no homography" for the same views, but for three points
    collinear, where the kernel always says so."""
    r, h = np.empty((3, 3)), np.empty((3, 3))
    for k, xy in enumerate(views):
        try:
            R0, H0 = homography_motion(xy, XY_STAR)
        except ValueError:
            R0 = H0 = None
        ok = hk.homography_motion_into(np.ascontiguousarray(xy), XY_STAR, r, h)
        if k % 6 == COLLINEAR_KIND:
            assert not ok
            continue
        assert ok == (R0 is not None), f"view {k}: kernel {ok}, OpenCV {R0 is not None}"
        if ok:
            # float32's rounding, carried through the decomposition by H's condition number
            tol = 1e-5 * np.linalg.cond(H0)
            np.testing.assert_allclose(r, R0, rtol=0, atol=tol, err_msg=f"view {k}")
            np.testing.assert_allclose(h, H0, rtol=0, atol=tol * max(1.0, np.abs(H0).max()), err_msg=f"view {k}")


def test_the_batched_law_is_the_per_camera_opencv_law(views):
    """HybridVS on four points (the kernel) against its camera-by-camera OpenCV path (which it takes for
    more points), on 10^4 cameras at once: the same failures (collinear views aside), the same twists
    within 1e-4 of their size, except at a half-turn, where theta u and -theta u are the same rotation and
    float32 rounding picks the sign in OpenCV; there the rotation is still a half-turn about the same axis."""
    xy = views
    ctrl = HybridVS(0.7, on_failure="zero")
    ours = ctrl.control(xy, None, XY_STAR, Z_STAR)
    failed, error = ctrl.failed.copy(), ctrl.error.copy()
    theirs, their_failed = np.zeros_like(ours), np.zeros(len(xy), dtype=bool)
    zs = np.broadcast_to(Z_STAR, (len(xy), 4))
    for i in range(len(xy)):
        try:
            theirs[i], _ = ctrl._one(xy[i], XY_STAR, zs[i])
        except ValueError:
            their_failed[i] = True
    collinear = np.arange(len(xy)) % 6 == COLLINEAR_KIND
    assert failed[collinear].all()  # the kernel refuses them; OpenCV's float32 sometimes does not
    np.testing.assert_array_equal(failed[~collinear], their_failed[~collinear])
    assert failed[~collinear].sum() > CASES // 20 and (ours[~failed] != 0).any(axis=1).all()
    failed |= their_failed
    theta = np.linalg.norm(error[:, 3:], axis=1)
    half_turn = np.pi - theta < 1e-4
    assert half_turn.sum() > CASES // 10
    scale = np.maximum(np.abs(theirs).max(axis=1, keepdims=True), 1e-3)
    rows = ~failed & ~half_turn
    np.testing.assert_allclose(ours[rows] / scale[rows], theirs[rows] / scale[rows], rtol=0, atol=1e-4)
    turn = ~failed & half_turn
    np.testing.assert_allclose(np.abs(ours[turn, 3:]), np.abs(theirs[turn, 3:]), rtol=0, atol=1e-4)


@pytest.mark.parametrize("n_points", [5, 8])
def test_more_points_take_the_opencv_path(rng, n_points):
    """Beyond four points OpenCV's least squares (with its refinement) runs camera by camera: the same
    twist as one camera's call."""
    pts = np.c_[rng.uniform(-0.15, 0.15, (n_points, 2)), np.zeros(n_points)]
    xy_star, z_star = desired_features(pts, se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0]))
    xy = np.stack([desired_features(pts, se3.from_translation_thetau([0.05, 0, 1.0], [0, 0, a]))[0] for a in (0.3, 1)])
    noisy = xy + rng.normal(0, 1e-3, xy.shape)
    ctrl = HybridVS(0.5)
    batch = ctrl.control(noisy, None, xy_star, z_star)
    assert batch.shape == (2, 6) and np.isfinite(batch).all() and np.abs(batch).max() > 0.01
    for i in range(2):
        np.testing.assert_array_equal(batch[i], ctrl._one(noisy[i], xy_star, z_star)[0])


def test_where_two_singular_values_meet_the_motion_is_the_true_one(rng):
    """A translation along the optical axis (Gans et al.'s second task) and a camera turned about its centre
    with a small translation (the third task's first steps): there two singular values of H meet, the
    decomposition's minors round to either side of zero and OpenCV's square roots of them give NaN (its
    path then falls back to H's nearest rotation, 2e-3 off on the third task). The kernel clamps them at
    zero and finds the true c*Rc, to 1e-7 (but where OpenCV's rotation branch takes H itself for it)."""
    T_cd_o = se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0])
    r, h = np.empty((3, 3)), np.empty((3, 3))
    rs, ts, ns = np.empty((4, 3, 3)), np.empty((4, 3)), np.empty((4, 3))
    worst = {1: 0.0, 4: 0.0}  # by the decomposition's branch: OpenCV's rotation branch (R = H) or the full one
    for k in range(2000):
        if k % 2 == 0:
            T_cd_c = se3.from_translation_thetau([0, 0, rng.uniform(-0.6, 0.5)], [0, 0, 0])
        else:
            move = rng.normal(size=3) * 10.0 ** rng.uniform(-5, -2)
            T_cd_c = se3.from_translation_thetau(move, rng.normal(size=3) * rng.uniform(0, 0.4))
        xy, _ = desired_features(TARGET, se3.inverse(T_cd_c) @ T_cd_o)
        assert hk.homography_motion_into(np.ascontiguousarray(xy), XY_STAR, r, h), f"view {k}"
        H, _ = cv2.findHomography(XY_STAR, xy, 0)
        branch = hk.decompose(H / np.linalg.svd(H, compute_uv=False)[1], rs, ts, ns)
        worst[branch] = max(worst[branch], float(np.abs(r - T_cd_c[:3, :3]).max()))
    # OpenCV's rotation branch takes H for the rotation when H^T H - I is within 1e-3: so far from the truth
    assert 0 < worst[1] < 2e-3 and worst[4] < 1e-7, worst


class _OpenCVPath(HybridVS):
    """HybridVS camera by camera through OpenCV's calls (the path it takes for more than four points)."""

    def control(self, xy, Z, xy_star, Z_star, t=None):
        from ibvs_gym.controllers import kernels

        single = np.ndim(xy) == 2
        pts = np.atleast_3d(xy).reshape(-1, *np.shape(xy)[-2:])
        zs = np.broadcast_to(Z_star, pts.shape[:2])
        twist = np.array([self._one(p, np.asarray(xy_star), z)[0] for p, z in zip(pts, zs, strict=True)])
        twist = kernels.saturate(twist, self.max_linear, self.max_angular)
        return twist[0] if single else twist


def test_the_published_cases_servo_as_the_opencv_path():
    """ViSP's and Gans et al.'s cases (the analytic part's): the batched law ends each as OpenCV's calls do,
    in the same number of iterations (Gans 2 and 3 are the cases where two singular values meet)."""
    from ibvs_gym.benchmark.analytic import T_CD_O, published_cases
    from ibvs_gym.sim import run_servo_batch

    cases = published_cases()
    starts = np.stack(list(cases.values()))
    ours = run_servo_batch(HybridVS(0.5), TARGET, starts, T_CD_O, max_iterations=1000)
    theirs = run_servo_batch(_OpenCVPath(0.5), TARGET, starts, T_CD_O, max_iterations=1000)
    for name, a, b in zip(cases, ours, theirs, strict=True):
        assert (a.reason, a.iterations) == (b.reason, b.iterations) == ("converged", a.iterations), name


def test_the_scale_is_the_middle_singular_value_where_values_meet_too(rng):
    """Jacobi's middle eigenvalue of H^T H against LAPACK's SVD: random matrices, and rotations of diag(1, 1, d)
    (two singular values equal, where a cubic's closed form lost half the digits)."""
    for k in range(CASES):
        if k % 2:
            turn = [se3.exp(np.r_[0.0, 0.0, 0.0, rng.normal(size=3)])[:3, :3] for _ in range(2)]
            d = rng.permutation([1.0, 1.0, rng.uniform(0.2, 3.0)])
            H = turn[0] @ np.diag(d) @ turn[1] * rng.uniform(0.1, 10.0)
        else:
            H = rng.normal(size=(3, 3))
        s = np.linalg.svd(H, compute_uv=False)[1]
        assert abs(hk.middle_singular_value(H) - s) <= 1e-13 * s, k
