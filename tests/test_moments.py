"""Image moments against independent facts: scipy quadrature of x^p y^q over the polygon, and finite
differences of the projected polygon's moments after a camera motion integrated by scipy's expm."""

import numpy as np
import pytest
from expm_reference import hat
from scipy.integrate import dblquad
from scipy.linalg import expm

from ibvs_gym.features.moments import (
    feature_interaction_matrix,
    inverse_depth_plane,
    moment_interaction_matrix,
    normalized_features,
    polygon_moments,
)

#: ViSP's moment-polygon example's target: a 0.4 x 0.2 m rectangle
RECTANGLE = np.array([[-0.2, -0.1, 0.0], [0.2, -0.1, 0.0], [0.2, 0.1, 0.0], [-0.2, 0.1, 0.0]])


def pose(rng):
    axis = rng.normal(size=3)
    T = expm(hat(np.r_[0, 0, 0, np.radians(rng.uniform(0, 35)) * axis / np.linalg.norm(axis)]))
    T[:3, :3] = T[:3, :3] @ expm(hat(np.r_[0, 0, 0, 0, 0, rng.uniform(-np.pi, np.pi)]))[:3, :3]
    T[:3, 3] = [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.6, 1.5)]
    return T


def projected(T_c_o):
    P = RECTANGLE @ T_c_o[:3, :3].T + T_c_o[:3, 3]
    return P[:, :2] / P[:, 2:]


def plane(T_c_o):
    n = T_c_o[:3, 2]
    return np.r_[n, -n @ T_c_o[:3, 3]]


def moved(T_c_o, xi):
    """The target's pose after the camera moves by the twist xi (its own frame) for unit time."""
    return np.linalg.inv(expm(hat(xi))) @ T_c_o


def fd_column(features, T_c_o, k, h=1e-6):
    """Central difference of features(moments up to order 3 of the projected rectangle) in the camera
    twist's component k."""
    xi = np.zeros(6)
    xi[k] = h
    plus = features(polygon_moments(projected(moved(T_c_o, xi)), 3))
    minus = features(polygon_moments(projected(moved(T_c_o, -xi)), 3))
    return (plus - minus) / (2 * h)


def test_polygon_moments_are_the_integrals_over_the_region(rng):
    """Each m_pq (p + q <= 3) against scipy's dblquad over the convex quadrilateral (split along a
    diagonal into two triangles), for either vertex order."""
    for _ in range(3):
        xy = projected(pose(rng))
        M = polygon_moments(xy, 3)
        np.testing.assert_allclose(polygon_moments(xy[::-1], 3), M, rtol=1e-12, atol=1e-15)
        for p in range(4):
            for q in range(4 - p):
                total = 0.0
                for a, b, c in ((xy[0], xy[1], xy[2]), (xy[0], xy[2], xy[3])):
                    # x = a + s (b - a) + t (c - a), 0 <= t <= 1 - s; |det| the area element
                    det = abs((b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]))

                    def f(t, s, a=a, b=b, c=c, p=p, q=q):
                        x, y = a + s * (b - a) + t * (c - a)
                        return x**p * y**q

                    total += det * dblquad(f, 0, 1, 0, lambda s: 1 - s, epsabs=1e-14, epsrel=1e-12)[0]
                assert M[p, q] == pytest.approx(total, rel=1e-9, abs=1e-14), (p, q)


def test_moment_interaction_matrix_is_the_finite_difference_of_the_moments(rng):
    worst = 0.0
    for _ in range(30):
        T = pose(rng)
        M = polygon_moments(projected(T), 4)
        L = moment_interaction_matrix(M, inverse_depth_plane(plane(T)))
        for k in range(6):
            fd = fd_column(lambda m: m, T, k)
            for p in range(4):
                for q in range(4 - p):
                    worst = max(worst, abs(L[p, q, k] - fd[p, q]) / np.abs(L[p, q]).max())
    assert worst < 1e-5, worst


def test_normalized_features_matrix_is_the_finite_difference_and_decouples_at_the_parallel_pose(rng):
    """(x_n, y_n, a_n, alpha)'s matrix against finite differences (relative 1e-5); at the desired pose
    parallel to the target (Z* = 1 m, ViSP's example) the translational block of (x_n, y_n, a_n) is -I."""
    T_star = np.eye(4)
    T_star[2, 3] = 1.0
    M_star = polygon_moments(projected(T_star), 4)
    a_star = M_star[0, 0]
    L_star = feature_interaction_matrix(M_star, inverse_depth_plane(plane(T_star)), a_star, 1.0)
    np.testing.assert_allclose(L_star[:3, :3], -np.eye(3), atol=1e-12)
    np.testing.assert_allclose(normalized_features(M_star, a_star, 1.0), [0.0, 0.0, 1.0, 0.0], atol=1e-12)
    worst = 0.0
    for _ in range(30):
        T = pose(rng)
        M = polygon_moments(projected(T), 4)
        L = feature_interaction_matrix(M, inverse_depth_plane(plane(T)), a_star, 1.0)
        for k in range(6):
            fd = fd_column(lambda m: normalized_features(m, a_star, 1.0), T, k)
            worst = max(worst, np.abs(L[:, k] - fd).max() / np.abs(L).max())
    assert worst < 1e-5, worst


def test_degenerate_regions_raise_clearly():
    edge_on = np.array([[0.0, 0.0], [0.1, 0.1], [0.2, 0.2], [0.3, 0.3]])
    with pytest.raises(ValueError, match="zero area"):
        polygon_moments(edge_on, 2)
    square = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
    with pytest.raises(ValueError, match="alpha is undefined"):
        feature_interaction_matrix(polygon_moments(square, 4), np.array([0.0, 0.0, 1.0]), 0.04, 1.0)
    with pytest.raises(ValueError, match="passes through the optical centre"):
        inverse_depth_plane(np.array([0.0, 1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="order must be"):
        polygon_moments(square, 11)


def test_six_features_matrix_is_the_finite_difference_and_their_servo_converges():
    """(x_n, y_n, a_n, s_x, s_y, alpha)'s matrix against finite differences (1e-5 relative) over 30
    poses; and ViSP's moment-polygon case (start (-0.1, -0.1, 1.5 m, theta u (-20, -20, -30) deg), goal
    Z = 1 m parallel, lambda = 0.4, L current, dt = 0.04 s) converges to the desired pose."""
    from ibvs_gym.controllers.law import servo_law
    from ibvs_gym.features.moments import moment_features, moment_features_interaction_matrix

    rng = np.random.default_rng(8)
    T_star = np.eye(4)
    T_star[2, 3] = 1.0
    M_star = polygon_moments(projected(T_star), 5)
    a_star = M_star[0, 0]
    s_star = moment_features(M_star, a_star, 1.0)
    np.testing.assert_allclose(s_star, [0, 0, 1, 0, 0, 0], atol=1e-12)
    worst = 0.0
    for _ in range(30):
        T = pose(rng)
        M = polygon_moments(projected(T), 5)
        L = moment_features_interaction_matrix(M, inverse_depth_plane(plane(T)), a_star, 1.0)
        for k in range(6):
            fd = fd_column(lambda m: moment_features(m, a_star, 1.0), T, k)
            worst = max(worst, (np.abs(L[:, k] - fd) / np.abs(L).max(axis=1)).max())
    assert worst < 1e-5, worst
    T = visp_pose([-0.1, -0.1, 1.5], np.radians([-20, -20, -30]))
    for _ in range(1500):
        M = polygon_moments(projected(T), 5)
        e = moment_features(M, a_star, 1.0) - s_star
        if e @ e < 1e-12:
            break
        L = moment_features_interaction_matrix(M, inverse_depth_plane(plane(T)), a_star, 1.0)
        T = moved(T, servo_law(e, L, interaction="current", gain=0.4) * 0.04)
    assert np.abs(T - T_star).max() < 1e-4, T


def visp_pose(t, thetau):
    """vpHomogeneousMatrix(tx, ty, tz, tux, tuy, tuz): the translation and the theta-u rotation."""
    T = expm(hat(np.r_[0, 0, 0, thetau]))
    T[:3, 3] = t
    return T


def test_sx_sy_are_invariant_to_image_translation_and_scale_and_turn_against_its_rotation(rng):
    """(s_x, s_y) of an asymmetric polygon: unchanged by a translation and a scaling of the image, and turned
    by -theta by a rotation of it by theta (the norm kept). A normalisation by the area instead of its square
    root, or a wrong power of mu20 + mu02, breaks the scale invariance."""
    from ibvs_gym.features.moments import symmetric_invariants

    P = np.array([[0.0, 0.0], [0.3, 0.05], [0.35, 0.2], [0.1, 0.32], [-0.05, 0.15]])
    ref = symmetric_invariants(polygon_moments(P, 3))
    assert np.linalg.norm(ref) > 0.1  # asymmetric: far from vanishing
    for _ in range(10):
        theta, scale, shift = rng.uniform(-np.pi, np.pi), rng.uniform(0.2, 5.0), rng.uniform(-0.5, 0.5, 2)
        R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        np.testing.assert_allclose(symmetric_invariants(polygon_moments(P * scale + shift, 3)), ref, atol=1e-10)
        turned = symmetric_invariants(polygon_moments(P @ R.T * scale + shift, 3))
        np.testing.assert_allclose(turned, R.T @ ref, atol=1e-10)


def test_moment_error_wraps_alpha_as_an_axis_angle_and_leaves_the_rest():
    """alpha is defined modulo pi: s and s* a half turn apart have no alpha error, pi - 0.1 apart an error of
    -0.1 (the short way), and the other five features' errors are plain differences."""
    from ibvs_gym.features.moments import moment_error

    s_star = np.array([[0.1, -0.2, 1.0, 0.3, 0.4, 1.4]] * 3)
    s = s_star + np.array([[0.01, 0.02, -0.03, 0.04, 0.05, np.pi], [0, 0, 0, 0, 0, np.pi - 0.1], [0, 0, 0, 0, 0, 0.2]])
    e = moment_error(s, s_star)
    np.testing.assert_allclose(e[:, 5], [0.0, -0.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(e[0, :5], [0.01, 0.02, -0.03, 0.04, 0.05], atol=1e-12)
    assert (np.abs(moment_error(s_star + np.linspace(-7, 7, 3)[:, None], s_star)[:, 5]) <= np.pi / 2).all()
