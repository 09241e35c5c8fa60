"""The benchmark's assumptions part: tuned baselines, the zero action and learned policies on the tiers that
break the analytic laws' assumptions, a goal verdict per tier, and no run without tuned gains."""

import json

import numpy as np
import pytest

from ibvs_gym import baselines
from ibvs_gym.benchmark import assumptions
from ibvs_gym.benchmark.common import ZeroPolicy
from ibvs_gym.controllers.gains import gain_to_json
from ibvs_gym.envs.scenarios import ASSUMPTION_TIERS

TIERS = ["sluggish_noisy", "cube_noisy"]


class Forward(ZeroPolicy):
    """A stand-in learned policy: a constant push forward (it acts, and fails: no model of the task)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation)
        assert obs.shape[-1] == 34, obs.shape  # the square target's observation: never run on the cube
        out = np.zeros((*obs.shape[:-1], 6), np.float32)
        out[..., 2] = 0.2
        return out, state


def _tuned_table(path, tiers):
    """A tuned table with every env baseline at its registry gain on ``tiers`` (the tuning scores made up)."""
    rows = {
        name: {"gain": gain_to_json(baselines.BASELINES[name].gain), "success": 0.5 + 0.01 * i, "steps_mean": 100.0,
               "grid": []}
        for i, name in enumerate(baselines.benchmarked())
    }  # fmt: skip
    table = {"commit": "test", "command": "test", "episodes": 10, "seed": 0, "selection": "test", "grids": {},
             "tiers": {t: rows for t in tiers}}  # fmt: skip
    path.write_text(json.dumps(table))


@pytest.fixture
def tuned(tmp_path, monkeypatch):
    monkeypatch.setattr(baselines, "TUNED_PATH", tmp_path / "tuned_baselines.json")
    _tuned_table(baselines.TUNED_PATH, [*TIERS, "noisy", "tracking"])  # the severity curves' gains
    baselines._tuned_table.cache_clear()
    yield
    baselines._tuned_table.cache_clear()


def test_the_part_reports_each_tier_with_its_verdict_and_skips_learned_policies_of_another_target(tmp_path, tuned):
    learned = {"Forward": [(0, Forward()), (1, Forward())]}
    trained = {"Forward": {"nominal", "sluggish_noisy"}}
    report, summary = assumptions.assumptions_part(
        6, 0, tmp_path, learned, TIERS, severity_episodes=3, trained=trained, goal_episodes=7
    )
    assert "7 on sluggish_noisy, cube_noisy" in summary  # the made-up tuning scores leave room on both
    assert "Forward (trained on it)" in summary
    assert "Forward trained on nominal, sluggish_noisy (zero-shot elsewhere)" in report
    assert "no learned policy meets it on any of these tiers" in summary
    # the learners tried, with the budget rule (Forward trained on sluggish_noisy, an assumption tier)
    assert "The learners trained on these tiers: Forward; each by one budget rule, 5 seeds of 2,000,000" in summary
    assert summary == (tmp_path / "assumptions" / "summary.md").read_text()
    assert all(f"| {tier} " in summary for tier in TIERS)
    # the answer table: one row per tier, what it breaks, the baselines' and the learned policies' best
    for tier in TIERS:
        assert f"| {tier} " in report and assumptions.BROKEN[tier] in report
    assert "not run (another target size)" in report  # the cube's eight points: no learned row
    # every tuned baseline and the zero action on each tier, the learned one on the square's tier only
    rows = [line.split("|")[1:3] for line in report.splitlines() if line.startswith("| ")]
    shown = {(t.strip(), p.strip()) for t, p in rows}
    for tier in TIERS:
        assert (tier, "zero action") in shown
        assert all((tier, f"{n} (tuned)") in shown for n in baselines.benchmarked())
    assert ("sluggish_noisy", "Forward") in shown and ("cube_noisy", "Forward") not in shown
    # the goal verdict, by the separating tiers' rule, where the learned policy ran
    goal = json.loads((tmp_path / "assumptions" / "goal.json").read_text())
    assert [(g["algo"], g["tier"], g["met"]) for g in goal] == [("Forward", "sluggish_noisy", False)]
    assert "fewer than the 500 the goal asks" in report
    csv = (tmp_path / "assumptions" / "episodes.csv").read_text().splitlines()
    assert len(csv) == 1 + 7 * (2 * (len(baselines.benchmarked()) + 1) + 2)
    for tier in TIERS:
        assert (tmp_path / "assumptions" / "plots" / f"time_to_success_{tier}.png").stat().st_size > 0
    # the severity curves: every axis, its levels as columns, the robustness part's policies and the learned one
    from ibvs_gym.robustness import SEVERITY_AXES

    for name, axis in SEVERITY_AXES.items():
        assert f"### {axis.label}" in report and (tmp_path / "assumptions" / "plots" / f"{name}.png").exists()
        assert all(f"{axis.kwarg} = {lv:g}" in report for lv in axis.levels)
    assert "| Forward seed 0 " in report and "| PBVS camera (tuned on noisy) " in report
    assert "| IBVS tracking integral (tuned on tracking) " in report
    # the moving target's episodes are judged at their last step: no time to success there, every other axis has it
    speed = report.split(f"### {SEVERITY_AXES['target_speed'].label}", 1)[1].split("###", 1)[0]
    assert "success % / - (judged at the last step) / median final px error" in speed
    assert report.count("success % / median steps to success / median final px error") == len(SEVERITY_AXES) - 1


def test_a_learner_trained_on_one_tier_runs_there_only(tmp_path, monkeypatch):
    """A specialist (its config trained on one tier alone) runs on that tier and not on the others, nor in the
    severity curves; a learner trained on several runs everywhere (zero-shot where it did not train)."""
    monkeypatch.setattr(baselines, "TUNED_PATH", tmp_path / "tuned_baselines.json")
    tiers = ["sluggish_noisy", "occluded_noisy"]
    _tuned_table(baselines.TUNED_PATH, [*tiers, "noisy", "tracking"])
    baselines._tuned_table.cache_clear()
    try:
        learned = {"Forward": [(0, Forward())], "Clone": [(0, Forward()), (1, Forward())]}
        trained = {"Forward": {"nominal", "sluggish_noisy"}, "Clone": {"occluded_noisy"}}
        assert assumptions.specialists(learned, trained) == {"Clone": {"occluded_noisy"}}
        # the severity curves' policies, as the part hands them to the sweep (not run: the test above runs them)
        import ibvs_gym.benchmark.robust as robust
        import ibvs_gym.robustness as robustness

        swept = []
        monkeypatch.setattr(robustness, "sweep", lambda policies, *a, **k: swept.append(set(policies)) or {})
        monkeypatch.setattr(robust, "curve_sections", lambda results, plots: [])
        report, _ = assumptions.assumptions_part(
            4, 0, tmp_path, learned, tiers, severity_episodes=2, trained=trained, goal_episodes=4
        )
    finally:
        baselines._tuned_table.cache_clear()
    rows = {
        (t.strip(), p.strip())
        for t, p in (line.split("|")[1:3] for line in report.splitlines() if line.startswith("| "))
    }
    assert {("sluggish_noisy", "Forward"), ("occluded_noisy", "Forward"), ("occluded_noisy", "Clone")} <= rows
    assert ("sluggish_noisy", "Clone") not in rows
    assert "Clone, trained on one tier alone, run on that tier only" in report
    (policies,) = swept
    assert "Forward seed 0" in policies and not any(p.startswith("Clone") for p in policies)
    csv = (tmp_path / "assumptions" / "episodes.csv").read_text()
    assert "Clone seed 1" in csv and all("sluggish" not in line for line in csv.splitlines() if "Clone" in line)


def test_the_part_refuses_tiers_without_tuned_gains(tmp_path, tuned):
    with pytest.raises(ValueError, match=r"no tuned gains for relief_noisy.*tune_baselines.py --tiers relief_noisy"):
        assumptions.assumptions_part(6, 0, tmp_path, {}, ["relief_noisy", "sluggish_noisy"])
    assert not (tmp_path / "assumptions").exists()  # nothing written


def test_every_assumption_tier_says_what_it_breaks():
    assert set(assumptions.BROKEN) == set(ASSUMPTION_TIERS)


def test_trained_tiers_reads_each_algorithms_training_tiers_from_its_manifest():
    from pathlib import Path

    from ibvs_gym.benchmark.common import trained_tiers

    shipped = trained_tiers(Path(__file__).parent.parent / "checkpoints" / "PointServo-v0")
    assert shipped["PPO"] == {"nominal"}
    assert shipped["PPO separating tiers"] == {"nominal", "large_rotation_noisy", "flip_noisy"}
    assert trained_tiers(None) == {} and trained_tiers(Path("/nonexistent")) == {}
