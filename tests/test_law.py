"""The feature-agnostic law: lstsq against numpy, servo_law against the fused point kernel and numpy."""

import numpy as np
import pytest

from ibvs_gym.controllers import IBVS, AdaptiveGain, lstsq, servo_law
from ibvs_gym.features import point_interaction_matrix, stack_features

INTERACTIONS = ["current", "desired", "mean", "mpj"]


def _views(rng, b, n=4):
    return (
        rng.uniform(-0.4, 0.4, (b, n, 2)),
        rng.uniform(0.4, 2.0, (b, n)),
        rng.uniform(-0.3, 0.3, (b, n, 2)),
        rng.uniform(0.5, 1.0, (b, n)),
    )


def test_lstsq_equals_numpy_on_full_rank_and_rank_deficient_matrices(rng):
    L = rng.normal(size=(50, 10, 6))
    L[::5, :, 5] = L[::5, :, 4]  # every fifth matrix has rank 5: the SVD path
    e = rng.normal(size=(50, 10))
    x = lstsq(L, e)
    for i in range(50):
        np.testing.assert_allclose(x[i], np.linalg.pinv(L[i], rcond=1e-6) @ e[i], rtol=1e-8, atol=1e-10)
    np.testing.assert_array_equal(lstsq(L[3], e[3]), x[3])  # single == batched row


def test_damped_lstsq_is_the_regularized_normal_equations(rng):
    L, e, mu = rng.normal(size=(8, 6)), rng.normal(size=8), 0.3
    expected = np.linalg.solve(L.T @ L + mu**2 * np.eye(6), L.T @ e)
    np.testing.assert_allclose(lstsq(L, e, damping=mu), expected, rtol=1e-10)


def test_lstsq_works_for_any_number_of_columns(rng):
    """A feature type may control fewer than 6 dof (e.g. the partitioned law's 4 columns)."""
    L, e = rng.normal(size=(8, 4)), rng.normal(size=8)
    np.testing.assert_allclose(lstsq(L, e), np.linalg.lstsq(L, e, rcond=None)[0], rtol=1e-10)


@pytest.mark.parametrize("interaction", INTERACTIONS)
@pytest.mark.parametrize(
    "options",
    [
        {"gain": 0.5},
        {"gain": AdaptiveGain(4, 0.4, 30)},
        {"gain": 1.0, "damping": 0.05},
        {"gain": 2.0, "max_linear": 0.1, "max_angular": 0.2},
    ],
)
def test_generic_law_equals_the_fused_point_kernel(rng, interaction, options):
    xy, Z, xys, Zs = _views(rng, 128)
    e = stack_features(xy) - stack_features(xys)
    L, Ls = point_interaction_matrix(xy, Z), point_interaction_matrix(xys, Zs)
    generic = servo_law(e, L, Ls, interaction=interaction, **options)
    fused = IBVS(interaction, **options).control(xy, Z, xys, Zs)
    np.testing.assert_array_equal(generic, fused)  # the same operations in the same order


@pytest.mark.parametrize("interaction", INTERACTIONS)
def test_generic_law_matches_numpy(rng, interaction):
    xy, Z, xys, Zs = _views(rng, 1)
    e = stack_features(xy[0]) - stack_features(xys[0])
    L, Ls = point_interaction_matrix(xy[0], Z[0]), point_interaction_matrix(xys[0], Zs[0])
    p = lambda m: np.linalg.pinv(m, rcond=1e-6)  # noqa: E731
    e1 = {"current": p(L) @ e, "desired": p(Ls) @ e, "mean": p(0.5 * (L + Ls)) @ e, "mpj": 0.5 * (p(L) + p(Ls)) @ e}[
        interaction
    ]
    np.testing.assert_allclose(servo_law(e, L, Ls, interaction=interaction, gain=0.7), -0.7 * e1, rtol=1e-9)


def test_generic_law_rejects_bad_input(rng):
    L = rng.normal(size=(8, 6))
    with pytest.raises(ValueError, match=r"^L_star is required"):
        servo_law(np.zeros(8), L, None, interaction="mean")
    with pytest.raises(ValueError, match=r"^L is required"):
        servo_law(np.zeros(8), None, L, interaction="current")
    with pytest.raises(ValueError, match=r"^L must have shape"):
        servo_law(np.zeros(6), L)
    with pytest.raises(ValueError, match=r"^e must be finite"):
        servo_law(np.full(8, np.nan), L)
    with pytest.raises(ValueError, match=r"^interaction "):
        servo_law(np.zeros(8), L, interaction="median")
    with pytest.raises(ValueError, match=r"^gain "):
        servo_law(np.zeros(8), L, gain=-1.0)
    with pytest.raises(ValueError, match=r"^e must have shape"):
        lstsq(L, np.zeros(7))
    servo_law(np.zeros(8), None, L, interaction="desired")  # desired needs no current matrix
