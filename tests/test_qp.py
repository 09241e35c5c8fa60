"""IBVS as a QP (twist limits and visibility margins): optimality against scipy, its constraints at every
step of closed loops, equality with plain IBVS when nothing is active, fewer points lost than scaling."""

import numpy as np
import pytest
from scipy.optimize import minimize

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers import IBVS, ConstrainedIBVS
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.features import point_interaction_matrix
from ibvs_gym.geometry import se3
from ibvs_gym.policies import ConstrainedIBVSPolicy, IBVSPolicy
from ibvs_gym.sim import desired_features, square_target

CAM = PinholeCamera(fx=800, fy=800, cx=320, cy=240, width=640, height=480)
TARGET = square_target(0.2)
XY_STAR, Z_STAR = desired_features(TARGET, se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0]))
LIMITS = {"max_linear": 1.0, "max_angular": np.pi / 2}


def views(rng, n, spread=1.0):
    out = []
    while len(out) < n:
        T = se3.from_translation_thetau([*rng.uniform(-0.25, 0.25, 2) * spread, rng.uniform(0.5, 1.4)],
                                        [*rng.uniform(-0.3, 0.3, 2) * spread, rng.uniform(-2.5, 2.5)])  # fmt: skip
        xy, z = desired_features(TARGET, T)
        if (z > 0.2).all():
            out.append((xy, z))
    return np.stack([v[0] for v in out]), np.stack([v[1] for v in out])


def test_without_active_constraints_it_is_plain_ibvs():
    """The unconstrained minimiser of ||L v + lambda e||^2 is -lambda L^+ e."""
    xy, z = views(np.random.default_rng(0), 20, spread=0.1)
    xy = XY_STAR + 0.02 * (xy - XY_STAR)  # near the goal: no limit or margin is reached
    qp = ConstrainedIBVS(CAM, 2.0, **LIMITS)
    np.testing.assert_allclose(
        qp.control(xy, z, XY_STAR, Z_STAR), IBVS("current", 2.0).control(xy, z, XY_STAR, Z_STAR), atol=1e-10
    )
    assert (qp.active == 0).all()


def test_solution_is_optimal_and_feasible_against_scipy():
    """On random views far from the goal (limits and margins active): feasible to 1e-9 and no worse than
    an independent solve (scipy's SLSQP) of the same program."""
    rng = np.random.default_rng(1)
    xy, z = views(rng, 25)
    qp = ConstrainedIBVS(CAM, 8.0, margin_px=60.0, max_linear=0.3, max_angular=0.4)
    twists = qp.control(xy, z, XY_STAR, Z_STAR)
    lo_b, hi_b = qp.bounds[:, 0], qp.bounds[:, 1]
    box = np.r_[np.full(3, 0.3), np.full(3, 0.4)]
    active = 0
    for i in range(len(xy)):
        L = point_interaction_matrix(xy[i], z[i])
        e = (xy[i] - XY_STAR).reshape(-1)
        s = xy[i].reshape(-1)
        lo = np.minimum(np.tile(lo_b, 4) - s, 0.0)
        hi = np.maximum(np.tile(hi_b, 4) - s, 0.0)
        v = twists[i]
        assert (np.abs(v) <= box + 1e-9).all()
        ds = 0.04 * L @ v
        assert (ds >= lo - 1e-9).all() and (ds <= hi + 1e-9).all()
        cost = lambda x, L=L, e=e: float(np.sum((L @ x + 8.0 * e) ** 2))  # noqa: E731
        cons = [
            {"type": "ineq", "fun": lambda x, L=L, hi=hi: hi - 0.04 * L @ x},
            {"type": "ineq", "fun": lambda x, L=L, lo=lo: 0.04 * L @ x - lo},
        ]
        ref = minimize(
            cost,
            np.zeros(6),
            method="SLSQP",
            bounds=list(zip(-box, box, strict=True)),
            constraints=cons,
            options={"ftol": 1e-14, "maxiter": 500},
        )
        assert cost(v) <= ref.fun * (1 + 1e-6) + 1e-12
        active += int(np.any(np.abs(v) >= box - 1e-9) or np.any((ds <= lo + 1e-9) | (ds >= hi - 1e-9)))
    assert active >= 10  # the test exercises the constraints


def test_constraints_hold_at_every_step_of_closed_loops_and_no_point_is_lost():
    """fov_critical starts (5-40 px from the border) at a high gain: at every step the twist is within
    its per-axis limits and every point's linearized next position within the margin (or not farther
    out than it was); the episodes never end out_of_view."""
    env = PointServoVectorEnv(64, tier="fov_critical", autoreset_mode="Disabled")
    obs, _ = env.reset(seed=5)
    policy = ConstrainedIBVSPolicy.from_env(env, gain=20.0, margin_px=5.0)
    alive = np.ones(64, dtype=bool)
    reasons = []
    for _ in range(250):
        action, _ = policy.predict(obs)
        assert (np.abs(action) <= 1.0 + 1e-6).all()  # per axis, no scaling needed
        blocks = policy.layout.split(obs.astype(np.float64))
        s = blocks["xy"].reshape(64, -1)
        L = point_interaction_matrix(blocks["xy"], np.maximum(blocks["z"], 1e-3))
        ds = 0.04 * np.einsum("bij,bj->bi", L, action.astype(np.float64) * policy.limits)
        lo = np.minimum(np.tile(policy.controller.bounds[:, 0], 4) - s, 0.0)
        hi = np.maximum(np.tile(policy.controller.bounds[:, 1], 4) - s, 0.0)
        assert ((ds >= lo - 1e-5) & (ds <= hi + 1e-5))[alive].all()  # float32 actions
        obs, _, term, trunc, info = env.step(action)
        done = (term | trunc) & alive
        reasons += list(info["failure_reason"][done])
        alive &= ~done
        if not alive.any():
            break
    assert "out_of_view" not in reasons


@pytest.mark.parametrize(("tier", "interaction"), [("border_roll_noisy", "mean"), ("large_rotation", "desired")])
def test_fewer_points_lost_than_common_factor_scaling(tier, interaction):
    """Where scaled IBVS loses points (measured, seed 7, 200 starts: IBVS mean on border_roll_noisy lost
    28, IBVS desired on large_rotation 195), the QP with the same cost loses fewer (0 and 32). On
    fov_critical neither loses any (its starts near the border are reached by straight image paths)."""
    counts = {}
    for name, make in (
        ("scaled", lambda e: IBVSPolicy.from_env(e, interaction, 4.0)),
        ("qp", lambda e: ConstrainedIBVSPolicy.from_env(e, 4.0, margin_px=5.0, interaction=interaction)),
    ):
        env = PointServoVectorEnv(200, tier=tier, autoreset_mode="Disabled")
        obs, _ = env.reset(seed=7)
        policy, alive, lost = make(env), np.ones(200, dtype=bool), 0
        for _ in range(250):
            obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
            done = (term | trunc) & alive
            lost += int(np.sum(info["failure_reason"][done] == "out_of_view"))
            alive &= ~done
            if not alive.any():
                break
        counts[name] = lost
    assert counts["qp"] < 0.5 * counts["scaled"], counts


def test_bad_input_names_the_parameter():
    with pytest.raises(TypeError, match=r"^camera "):
        ConstrainedIBVS("camera", **LIMITS)
    with pytest.raises(ValueError, match=r"^interaction "):
        ConstrainedIBVS(CAM, interaction="mpj", **LIMITS)
    with pytest.raises(ValueError, match=r"^margin_px "):
        ConstrainedIBVS(CAM, margin_px=-1.0, **LIMITS)
    with pytest.raises(ValueError, match=r"^max_linear "):
        ConstrainedIBVS(CAM, max_linear=0.0, max_angular=1.0)
    with pytest.raises(ValueError, match=r"^Z is required"):
        ConstrainedIBVS(CAM, **LIMITS).control(XY_STAR, None, XY_STAR, Z_STAR)
    with pytest.raises(ValueError, match=r"^xy must be finite"):
        ConstrainedIBVS(CAM, **LIMITS).control(np.full((4, 2), np.inf), Z_STAR, XY_STAR, Z_STAR)


def test_the_visibility_margin_is_in_pixels_for_a_camera_with_fx_unlike_fy():
    """fx != fy and an off-centre principal point (every other test's camera has fx = fy): the linearized next
    pixel position of every point, u = fx x + cx and v = fy y + cy computed here, stays within the margin
    [m, W - m] x [m, H - m] (or not farther out than it was), and no episode ends out_of_view; bounds built
    with fy for x (or fx for y) let points cross the narrow side."""
    cam = PinholeCamera(fx=900.0, fy=560.0, cx=300.0, cy=260.0, width=640, height=480)
    n, margin = 48, 5.0
    env = PointServoVectorEnv(n, tier="fov_critical", camera=cam, autoreset_mode="Disabled")
    obs, _ = env.reset(seed=11)
    policy = ConstrainedIBVSPolicy.from_env(env, gain=20.0, margin_px=margin)
    alive, reasons, tol = np.ones(n, dtype=bool), [], 1e-3  # px; float32 actions
    for _ in range(250):
        action, _ = policy.predict(obs)
        blocks = policy.layout.split(obs.astype(np.float64))
        xy = blocks["xy"]
        L = point_interaction_matrix(xy, np.maximum(blocks["z"], 1e-3))
        d = 0.04 * np.einsum("bij,bj->bi", L, action.astype(np.float64) * policy.limits).reshape(xy.shape)
        for k, (f, c, size) in enumerate(((cam.fx, cam.cx, cam.width), (cam.fy, cam.cy, cam.height))):
            now, nxt = f * xy[..., k] + c, f * (xy[..., k] + d[..., k]) + c
            low_ok = nxt >= np.minimum(margin, now) - tol
            high_ok = nxt <= np.maximum(size - margin, now) + tol
            assert (low_ok & high_ok)[alive].all(), ("uv"[k], np.argwhere(~(low_ok & high_ok) & alive[:, None]))
        obs, _, term, trunc, info = env.step(action)
        done = (term | trunc) & alive
        reasons += list(info["failure_reason"][done])
        alive &= ~done
        if not alive.any():
            break
    assert "out_of_view" not in reasons


def test_the_visibility_margin_is_in_pixels_on_both_axes_for_fx_unlike_fy(rng):
    """One QP step towards a goal whose right-hand (then lower) points lie past the margin, from views with
    every point inside it, for a camera with fx > fy: the linearized next pixel positions, computed here
    from the camera, stop at the margin [m, W - m] x [m, H - m] on both axes (x bounds built with fy instead
    of fx would let u run past the border)."""
    cam = PinholeCamera(fx=900.0, fy=560.0, cx=300.0, cy=260.0, width=640, height=480)
    margin = 10.0
    qp = ConstrainedIBVS(cam, 25.0, margin_px=margin, max_linear=5.0, max_angular=5.0)
    for k, (f, c, size) in enumerate(((cam.fx, cam.cx, cam.width), (cam.fy, cam.cy, cam.height))):
        goal = XY_STAR.copy()
        goal[:, k] += (size - 2.0 - c) / f - XY_STAR[:, k].max()  # the far points 2 px inside the border
        xy = goal + rng.normal(0, 2e-4, (30, 4, 2))
        xy[..., k] -= 14.0 / f  # every point 14 px back: inside the margin
        assert ((xy[..., k] * f + c) < size - margin).all()
        twist = qp.control(xy, Z_STAR, goal, Z_STAR)
        d = 0.04 * np.einsum(
            "bij,bj->bi", point_interaction_matrix(xy, np.broadcast_to(Z_STAR, (30, 4))), twist
        ).reshape(xy.shape)
        nxt = f * (xy[..., k] + d[..., k]) + c
        assert (nxt <= size - margin + 1e-6).all(), nxt.max()
        assert (nxt >= size - margin - 1e-3).any()  # pressed against the margin
