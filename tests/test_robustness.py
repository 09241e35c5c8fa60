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
