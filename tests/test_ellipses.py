"""Ellipse features of circles against independent facts: the moments of a dense polygon inscribed in
the projected circle, and finite differences of the circle's image after a camera motion (scipy expm)."""

import numpy as np
import pytest
from expm_reference import hat
from scipy.linalg import expm

from ibvs_gym.features.ellipses import circle_ellipse, ellipse_interaction_matrix, ellipse_moments
from ibvs_gym.features.moments import inverse_depth_plane, polygon_moments

R = 0.05  # the circle's radius, m


def pose(rng):
    axis = rng.normal(size=3)
    T = expm(hat(np.r_[0, 0, 0, np.radians(rng.uniform(0, 45)) * axis / np.linalg.norm(axis)]))
    T[:3, 3] = [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.5, 1.5)]
    return T


def projected_circle(T, k=20000):
    """k points of the circle's image, by projecting the 3-D circle point by point."""
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    P = np.c_[R * np.cos(t), R * np.sin(t), np.zeros(k)] @ T[:3, :3].T + T[:3, 3]
    return P[:, :2] / P[:, 2:]


def plane(T):
    n = T[:3, 2]
    return np.r_[n, -n @ T[:3, 3]]


def test_the_conic_projection_and_the_closed_form_moments_match_a_dense_polygon(rng):
    for _ in range(10):
        T = pose(rng)
        s = circle_ellipse(T, R)
        poly = polygon_moments(projected_circle(T), 3)
        np.testing.assert_allclose(ellipse_moments(s), poly, rtol=1e-6, atol=1e-12)


def test_interaction_matrix_is_the_finite_difference_of_the_projection(rng):
    h, worst = 1e-6, 0.0
    for _ in range(40):
        T = pose(rng)
        s = circle_ellipse(T, R)
        L = ellipse_interaction_matrix(s, inverse_depth_plane(plane(T)))
        for k in range(6):
            xi = np.zeros(6)
            xi[k] = h
            plus = circle_ellipse(np.linalg.inv(expm(hat(xi))) @ T, R)
            minus = circle_ellipse(np.linalg.inv(expm(hat(-xi))) @ T, R)
            worst = max(worst, (np.abs(L[:, k] - (plus - minus) / (2 * h)) / np.abs(L).max(axis=1)).max())
    assert worst < 1e-5, worst


def test_degenerate_circles_and_bad_features_raise():
    edge_on = np.eye(4)
    edge_on[:3, :3] = expm(hat(np.r_[0, 0, 0, np.pi / 2, 0, 0]))[:3, :3]
    edge_on[:3, 3] = [0, 0, 1.0]
    with pytest.raises(ValueError, match="edge-on"):
        circle_ellipse(edge_on, R)
    with pytest.raises(ValueError, match="positive definite"):
        ellipse_moments(np.array([0.0, 0.0, 0.01, 0.02, 0.01]))  # indefinite: det < 0
    for negative in ([0.0, 0.0, -0.01, 0.0, -0.01], [0.0, 0.0, -0.01, 0.002, -0.02]):  # det > 0, n20 < 0
        with pytest.raises(ValueError, match="positive definite"):
            ellipse_moments(np.array(negative))
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 5\)"):
        ellipse_moments(np.zeros(4))
