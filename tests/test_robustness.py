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
