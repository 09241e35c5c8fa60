"""Line features (rho, theta) against an independent model: the segments' end points projected with
numpy after a camera motion integrated by scipy's matrix exponential, differentiated numerically."""

import numpy as np
import pytest
from expm_reference import hat
from scipy.linalg import expm

from ibvs_gym.features.lines import (
    align_lines,
    line_error,
    line_features,
    line_interaction_matrix,
    plane_in_camera,
    wrap_angle,
)

SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])


def random_pose(rng):
    """A target pose in the camera frame: 0.5 to 1.5 m ahead, tilted up to 40 deg, any roll."""
    axis = rng.normal(size=3)
    R = expm(hat(np.r_[0, 0, 0, np.radians(rng.uniform(0, 40)) * axis / np.linalg.norm(axis)]))[:3, :3]
    Rz = expm(hat(np.r_[0, 0, 0, 0, 0, rng.uniform(-np.pi, np.pi)]))[:3, :3]
    T = np.eye(4)
    T[:3, :3] = R @ Rz
    T[:3, 3] = [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.5, 1.5)]
    return T


def edges_seen(T_c_o):
    """(rho, theta) of the square's four edges seen from a camera with the target at T_c_o, by numpy."""
    P = SQUARE @ T_c_o[:3, :3].T + T_c_o[:3, 3]
    xy = P[:, :2] / P[:, 2:]
    out = []
    for i in range(4):
        a, b = xy[i], xy[(i + 1) % 4]
        d = (b - a) / np.linalg.norm(b - a)
        n = np.array([-d[1], d[0]])
        out.append([n @ a, np.arctan2(n[1], n[0])])
    return np.array(out)


def test_line_features_are_the_lines_through_the_points():
    s = line_features(np.array([[0.0, 0.2], [0.3, -1.0]]), np.array([[1.0, 0.2], [0.3, 1.0]]))
    np.testing.assert_allclose(s, [[0.2, np.pi / 2], [-0.3, np.pi]], atol=1e-15)  # y = 0.2; x = 0.3


def test_interaction_matrix_is_the_finite_difference_of_the_projection(rng):
    """Each column of L against (s(exp(+h e_k)) - s(exp(-h e_k))) / 2h: relative error < 1e-5 over 50
    random poses, the camera moving in its own frame (the target's pose becomes exp(h xi)^-1 T_c_o)."""
    h, worst = 1e-6, 0.0
    for _ in range(50):
        T = random_pose(rng)
        s = edges_seen(T)
        L = line_interaction_matrix(s, np.tile(plane_in_camera(T), (4, 1)))
        fd = np.empty((8, 6))
        for k in range(6):
            xi = np.zeros(6)
            xi[k] = h
            plus, minus = edges_seen(np.linalg.inv(expm(hat(xi))) @ T), edges_seen(np.linalg.inv(expm(hat(-xi))) @ T)
            diff = plus - minus
            diff[:, 1] = wrap_angle(diff[:, 1])
            fd[:, k] = diff.ravel() / (2 * h)
        worst = max(worst, np.abs(L - fd).max() / np.abs(fd).max())
    assert worst < 1e-5, worst


def test_error_handles_the_wrap_around_and_the_two_representations():
    s_star = np.array([[0.1, -np.pi + 0.01]])
    for s in ([[0.1, np.pi - 0.01]], [[-0.1, -0.01]]):  # the same line near theta = +-pi, and flipped
        np.testing.assert_allclose(line_error(np.array(s), s_star), [0.0, -0.02], atol=1e-12)
    np.testing.assert_allclose(align_lines(np.array([[-0.1, -0.01]]), s_star), [[0.1, np.pi - 0.01]], atol=1e-12)


def test_degenerate_lines_and_planes_raise_clearly():
    with pytest.raises(ValueError, match="segment projects to a point"):
        line_features(np.array([0.1, 0.2]), np.array([0.1, 0.2]))
    with pytest.raises(ValueError, match="plane passes through the optical centre"):
        line_interaction_matrix(np.array([[0.1, 0.3]]), np.array([[0.0, 1.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="planes must have shape"):
        line_interaction_matrix(np.array([[0.1, 0.3]]), np.array([0.0, 0.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="s must be finite"):
        line_interaction_matrix(np.array([[np.nan, 0.3]]), np.array([[0.0, 0.0, 1.0, -1.0]]))
