"""IBVS: parity with ViSP 3.5.0, closed forms, the pseudo-inverse, gains, batching and bad input."""

import numpy as np
import pytest

from ibvs_gym.controllers import IBVS, AdaptiveGain, saturate_twist
from ibvs_gym.controllers.kernels import lstsq_one
from ibvs_gym.features import point_interaction_matrix, stack_features
from ibvs_gym.geometry import se3
from ibvs_gym.sim import desired_features, run_servo, square_target

# ViSP's tutorial-ibvs-4pts: target (+-0.1, +-0.1, 0), cdMo = (0, 0, 0.75), wMc = I, dt = 0.04 s,
# vpSimulatorCamera saturation 1 m/s and 90 deg/s, stop when ||s - s*||^2 < 1e-4.
TARGET = square_target(0.2)
T_CD_O = se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0])
T_C_O = se3.from_translation_thetau([0.15, -0.1, 1.0], np.radians([10.0, -10.0, 50.0]))
T_C_O_2 = se3.from_translation_thetau([0.3, 0.3, 1.2], [0.349066, 0.349066, 1.5708])

VISP_CASES = [
    ("current", 0.5, T_C_O, 191),
    ("desired", 0.5, T_C_O, 211),
    ("mean", 0.5, T_C_O, 203),
    ("current", AdaptiveGain(4.0, 0.4, 30.0), T_C_O, 91),
    ("current", 0.2, T_C_O_2, 553),
]


@pytest.mark.parametrize(("interaction", "gain", "T_c_o", "iterations"), VISP_CASES)
def test_visp_tutorial_iteration_counts(interaction, gain, T_c_o, iterations):
    result = run_servo(IBVS(interaction, gain), TARGET, T_c_o, T_CD_O, dt=0.04, tol=1e-4)
    assert result.converged, result.reason
    assert result.iterations == iterations
    assert result.final_error < 1e-4
    assert result.errors[-2] >= 1e-4  # it stopped at the first iteration below the tolerance


def _rotation_case(theta_deg, interaction, Z_star=0.75):
    T_c_o = se3.from_translation_thetau([0, 0, Z_star], [0, 0, np.radians(theta_deg)])
    T_cd_o = se3.from_translation_thetau([0, 0, Z_star], [0, 0, 0])
    return run_servo(
        IBVS(interaction, 1.0),
        TARGET,
        T_c_o,
        T_cd_o,
        dt=1e-3,
        max_linear=None,
        max_angular=None,
        max_iterations=20000,
    )


@pytest.mark.parametrize("theta", [30.0, 90.0, 150.0])
def test_current_law_retreats_to_closed_form(theta):
    """Pure rotation about the optical axis: the image points move on straight chords, whose
    midpoint at radius r cos(theta/2) is reached when the camera is at Z*/cos(theta/2)."""
    result = _rotation_case(theta, "current")
    assert result.converged
    np.testing.assert_allclose(result.max_depth, 0.75 / np.cos(np.radians(theta) / 2), rtol=2e-3)
    assert result.min_depth == pytest.approx(0.75, abs=1e-9)


@pytest.mark.parametrize("theta", [30.0, 90.0])
def test_desired_law_moves_forward(theta):
    result = _rotation_case(theta, "desired")
    assert result.converged
    assert result.max_depth == pytest.approx(0.75, abs=1e-9)  # never retreats
    assert result.min_depth < 0.75 - 0.02


def test_desired_law_goes_through_the_target_near_180():
    result = _rotation_case(170.0, "desired")
    assert result.reason == "behind_camera"


@pytest.mark.parametrize("theta", [30.0, 90.0, 170.0, 179.0])
@pytest.mark.parametrize("interaction", ["mean", "mpj"])
def test_mean_laws_rotate_without_translating(theta, interaction):
    result = _rotation_case(theta, interaction)
    assert result.converged
    assert np.abs(result.twists[:, :3]).max() < 1e-6
    assert result.path_length < 1e-6
    assert result.max_depth == pytest.approx(0.75, abs=1e-9)


def _random_views(rng, b, n=4):
    xy = rng.uniform(-0.4, 0.4, (b, n, 2))
    return xy, rng.uniform(0.4, 2.0, (b, n)), rng.uniform(-0.3, 0.3, (b, n, 2)), rng.uniform(0.5, 1.0, (b, n))


@pytest.mark.parametrize("interaction", ["current", "desired", "mean", "mpj"])
@pytest.mark.parametrize(
    "options",
    [{}, {"gain": AdaptiveGain(4, 0.4, 30)}, {"damping": 0.05}, {"max_linear": 0.1, "max_angular": 0.2}],
)
def test_batched_equals_single(rng, interaction, options):
    xy, Z, xys, Zs = _random_views(rng, 64)
    ctrl = IBVS(interaction, **options)
    batched = ctrl.control(xy, Z, xys, Zs)
    single = np.array([ctrl.control(xy[i], Z[i], xys[i], Zs[i]) for i in range(64)])
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-9)


def _reference_twist(interaction, xy, Z, xys, Zs, gain=0.5):
    """The law written out with numpy's pinv (rcond 1e-6, relative: ViSP's threshold)."""
    e = stack_features(xy) - stack_features(xys)
    L, Ls = point_interaction_matrix(xy, Z), point_interaction_matrix(xys, Zs)
    pinv = lambda m: np.linalg.pinv(m, rcond=1e-6)  # noqa: E731
    e1 = {
        "current": pinv(L) @ e,
        "desired": pinv(Ls) @ e,
        "mean": pinv(0.5 * (L + Ls)) @ e,
        "mpj": 0.5 * (pinv(L) + pinv(Ls)) @ e,
    }[interaction]
    return -gain * e1


@pytest.mark.parametrize("interaction", ["current", "desired", "mean", "mpj"])
def test_law_matches_numpy_pseudo_inverse(rng, interaction):
    xy, Z, xys, Zs = _random_views(rng, 200)
    ctrl = IBVS(interaction, 0.5)
    for i in range(200):
        expected = _reference_twist(interaction, xy[i], Z[i], xys[i], Zs[i])
        np.testing.assert_allclose(ctrl.control(xy[i], Z[i], xys[i], Zs[i]), expected, rtol=1e-8, atol=1e-12)


def test_rank_deficient_matrix_takes_the_svd_path(rng):
    """Two points give a 4x6 L (rank 4), and collinear duplicated points a rank-deficient 8x6 one:
    both fall back to the SVD with the relative threshold and equal numpy's pinv."""
    for xy, Z in [
        (rng.uniform(-0.3, 0.3, (2, 2)), rng.uniform(0.5, 1.5, 2)),
        (np.repeat(rng.uniform(-0.3, 0.3, (2, 2)), 2, axis=0), np.repeat(rng.uniform(0.5, 1.5, 2), 2)),
    ]:
        L = point_interaction_matrix(xy, Z)
        e = rng.normal(size=L.shape[0])
        out = np.empty(6)
        assert lstsq_one(L, e, 0.0, 1e-6, out)  # True: the SVD fallback ran
        np.testing.assert_allclose(out, np.linalg.pinv(L, rcond=1e-6) @ e, rtol=1e-9, atol=1e-12)


def test_well_conditioned_matrix_takes_the_cholesky_path(rng):
    xy, Z, _, _ = _random_views(rng, 1)
    L = point_interaction_matrix(xy[0], Z[0])
    e = rng.normal(size=8)
    out = np.empty(6)
    assert not lstsq_one(L, e, 0.0, 1e-6, out)
    np.testing.assert_allclose(out, np.linalg.lstsq(L, e, rcond=None)[0], rtol=1e-9, atol=1e-13)


def test_threshold_drops_small_singular_values(rng):
    """A matrix with singular values (1, ..., 1, 1e-8): rcond 1e-6 drops the last one."""
    U, _ = np.linalg.qr(rng.normal(size=(8, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    s = np.array([1, 1, 1, 1, 1, 1e-8])
    L = U @ np.diag(s) @ V.T
    e = rng.normal(size=8)
    out = np.empty(6)
    assert lstsq_one(L, e, 0.0, 1e-6, out)
    expected = V[:, :5] @ (U[:, :5].T @ e)
    np.testing.assert_allclose(out, expected, atol=1e-9)


def test_damped_least_squares(rng):
    xy, Z, xys, Zs = _random_views(rng, 1)
    mu = 0.1
    L = point_interaction_matrix(xy[0], Z[0])
    e = stack_features(xy[0]) - stack_features(xys[0])
    expected = -0.5 * np.linalg.solve(L.T @ L + mu**2 * np.eye(6), L.T @ e)
    np.testing.assert_allclose(
        IBVS("current", 0.5, damping=mu).control(xy[0], Z[0], xys[0], Zs[0]), expected, rtol=1e-10
    )
    # damping keeps the twist bounded where L loses rank (all points at the same place)
    xy1 = np.repeat(xy[0][:1], 4, axis=0)
    twist = IBVS("current", 0.5, damping=mu).control(xy1, Z[0], xys[0], Zs[0])
    assert np.isfinite(twist).all()


def test_adaptive_gain_closed_form():
    g = AdaptiveGain(4.0, 0.4, 30.0)
    assert g(0.0) == pytest.approx(4.0)
    assert g(1e6) == pytest.approx(0.4)
    h = 1e-7
    assert (g(h) - g(0.0)) / h == pytest.approx(-30.0, rel=1e-5)
    x = 0.2
    assert g(x) == pytest.approx(3.6 * np.exp(-30 * x / 3.6) + 0.4, rel=1e-15)


def test_adaptive_gain_is_evaluated_on_the_inf_norm(rng):
    xy, Z, xys, Zs = _random_views(rng, 1)
    g = AdaptiveGain(4.0, 0.4, 30.0)
    e1 = -_reference_twist("current", xy[0], Z[0], xys[0], Zs[0], gain=1.0)
    expected = -g(np.abs(e1).max()) * e1
    np.testing.assert_allclose(IBVS("current", g).control(xy[0], Z[0], xys[0], Zs[0]), expected, rtol=1e-9)


def test_continuous_start(rng):
    """Mansard & Chaumette 2007: zero twist at t = 0, the plain law once exp(-mu t) has decayed."""
    xy, Z, xys, Zs = _random_views(rng, 3)
    smooth = IBVS("current", 0.5, continuous_start=4.0)
    np.testing.assert_allclose(smooth.control(xy, Z, xys, Zs, t=0.0), 0.0, atol=1e-15)
    # later calls keep e1(0) from the first one
    plain = IBVS("current", 0.5).control(xy, Z, xys, Zs)
    np.testing.assert_allclose(smooth.control(xy, Z, xys, Zs, t=20.0), plain, rtol=1e-12)
    xy2 = xy + 0.01
    e1_now = -IBVS("current", 1.0).control(xy2, Z, xys, Zs)
    e1_0 = -IBVS("current", 1.0).control(xy, Z, xys, Zs)
    t = 0.3
    np.testing.assert_allclose(
        smooth.control(xy2, Z, xys, Zs, t=t), -0.5 * e1_now + 0.5 * e1_0 * np.exp(-4.0 * t), rtol=1e-12
    )
    smooth.reset(np.array([True, False, False]))  # row 0 starts again
    out = smooth.control(xy2, Z, xys, Zs, t=0.0)
    np.testing.assert_allclose(out[0], 0.0, atol=1e-15)
    with pytest.raises(ValueError, match=r"^t "):
        smooth.control(xy, Z, xys, Zs)


def test_saturation_keeps_direction(rng):
    twist = rng.normal(size=(100, 6)) * 3
    sat = saturate_twist(twist, 1.0, 0.5)
    assert (np.abs(sat[:, :3]) <= 1.0 + 1e-15).all() and (np.abs(sat[:, 3:]) <= 0.5 + 1e-15).all()
    scale = sat / twist
    np.testing.assert_allclose(scale, scale[:, :1] * np.ones((1, 6)), rtol=1e-12)
    small = np.full(6, 0.1)
    np.testing.assert_array_equal(saturate_twist(small, 1.0, 0.5), small)


def test_desired_law_needs_no_current_depth(rng):
    xy, Z, xys, Zs = _random_views(rng, 1)
    ctrl = IBVS("desired", 0.5)
    np.testing.assert_array_equal(ctrl.control(xy[0], None, xys[0], Zs[0]), ctrl.control(xy[0], Z[0], xys[0], Zs[0]))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"interaction": "bogus"}, r"^interaction "),
        ({"gain": -0.5}, r"^gain "),
        ({"gain": 0.0}, r"^gain "),
        ({"gain": float("nan")}, r"^gain "),
        ({"rcond": -1.0}, r"^rcond "),
        ({"damping": -0.1}, r"^damping "),
        ({"continuous_start": 0.0}, r"^continuous_start "),
        ({"max_linear": -1.0}, r"^max_linear "),
    ],
)
def test_constructor_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        IBVS(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gain_at_zero": -1.0}, r"^gain_at_zero "),
        ({"gain_at_inf": 0.0}, r"^gain_at_inf "),
        ({"gain_at_inf": 5.0}, r"^gain_at_inf "),
    ],
)
def test_adaptive_gain_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AdaptiveGain(**{"gain_at_zero": 4.0, "gain_at_inf": 0.4, "slope_at_zero": 30.0, **kwargs})


def test_control_rejects_bad_input():
    xys, Zs = desired_features(TARGET, T_CD_O)
    xy = xys + 0.01
    ctrl = IBVS("current", 0.5)
    with pytest.raises(ValueError, match=r"behind the camera"):
        ctrl.control(xy, np.array([1.0, 1.0, -1.0, 1.0]), xys, Zs)
    with pytest.raises(ValueError, match=r"too close"):
        ctrl.control(xy, np.array([1.0, 1.0, 1e-9, 1.0]), xys, Zs)
    with pytest.raises(ValueError, match=r"^xy must be finite"):
        ctrl.control(np.full((4, 2), np.nan), Zs, xys, Zs)
    with pytest.raises(ValueError, match=r"^Z "):
        ctrl.control(xy, None, xys, Zs)
    with pytest.raises(ValueError, match=r"^Z_star "):
        IBVS("mean").control(xy, Zs, xys, None)
    with pytest.raises(ValueError, match=r"^xy_star "):
        ctrl.control(xy, Zs, xys[:3], Zs)


@pytest.mark.parametrize("interaction", ["current", "desired", "mean", "mpj"])
def test_desired_arrays_passed_again_are_read_afresh(rng, interaction):
    """The checked desired arrays are reused when the same arrays come again (speed): a change made in
    place, a new array, a list or a new batch size each give the twist of a fresh controller."""
    xys, zs = desired_features(TARGET, T_CD_O)
    xys, zs = xys.copy(), zs.copy()
    xy = xys + rng.normal(0, 0.02, xys.shape)
    z = zs + 0.1
    ctrl = IBVS(interaction, 0.5)

    def fresh(star, zstar):
        return IBVS(interaction, 0.5).control(xy, z, np.array(star, dtype=float), np.array(zstar, dtype=float))

    np.testing.assert_array_equal(ctrl.control(xy, z, xys, zs), fresh(xys, zs))
    xys[0, 0] += 0.05  # in place: the reused view sees it
    zs[1] = 0.9
    np.testing.assert_array_equal(ctrl.control(xy, z, xys, zs), fresh(xys, zs))
    as_list = (xys + 0.01).tolist()  # a list is copied, so it is never reused
    np.testing.assert_array_equal(ctrl.control(xy, z, as_list, zs), fresh(as_list, zs))
    as_list[2][1] -= 0.03
    np.testing.assert_array_equal(ctrl.control(xy, z, as_list, zs), fresh(as_list, zs))
    batch = ctrl.control(np.stack([xy, xy]), np.stack([z, z]), xys, zs)  # a new batch size
    np.testing.assert_array_equal(batch, np.stack([fresh(xys, zs)] * 2))
    xys[3, 1] = np.nan  # a bad value put in place is still caught: the kernel checks the values
    with pytest.raises(ValueError, match=r"^xy_star must be finite"):
        ctrl.control(xy, z, xys, zs)


def test_control_does_not_write_to_its_inputs_or_hand_out_its_scratch(rng):
    """The inputs are read where they lie (no copy): they stay as they were; the twist and the error
    returned are fresh arrays, not views of buffers that the next call overwrites."""
    xys, zs = desired_features(TARGET, T_CD_O)
    xy, z = xys + 0.03, zs + 0.2
    saved = [a.copy() for a in (xy, z, xys, zs)]
    ctrl = IBVS("current", AdaptiveGain(4.0, 0.4, 30.0))
    first = ctrl.control(xy, z, xys, zs)
    first_error = ctrl.error
    kept, kept_error = first.copy(), first_error.copy()
    ctrl.control(xy + 0.05, z, xys, zs)
    for a, b in zip((xy, z, xys, zs), saved, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(first, kept)
    np.testing.assert_array_equal(first_error, kept_error)
