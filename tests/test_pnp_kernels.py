"""The batched planar PnP (``ibvs_gym.controllers.pnp_kernels``) against OpenCV's solvePnP and
solvePnPRefineLM, and against facts independent of both: the true pose of noise-free views, and the
first-order optimality of the refined pose (finite differences of the reprojection error)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ibvs_gym.controllers import pbvs, pnp_kernels
from ibvs_gym.geometry import se3

SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
#: six coplanar points on a tilted plane, not a square (the DLT path, the canonical frame's rotation)
HEXAGON = (
    se3.from_translation_thetau([0.02, -0.01, 0.03], [0.3, -0.2, 0.4])
    @ np.c_[
        0.12 * np.cos(np.linspace(0, 2 * np.pi, 6, endpoint=False)) * [1, 1.3, 0.8, 1, 1.1, 0.9],
        0.12 * np.sin(np.linspace(0, 2 * np.pi, 6, endpoint=False)),
        np.zeros(6),
        np.ones(6),
    ].T
).T[:, :3]
K = np.eye(3)


def project(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    X = points @ T[:3, :3].T + T[:3, 3]
    return X[:, :2] / X[:, 2:]


def random_views(
    points: np.ndarray, count: int, noise: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(true poses (B, 4, 4), views (B, N, 2)): distances 0.3-2 m, tilts up to ~45 deg, any roll."""
    poses = np.stack(
        [
            se3.from_translation_thetau(
                [*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.3, 2.0)],
                [*rng.uniform(-0.8, 0.8, 2), rng.uniform(-3.1, 3.1)],
            )
            for _ in range(count)
        ]
    )
    views = np.stack([project(points, T) for T in poses])
    return poses, views + rng.normal(0.0, noise, views.shape)


def solve(points: np.ndarray, views: np.ndarray, refined: bool) -> tuple[np.ndarray, np.ndarray]:
    uv, T_k_o = pnp_kernels.planar_frame(points)
    T_c_k = np.zeros((views.shape[0], 4, 4))
    status = np.full(views.shape[0], -1, dtype=np.int8)
    pnp_kernels.planar_pnp_into(uv, np.ascontiguousarray(views), T_c_k, status, refined)
    return T_c_k @ T_k_o, status


def reprojection(points: np.ndarray, view: np.ndarray, R: np.ndarray, t: np.ndarray) -> float:
    return float(((project(points, np.r_[np.c_[R, t], [[0, 0, 0, 1]]]) - view) ** 2).sum())


def pose_gap(T: np.ndarray, R: np.ndarray, t: np.ndarray) -> float:
    return max(np.abs(T[:3, :3] - R).max(), np.abs(T[:3, 3] - np.ravel(t)).max())


def test_planar_frame_maps_the_points_onto_their_plane_about_the_centroid():
    for points in (SQUARE, HEXAGON):
        uv, T_k_o = pnp_kernels.planar_frame(points)
        in_k = points @ T_k_o[:3, :3].T + T_k_o[:3, 3]
        np.testing.assert_allclose(in_k[:, 2], 0.0, atol=1e-15)
        np.testing.assert_allclose(in_k[:, :2], uv, atol=1e-15)
        np.testing.assert_allclose(uv.mean(axis=0), 0.0, atol=1e-15)
        assert np.linalg.det(T_k_o[:3, :3]) == pytest.approx(1.0)


def test_four_points_give_opencv_ippe_on_ten_thousand_noisy_views():
    """What solvePnP(SOLVEPNP_IPPE) returns, to rounding: with four points both homographies are exact.
    Where OpenCV's two errors tie in its float32 comparison, either of its two poses is accepted."""
    rng = np.random.default_rng(7)
    _, views = random_views(SQUARE, 10_000, 1.0 / 800, rng)
    T, status = solve(SQUARE, views, refined=False)
    assert (status == pnp_kernels.OK).all()
    worst, ties = 0.0, 0
    for b in range(views.shape[0]):
        image = views[b].reshape(-1, 1, 2)
        _, rvecs, tvecs, errs = cv2.solvePnPGeneric(SQUARE, image, K, None, flags=cv2.SOLVEPNP_IPPE)
        gaps = [pose_gap(T[b], cv2.Rodrigues(r)[0], t) for r, t in zip(rvecs, tvecs, strict=True)]
        if gaps[0] > 1e-8 and np.float32(errs[0, 0]) == np.float32(errs[1, 0]):
            ties += 1
            worst = max(worst, gaps[1])
        else:
            worst = max(worst, gaps[0])
    assert worst < 1e-8
    assert ties < 10


def test_noise_free_views_give_the_true_pose():
    rng = np.random.default_rng(8)
    for points in (SQUARE, HEXAGON):
        poses, views = random_views(points, 2000, 0.0, rng)
        for refined in (False, True):
            T, status = solve(points, views, refined)
            assert (status == pnp_kernels.OK).all()
            np.testing.assert_allclose(T, poses, atol=1e-8)


def _gradient_and_newton_decrease(points: np.ndarray, view: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    """(the reprojection error, the decrease a Gauss-Newton step from T would promise), from central
    finite differences of the residuals in the pose's six directions (translation, left rotation)."""

    def residual(d: np.ndarray) -> np.ndarray:
        step = se3.from_translation_thetau([0, 0, 0], d[3:])
        R = step[:3, :3] @ T[:3, :3]
        return (project(points, np.r_[np.c_[R, T[:3, 3] + d[:3]], [[0, 0, 0, 1]]]) - view).ravel()

    r0 = residual(np.zeros(6))
    h = 1e-6
    J = np.stack([(residual(h * e) - residual(-h * e)) / (2 * h) for e in np.eye(6)], axis=1)
    g = J.T @ r0
    return float(r0 @ r0), float(g @ np.linalg.solve(J.T @ J, g))


@pytest.mark.parametrize("points", [SQUARE, HEXAGON], ids=["square", "hexagon"])
def test_refined_poses_are_least_squares_and_no_worse_than_opencv_lm(points):
    """The refined pose is stationary (a Gauss-Newton step would gain nothing), and its error is at most
    that of OpenCV's solvePnPRefineLM run to convergence from each of OpenCV's IPPE poses."""
    rng = np.random.default_rng(9)
    _, views = random_views(points, 300, 1.0 / 800, rng)
    T, status = solve(points, views, refined=True)
    T0, _ = solve(points, views, refined=False)
    assert (status == pnp_kernels.OK).all()
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 500, 1e-15)
    for b in range(views.shape[0]):
        image = views[b].reshape(-1, 1, 2)
        err, promise = _gradient_and_newton_decrease(points, views[b], T[b])
        assert promise <= 1e-9 * err
        assert err <= reprojection(points, views[b], T0[b, :3, :3], T0[b, :3, 3]) * (1 + 1e-12)
        _, rvecs, tvecs, _ = cv2.solvePnPGeneric(points, image, K, None, flags=cv2.SOLVEPNP_IPPE)
        lm = []
        for r, t in zip(rvecs, tvecs, strict=True):
            r, t = cv2.solvePnPRefineLM(points, image, K, None, r.copy(), t.copy(), criteria=criteria)
            lm.append(reprojection(points, views[b], cv2.Rodrigues(r)[0], t.ravel()))
        assert err <= min(lm) * (1 + 1e-9)


def test_degenerate_views_are_refused_with_a_status():
    uv, _ = pnp_kernels.planar_frame(SQUARE)
    line = np.c_[np.linspace(-0.1, 0.1, 4), np.zeros(4)]  # the plane seen edge on
    coincident = np.zeros((4, 2))
    three_on_a_line = np.array([[-0.1, 0.0], [0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])
    views = np.stack([line, coincident, three_on_a_line])
    status = np.full(3, -1, dtype=np.int8)
    T = np.full((3, 4, 4), 7.0)
    pnp_kernels.planar_pnp_into(uv, views, T, status, False)
    assert (status == pnp_kernels.NO_HOMOGRAPHY).all()
    assert (T == 7.0).all()  # a failed view's pose is left untouched


def test_pbvs_batched_poses_equal_opencv_per_view_and_it_takes_the_views_the_kernel_refuses():
    """estimate_poses: the kernel's poses where it solves, OpenCV's where it does not (three of four image
    points on a line is no homography to the kernel, while OpenCV's IPPE, with its least-squares
    homography, still returns a pose), a clear error or a failed flag when degenerate."""
    rng = np.random.default_rng(10)
    _, views = random_views(SQUARE, 50, 1.0 / 800, rng)
    odd = np.array([[-0.09, 0.02], [0.01, 0.02], [0.11, 0.02], [0.01, 0.12]])  # three on y = 0.02
    views = np.concatenate([views, odd[None]])
    T = pbvs.estimate_poses(SQUARE, views)
    status = np.empty(1, dtype=np.int8)
    pnp_kernels.planar_pnp_into(pnp_kernels.planar_frame(SQUARE)[0], odd[None], np.empty((1, 4, 4)), status, False)
    assert status[0] == pnp_kernels.NO_HOMOGRAPHY
    for b in range(views.shape[0]):
        ok, r, t = cv2.solvePnP(SQUARE, views[b].reshape(-1, 1, 2), K, None, flags=cv2.SOLVEPNP_IPPE)
        assert ok
        assert pose_gap(T[b], cv2.Rodrigues(r)[0], t) < 1e-8
    line = np.c_[np.linspace(-0.1, 0.1, 4), np.zeros(4)]
    with pytest.raises(ValueError, match="xy: the image points are coincident or collinear"):
        pbvs.estimate_poses(SQUARE, np.stack([views[0], line]))
    law = pbvs.PBVS(SQUARE, 1.0, on_failure="zero")
    twist = law.control(np.stack([views[0], line]), None, np.broadcast_to(views[1], (2, 4, 2)))
    assert law.failed.tolist() == [False, True]
    assert (twist[1] == 0).all() and np.abs(twist[0]).max() > 0


def test_pbvs_refine_pose_lowers_the_reprojection_error():
    rng = np.random.default_rng(11)
    _, views = random_views(SQUARE, 200, 2.0 / 800, rng)
    plain = pbvs.estimate_poses(SQUARE, views)
    refined = pbvs.estimate_poses(SQUARE, views, refine=True)
    e0 = [reprojection(SQUARE, v, T[:3, :3], T[:3, 3]) for v, T in zip(views, plain, strict=True)]
    e1 = [reprojection(SQUARE, v, T[:3, :3], T[:3, 3]) for v, T in zip(views, refined, strict=True)]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(e0, e1, strict=True))
    assert np.mean(e1) < 0.9 * np.mean(e0)
    with pytest.raises(ValueError, match="refine_pose"):
        pbvs.PBVS(SQUARE, 1.0, refine_pose=1)
