"""The point interaction matrix against finite differences of the projection, and the camera model."""

import numpy as np
import pytest

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.features import point_interaction_matrix, stack_features
from ibvs_gym.geometry import se3


def project(P_c):
    return P_c[..., :2] / P_c[..., 2:3]


@pytest.mark.parametrize("n", [1, 4, 9])
def test_interaction_matrix_matches_finite_differences(rng, n):
    for _ in range(20):
        P_c = np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(0.3, 3.0, n)])
        xy, Z = project(P_c), P_c[:, 2]
        L = point_interaction_matrix(xy, Z)
        assert L.shape == (2 * n, 6)
        h = 1e-6
        for j in range(6):
            xi = np.zeros(6)
            xi[j] = h
            # the camera moves by exp(xi): points in the new camera frame are exp(xi)^-1 P_c
            plus = (se3.inverse(se3.exp(xi)) @ np.c_[P_c, np.ones(n)].T).T[:, :3]
            minus = (se3.inverse(se3.exp(-xi)) @ np.c_[P_c, np.ones(n)].T).T[:, :3]
            ds = (stack_features(project(plus)) - stack_features(project(minus))) / (2 * h)
            np.testing.assert_allclose(L[:, j], ds, rtol=1e-6, atol=1e-7)


def test_interaction_matrix_hand_checked():
    L = point_interaction_matrix(np.array([[0.1, -0.2]]), np.array([2.0]))
    x, y, iz = 0.1, -0.2, 0.5
    expected = [[-iz, 0, x * iz, x * y, -(1 + x * x), y], [0, -iz, y * iz, 1 + y * y, -x * y, -x]]
    np.testing.assert_allclose(L, expected, rtol=1e-15)


def test_interaction_matrix_batched_equals_single(rng):
    xy = rng.uniform(-0.5, 0.5, (3, 5, 4, 2))
    Z = rng.uniform(0.5, 2.0, (3, 5, 4))
    L = point_interaction_matrix(xy, Z)
    assert L.shape == (3, 5, 8, 6)
    np.testing.assert_array_equal(L[2, 1], point_interaction_matrix(xy[2, 1], Z[2, 1]))


@pytest.mark.parametrize(
    ("Z", "match"),
    [
        (np.array([1.0, -0.5]), "behind the camera"),
        (np.array([1.0, 0.0]), "behind the camera"),
        (np.array([1.0, 1e-7]), "too close"),
        (np.array([1.0, np.nan]), "finite"),
    ],
)
def test_interaction_matrix_rejects_bad_depth(Z, match):
    with pytest.raises(ValueError, match=match):
        point_interaction_matrix(np.zeros((2, 2)), Z)


def test_interaction_matrix_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"Z must have shape"):
        point_interaction_matrix(np.zeros((4, 2)), np.ones(3))
    with pytest.raises(ValueError, match=r"xy must"):
        point_interaction_matrix(np.zeros((4, 3)), np.ones(4))
    with pytest.raises(ValueError, match=r"xy must be finite"):
        point_interaction_matrix(np.full((4, 2), np.inf), np.ones(4))


def test_camera_round_trip_and_projection(rng):
    cam = PinholeCamera(fx=600, fy=500, cx=310, cy=250, width=640, height=480)
    uv = rng.uniform(0, 640, (10, 2))
    np.testing.assert_allclose(cam.to_pixels(cam.normalize(uv)), uv, rtol=1e-14)
    xy, _ = cam.project(np.array([[0.2, -0.1, 2.0]]))
    np.testing.assert_allclose(xy, [[0.1, -0.05]])
    np.testing.assert_allclose(cam.to_pixels(xy), [[370.0, 225.0]])
    np.testing.assert_allclose(cam.K @ [0.2, -0.1, 2.0] / 2.0, [370.0, 225.0, 1.0])
    inside = cam.in_view(np.array([[0, 0], [639, 479], [639.5, 10], [-0.1, 10], [320, 240]]))
    np.testing.assert_array_equal(inside, [True, True, False, False, True])
    assert not cam.in_view(np.array([[5.0, 240.0]]), margin=10).any()


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"fx": -1.0}, "fx"),
        ({"fy": 0.0}, "fy"),
        ({"cx": np.nan}, "cx"),
        ({"width": 0}, "width"),
        ({"height": 2.5}, "height"),
    ],
)
def test_camera_rejects_bad_intrinsics(kwargs, name):
    with pytest.raises((ValueError, TypeError), match=rf"^{name} "):
        PinholeCamera(**kwargs)


def test_camera_project_rejects_points_behind():
    with pytest.raises(ValueError, match=r"behind the camera"):
        PinholeCamera().project(np.array([[0.0, 0.0, -1.0]]))
