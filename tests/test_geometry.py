"""Lie-group axioms for SO(3) and SE(3), against scipy as an independent reference."""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from ibvs_gym.geometry import se3, so3


def random_rotvecs(rng, n=200):
    """Rotation vectors with angles spread over [0, pi], plus the hard cases near 0 and pi."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [
            rng.uniform(0, np.pi, n - 40),
            10.0 ** rng.uniform(-12, -2, 20),  # near 0
            np.pi - 10.0 ** rng.uniform(-12, -2, 20),  # near pi
        ]
    )
    return axes * angles[:, None]


def random_twists(rng, n=200):
    w = random_rotvecs(rng, max(n, 40))[rng.permutation(max(n, 40))[:n]]
    return np.concatenate([rng.normal(size=(n, 3)), w], axis=1)


def hat6(xi):
    m = np.zeros((*xi.shape[:-1], 4, 4))
    m[..., :3, :3] = so3.skew(xi[..., 3:])
    m[..., :3, 3] = xi[..., :3]
    return m


def test_so3_exp_matches_scipy(rng):
    w = random_rotvecs(rng)
    np.testing.assert_allclose(so3.exp(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-14)


def test_so3_log_round_trip_near_zero_and_pi(rng):
    w = random_rotvecs(rng)
    R = so3.exp(w)
    w2 = so3.log(R)
    # the same rotation, and the same vector except at exactly pi where +-u are both valid
    np.testing.assert_allclose(so3.exp(w2), R, atol=1e-13)
    np.testing.assert_allclose(w2, w, atol=1e-7)  # near pi the axis is defined to ~sqrt(eps)
    small = np.linalg.norm(w, axis=1) < 1e-2
    np.testing.assert_allclose(w2[small], w[small], rtol=1e-12, atol=1e-20)


def test_so3_log_exactly_pi_and_zero():
    for axis in np.eye(3):
        R = so3.exp(np.pi * axis)
        w = so3.log(R)
        assert np.isclose(np.linalg.norm(w), np.pi)
        np.testing.assert_allclose(np.abs(w), np.pi * axis, atol=1e-12)
    np.testing.assert_array_equal(so3.log(np.eye(3)), np.zeros(3))


def test_so3_log_matches_scipy(rng):
    R = Rotation.random(500, random_state=1).as_matrix()
    np.testing.assert_allclose(so3.log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-10)


def test_skew_is_cross_product(rng):
    a, b = rng.normal(size=(2, 50, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", so3.skew(a), b), np.cross(a, b), atol=1e-15)


def test_se3_exp_matches_matrix_exponential(rng):
    xi = random_twists(rng)
    np.testing.assert_allclose(se3.exp(xi), np.array([expm(m) for m in hat6(xi)]), atol=1e-12)


def test_se3_log_round_trip(rng):
    xi = random_twists(rng)
    T = se3.exp(xi)
    np.testing.assert_allclose(se3.exp(se3.log(T)), T, atol=1e-11)
    not_pi = np.linalg.norm(xi[:, 3:], axis=1) < np.pi - 1e-3
    np.testing.assert_allclose(se3.log(T)[not_pi], xi[not_pi], atol=1e-10)


def test_se3_inverse(rng):
    T = se3.exp(random_twists(rng))
    np.testing.assert_allclose(T @ se3.inverse(T), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(se3.inverse(T), np.linalg.inv(T), atol=1e-11)


def test_se3_adjoint_identity(rng):
    """T exp(xi) T^-1 = exp(Ad_T xi)."""
    T = se3.exp(random_twists(rng, 50))
    xi = 0.3 * rng.normal(size=(50, 6))
    lhs = T @ se3.exp(xi) @ se3.inverse(T)
    rhs = se3.exp(np.einsum("nij,nj->ni", se3.adjoint(T), xi))
    np.testing.assert_allclose(lhs, rhs, atol=1e-11)
    np.testing.assert_allclose(so3.adjoint(T[:, :3, :3]), T[:, :3, :3])


def test_se3_hand_checked_convention():
    """A quarter turn about z after 1 m along x, body frame: ViSP's vpExponentialMap::direct."""
    T = se3.exp(np.array([0.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    # translation 1 m/s along x while turning 90 deg about z for 1 s: an arc ending at (2/pi, 2/pi)
    T = se3.exp(np.array([1.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(T[:3, 3], [2 / np.pi, 2 / np.pi, 0.0], atol=1e-15)
    # ViSP's vpHomogeneousMatrix(tx, ty, tz, tux, tuy, tuz)
    T = se3.from_translation_thetau([1, 2, 3], [0, 0, np.pi / 2])
    np.testing.assert_allclose(T @ [1, 0, 0, 1], [1, 3, 3, 1], atol=1e-15)


@pytest.mark.parametrize("lead", [(), (7,), (2, 3)])
def test_batched_equals_single(rng, lead):
    xi = random_twists(rng, int(np.prod(lead)) or 1).reshape((*lead, 6))
    T = se3.exp(xi)
    assert T.shape == (*lead, 4, 4)
    flat = xi.reshape(-1, 6)
    np.testing.assert_array_equal(T.reshape(-1, 4, 4), np.array([se3.exp(x) for x in flat]))
    np.testing.assert_array_equal(se3.log(T).reshape(-1, 6), np.array([se3.log(t) for t in T.reshape(-1, 4, 4)]))
    assert so3.exp(xi[..., 3:]).shape == (*lead, 3, 3)
    assert se3.adjoint(T).shape == (*lead, 6, 6)


@pytest.mark.parametrize(
    ("fn", "arg", "name"),
    [
        (so3.exp, np.zeros(4), "w"),
        (so3.exp, np.array([np.nan, 0, 0]), "w"),
        (so3.log, np.eye(4), "R"),
        (se3.exp, np.zeros(3), "xi"),
        (se3.log, np.full((4, 4), np.inf), "T"),
    ],
)
def test_bad_input_names_the_parameter(fn, arg, name):
    with pytest.raises(ValueError, match=rf"^{name} "):
        fn(arg)


@pytest.mark.parametrize(
    ("xi", "match"),
    [
        ([0, np.nan, 0, 0, 0, 0], r"^xi must be finite$"),
        ([0, 0, 0, 0, np.inf, 0], r"^xi must be finite$"),
        ([0, 0, -2e12, 0, 0, 0], r"^xi: translations must be within"),
        ([0, 0, 0, 0, 0, 2e8], r"^xi: rotation angles must be at most"),
        (np.zeros((3, 5)), r"^xi must have shape \(\.\.\., 6\)"),
        (np.float64(1.0), r"^xi must have shape \(\.\.\., 6\)"),
    ],
)
def test_exp_refuses_bad_twists_by_name(xi, match):
    """The checks fused into exp's kernel: the first bad value of any row is named (the last row here)."""
    xi = np.asarray(xi, dtype=float)
    batch = np.concatenate([np.zeros((2, xi.shape[-1])), xi.reshape(-1, xi.shape[-1])]) if xi.ndim else xi
    with pytest.raises(ValueError, match=match):
        se3.exp(batch)


def test_exp_takes_any_leading_shape_and_non_contiguous_twists(rng):
    xi = rng.normal(size=(3, 2, 12))[..., ::2]  # (3, 2, 6), not contiguous
    out = se3.exp(xi)
    assert out.shape == (3, 2, 4, 4)
    np.testing.assert_allclose(out[2, 1], expm(hat6(xi[2, 1])), atol=1e-12)
    assert se3.exp(xi[0, 0].tolist()).shape == (4, 4)
