"""IBVS with a projected image-boundary potential: the projector's property, the gradient by finite
differences, and what it does near the border in the envs."""

import numpy as np
import pytest

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers import BoundaryIBVS
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.features import point_interaction_matrix
from ibvs_gym.geometry import se3
from ibvs_gym.policies import BoundaryIBVSPolicy, IBVSPolicy
from ibvs_gym.sim import desired_features, square_target

CAM = PinholeCamera(fx=800, fy=800, cx=320, cy=240, width=640, height=480)
TARGET = square_target(0.2)
XY_STAR, Z_STAR = desired_features(TARGET, se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0]))


def border_views(rng, n):
    """Views with some point within the 40 px margin (and in the image)."""
    out = []
    while len(out) < n:
        T = se3.from_translation_thetau([*rng.uniform(-0.4, 0.4, 2), rng.uniform(0.5, 1.2)],
                                        [*rng.uniform(-0.3, 0.3, 2), rng.uniform(-3, 3)])  # fmt: skip
        xy, z = desired_features(TARGET, T)
        uv = CAM.to_pixels(xy)
        margin = np.minimum.reduce([uv[:, 0], 640 - uv[:, 0], uv[:, 1], 480 - uv[:, 1]])
        if (z > 0.2).all() and margin.min() > 1 and margin.min() < 35:
            out.append((xy, z))
    return np.stack([v[0] for v in out]), np.stack([v[1] for v in out])


def potential(ctrl, xy):
    """V at features (N, 2), written from its definition (not from the gradient code)."""
    v = 0.0
    for axis in range(2):
        lo, hi = ctrl.bounds[axis]
        d0 = ctrl.d0[axis]
        for d in (xy[:, axis] - lo, hi - xy[:, axis]):
            v += float(np.sum(np.where(d < d0, 0.5 * ((d0 - d) / d0) ** 2, 0.0)))
    return v


def test_the_secondary_twist_leaves_the_error_norm_alone_and_lowers_the_potential():
    """e^T L v2 = 0 (Marey & Chaumette's projector of ||e||), and dV/dt = dV/ds L v2 <= 0."""
    xy, z = border_views(np.random.default_rng(0), 40)
    ctrl = BoundaryIBVS(CAM, 2.0, potential_gain=0.1)
    ctrl.control(xy, z, XY_STAR, Z_STAR)
    L = point_interaction_matrix(xy, z)
    e = (xy - XY_STAR).reshape(len(xy), -1)
    v2 = ctrl.secondary
    assert np.abs(v2).max(axis=1).min() > 0  # every view is within the margin: the potential acts
    np.testing.assert_allclose(np.einsum("bi,bij,bj->b", e, L, v2), 0.0, atol=1e-12)
    v_dot = np.einsum("bi,bij,bj->b", ctrl.potential_gradient(xy), L, v2)
    assert (v_dot <= 1e-15).all() and (v_dot < 0).mean() > 0.9


def test_potential_gradient_by_finite_differences():
    xy, _ = border_views(np.random.default_rng(1), 10)
    ctrl = BoundaryIBVS(CAM)
    h = 1e-7
    for view in xy:
        grad = ctrl.potential_gradient(view[None])[0]
        fd = np.zeros(view.size)
        for k in range(view.size):
            step = np.zeros(view.size)
            step[k] = h
            fd[k] = (potential(ctrl, view + step.reshape(-1, 2)) - potential(ctrl, view - step.reshape(-1, 2))) / (
                2 * h
            )
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6)


def test_far_from_the_border_it_is_plain_ibvs():
    from ibvs_gym.controllers import IBVS

    xy = XY_STAR + 0.01
    ctrl = BoundaryIBVS(CAM, 3.0, interaction="mean")
    np.testing.assert_array_equal(
        ctrl.control(xy, Z_STAR, XY_STAR, Z_STAR), IBVS("mean", 3.0).control(xy, Z_STAR, XY_STAR, Z_STAR)
    )


def _lost_and_solved(tier, make, n=200, seed=7):
    env = PointServoVectorEnv(n, tier=tier, autoreset_mode="Disabled")
    obs, _ = env.reset(seed=seed)
    policy, alive, lost, solved = make(env), np.ones(n, dtype=bool), 0, 0
    for _ in range(250):
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        done = (term | trunc) & alive
        lost += int(np.sum(info["failure_reason"][done] == "out_of_view"))
        solved += int(np.sum(info["is_success"][done]))
        alive &= ~done
        if not alive.any():
            break
    return lost, solved


@pytest.mark.parametrize(
    ("tier", "interaction", "gain"), [("fov_critical", "current", 25.0), ("border_roll_noisy", "mean", 12.0)]
)
def test_fewer_points_lost_and_no_less_success_than_plain_ibvs(tier, interaction, gain):
    """fov_critical (starts 5-40 px from the border): no point lost, as plain IBVS; border_roll_noisy
    with IBVS mean at its tuned gain, where plain IBVS loses points (measured 28 of 200, seed 7): the
    potential loses fewer (13) and solves at least as many (123 against 114). It does not reach zero
    there: the projection keeps the error norm's rate, so a point the main task drives out is only
    slowed down (the QP law, which constrains the step, loses none)."""
    plain = _lost_and_solved(tier, lambda e: IBVSPolicy.from_env(e, interaction, gain))
    ours = _lost_and_solved(tier, lambda e: BoundaryIBVSPolicy.from_env(e, gain, interaction, potential_gain=0.1))
    assert ours[1] >= plain[1], (plain, ours)
    assert ours[0] == 0 if plain[0] == 0 else ours[0] < 0.75 * plain[0], (plain, ours)


def test_bad_input_names_the_parameter():
    with pytest.raises(TypeError, match=r"^camera "):
        BoundaryIBVS(None)
    with pytest.raises(ValueError, match=r"^margin_px "):
        BoundaryIBVS(CAM, margin_px=0.0)
    with pytest.raises(ValueError, match=r"^potential_gain "):
        BoundaryIBVS(CAM, potential_gain=-1.0)
    with pytest.raises(ValueError, match=r"^Z is required"):
        BoundaryIBVS(CAM, interaction="desired").control(XY_STAR, None, XY_STAR, Z_STAR)


def test_the_margin_is_in_pixels_on_each_axis_for_fx_unlike_fy():
    """fx != fy and an off-centre principal point: the potential acts on a coordinate exactly when its point is
    closer than margin_px pixels to that border, on each axis, and in closed form, dV/ds = -sign (d0 - d) /
    d0^2 with d0 = margin_px / f of that axis (f = fx for x, fy for y), d the distance in normalized units;
    computed here from pixels."""
    cam = PinholeCamera(fx=900.0, fy=560.0, cx=300.0, cy=260.0, width=640, height=480)
    margin = 40.0
    law = BoundaryIBVS(cam, 1.0, margin_px=margin)
    # pixel distances to the left, right, top and bottom borders: the law's image spans [0, W] x [0, H] (one
    # pixel past the last pixel centre, W - 1, of ViSP's in-view convention)
    for dist in (5.0, 25.0, 39.0, 41.0, 70.0):
        uv = np.array([[dist, 200.0], [cam.width - dist, 200.0], [320.0, dist], [320.0, cam.height - dist]])
        xy = ((uv - (cam.cx, cam.cy)) / (cam.fx, cam.fy))[None]
        grad = law.potential_gradient(xy).reshape(4, 2)
        for k, (axis, f, sign) in enumerate(((0, cam.fx, 1.0), (0, cam.fx, -1.0), (1, cam.fy, 1.0), (1, cam.fy, -1.0))):
            d0, d = margin / f, dist / f
            expected = -sign * (d0 - d) / d0**2 if dist < margin else 0.0
            assert grad[k, axis] == pytest.approx(expected, rel=1e-9, abs=1e-12), (dist, k)
            assert grad[k, 1 - axis] == 0.0
