"""Robustness curves: one noise varied at a time on the nominal start poses."""

import numpy as np
import pytest

from ibvs_gym.baselines import policy
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.evaluation import evaluate
from ibvs_gym.robustness import AXES, curve, sweep


def test_level_zero_is_the_noise_free_tier_and_the_levels_reach_the_env():
    ibvs = policy("IBVS current", PointServoVectorEnv(1), 8.0)
    out = sweep({"ibvs": ibvs}, 16, seed=500, axes=["pixel_noise", "action_latency"])
    nominal = evaluate(ibvs, "ibvs", "nominal", 16, 500)
    for name in ("pixel_noise", "action_latency"):
        levels = out[name]["ibvs"]
        assert len(levels) == len(AXES[name].levels)
        # level 0 is the nominal tier itself: the same episodes, step for step
        assert [(r.steps, r.final_pixel_error) for r in levels[0]] == [(r.steps, r.final_pixel_error) for r in nominal]
        assert levels[-1][0].tier == f"nominal {name}={AXES[name].levels[-1]:g}"
        # the same start poses at every level, only the noise differs
        assert {r.initial_rotation_deg for r in levels[-1]} == {r.initial_rotation_deg for r in nominal}
    success, error = curve(out["pixel_noise"]["ibvs"])
    assert success[0] == 1.0 and error[0] < 2.0  # every point within the 2 px tolerance at the end
    for name in ("pixel_noise", "action_latency"):
        # 4 px of noise on the measured error, or 4 steps of delay in the loop: success comes later
        steps = [np.median([r.steps for r in recs]) for recs in out[name]["ibvs"]]
        assert steps[-1] > steps[0] + 5, (name, steps)


def test_unknown_axis_or_a_noisy_base_tier_is_refused():
    ibvs = policy("IBVS current", PointServoVectorEnv(1))
    with pytest.raises(ValueError, match="axes"):
        sweep({"ibvs": ibvs}, 4, seed=0, axes=["nope"])
    with pytest.raises(ValueError, match="tier"):
        sweep({"ibvs": ibvs}, 4, seed=0, tier="noisy")
    with pytest.raises(ValueError, match="episodes"):
        sweep({"ibvs": ibvs}, 0, seed=0)


def test_the_relief_axis_moves_the_targets_corners_off_its_plane_and_breaks_the_homography_law():
    """The relief axis's level is the corners' distance to ViSP's square plane (alternately in front and
    behind, checked against the square written out here); at level 0 it is nominal's square (IBVS current's
    episodes step for step), and the 2.5D hybrid law, whose homography assumes a planar target, solves
    fewer episodes at the largest relief than without (its own tables: 0 % on relief_noisy)."""
    from ibvs_gym.robustness import SEVERITY_AXES

    axis = SEVERITY_AXES["relief"]
    square = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
    for level in axis.levels:
        pts = axis.env_kwargs(level)["object_points"]
        np.testing.assert_allclose(pts[:, :2], square)
        np.testing.assert_allclose(pts[:, 2], [level, -level, level, -level])
    ibvs = policy("IBVS current", PointServoVectorEnv(1), 8.0)
    hybrid = policy("2.5D hybrid", PointServoVectorEnv(1), 2.0)
    out = sweep({"ibvs": ibvs, "hybrid": hybrid}, 24, seed=700, axes=["relief"])
    nominal = evaluate(ibvs, "ibvs", "nominal", 24, 700)
    flat = out["relief"]["ibvs"][0]
    assert [r.steps for r in flat] == [r.steps for r in nominal]
    # nominal's square listed in another order: the same episodes up to the sums' rounding
    assert [r.final_pixel_error for r in flat] == pytest.approx([r.final_pixel_error for r in nominal], rel=1e-6)
    assert out["relief"]["hybrid"][-1][0].tier == "nominal relief=0.08"
    success, _ = curve(out["relief"]["hybrid"])
    assert success[0] >= 0.9 and success[-1] < success[0] - 0.3, success


def test_the_target_speed_axis_scales_the_tracking_tiers_motion_from_a_static_target():
    """target_speed scales the velocities of the tracking tier's target draws: held still, the camera sees its
    features move in one step by an amount proportional to the speed (first order in a 0.04 s step), not at all
    at 0; a static tier refuses it by name. On the axis, the tracking law (whose integrator estimates the
    target's motion) ends closer than IBVS current at the fastest level, where a proportional law lags."""
    from ibvs_gym.envs.vector import PointTrackingVectorEnv
    from ibvs_gym.robustness import SEVERITY_AXES, steps_to_success

    moved = {}
    for speed in (0.0, 0.5, 1.0):
        venv = PointTrackingVectorEnv(8, target_speed=speed)
        obs, _ = venv.reset(seed=11)
        after, *_ = venv.step(np.zeros((8, 6), dtype=np.float32))
        moved[speed] = (after - obs)[:, :8]  # the current features' block
    assert not moved[0.0].any()
    assert np.abs(moved[1.0]).max() > 1e-4
    np.testing.assert_allclose(moved[0.5], 0.5 * moved[1.0], rtol=0.02, atol=1e-7)
    with pytest.raises(ValueError, match="target_speed"):
        PointServoVectorEnv(1, target_speed=1.0)
    with pytest.raises(ValueError, match="target_speed"):
        PointTrackingVectorEnv(1, target_speed=-0.5)

    axis = SEVERITY_AXES["target_speed"]
    ibvs = policy("IBVS current", PointServoVectorEnv(1), 8.0)
    law = policy("IBVS tracking integral", PointServoVectorEnv(1), 8.0)
    out = sweep({"ibvs": ibvs, "law": law}, 24, seed=900, axes=["target_speed"], tier="nominal")
    assert out["target_speed"]["ibvs"][-1][0].tier == f"tracking target_speed={axis.levels[-1]:g}"
    fast = {p: np.median([r.final_pixel_error for r in out["target_speed"][p][-1]]) for p in ("ibvs", "law")}
    assert fast["law"] < 0.5 * fast["ibvs"], fast
    # a tracking episode is judged at its last step: every one runs the whole 250 steps
    assert {r.steps for r in out["target_speed"]["ibvs"][0]} == {250}
    assert np.isnan(steps_to_success([[r for r in out["target_speed"]["ibvs"][0] if not r.success]])).all()


def test_the_acceleration_axis_reaches_the_sluggish_tiers_limits_and_slows_the_servo():
    """The plant axis's level is the time from rest to 1 m/s and 2 rad/s: at 0.5 s the sluggish tiers' own
    limits (2 m/s^2, 4 rad/s^2), at 0 none (nominal's episodes step for step); a twist that ramps cannot reach
    the goal sooner, so IBVS current's median time to success grows with the level."""
    from ibvs_gym.envs.scenarios import ASSUMPTION_TIERS
    from ibvs_gym.robustness import SEVERITY_AXES, steps_to_success

    axis = SEVERITY_AXES["acceleration"]
    sluggish = ASSUMPTION_TIERS["sluggish_noisy"]
    assert axis.env_kwargs(0.5) == {"max_linear_accel": sluggish.max_linear_accel,
                                    "max_angular_accel": sluggish.max_angular_accel}  # fmt: skip
    assert axis.env_kwargs(0.0) == {}
    ibvs = policy("IBVS current", PointServoVectorEnv(1), 8.0)
    out = sweep({"ibvs": ibvs}, 16, seed=910, axes=["acceleration"])
    levels = out["acceleration"]["ibvs"]
    nominal = evaluate(ibvs, "ibvs", "nominal", 16, 910)
    assert [(r.steps, r.final_pixel_error) for r in levels[0]] == [(r.steps, r.final_pixel_error) for r in nominal]
    steps = steps_to_success(levels)
    assert np.all(np.diff(steps) >= 0) and steps[-1] > steps[0] + 5, steps
    # steps_to_success is the median over the successes alone (an independent count of the same records)
    ok = [r.steps for r in levels[-1] if r.success]
    assert steps[-1] == np.median(ok)
