"""The goal check's decisions on constructed outcomes whose right answer is known by hand."""

import math

import numpy as np
import pytest
from scipy import stats

from ibvs_gym.benchmark import goal

N = 500


def _solved(k: int, n: int = N) -> np.ndarray:
    """Episodes 0 .. k-1 solved, the rest not."""
    return (np.arange(n) < k).astype(float)


def _tts(S: np.ndarray, steps: float) -> np.ndarray:
    return np.where(np.arange(251)[:, None] >= steps, S.reshape(-1)[None], 0).mean(axis=1)


def _case(learned_rows, baselines, tier="flip_noisy", learned_steps=60.0, errors=None):
    """best / outcomes / tuning for one learned algorithm (rows: per-seed solved counts) against tuned
    rows {name: (solved on the test episodes, (tuning success, tuning mean steps), test steps)}."""
    errors = errors or {}
    S = np.stack([_solved(k) for k in learned_rows])
    E = np.full(S.shape, errors.get("PPO", 1.0))
    best = {(tier, "PPO"): (S.mean(), float(np.median(E)), learned_steps)}
    outcomes = {(tier, "PPO"): (S, E, _tts(S, learned_steps))}
    tuning = {}
    for name, (k, tuned, steps) in baselines.items():
        s = _solved(k)[None]
        e = np.full(s.shape, errors.get(name, 1.0))
        best[(tier, name)] = (s.mean(), float(np.median(e)), steps)
        outcomes[(tier, name)] = (s, e, _tts(s, steps))
        tuning[(tier, name)] = tuned
    return best, outcomes, list(baselines), tuning


def test_a_seed_behind_the_baseline_fails_the_goal_though_its_two_sided_test_is_significant():
    """Four seeds at 100 %, one at 40 % against a baseline at 70 %: the mean is 18 points ahead, and the
    weak seed's two-sided McNemar p is tiny (it is significantly *worse*); the one-sided test per seed
    refuses it. The same seeds all at 100 % meet the goal."""
    base = {"IBVS mpj (tuned)": (350, (0.9, 50.0), 80.0)}
    best, outcomes, tuned, tuning = _case([N, N, N, N, 200], base)
    assert stats.binomtest(0, 150, 0.5).pvalue < 1e-30  # what the old two-sided test of the weak seed gave
    text, results = goal.goal_check(best, outcomes, tuned, ["PPO"], ["flip_noisy"], tuning)
    (r,) = results
    assert not r.met and "**not met**" in text and "1 seed(s) behind the baseline" in text
    assert math.isclose(r.success, 0.88) and math.isclose(r.baseline_success, 0.7)
    best, outcomes, tuned, tuning = _case([N] * 5, base)
    _, (r,) = goal.goal_check(best, outcomes, tuned, ["PPO"], ["flip_noisy"], tuning)
    assert r.met


def test_the_baseline_is_chosen_on_the_tuning_episodes_not_the_test_ones():
    """A solves more tuning episodes, B more test episodes: the check compares with A (and reports A's test
    result), so the learned 85 % is 15 points ahead of A's 70 % and meets the goal; choosing by the test
    episodes would have compared with B's 90 %."""
    base = {"A (tuned)": (350, (1.0, 40.0), 60.0), "B (tuned)": (450, (0.95, 30.0), 50.0)}
    best, outcomes, tuned, tuning = _case([425] * 5, base)
    text, (r,) = goal.goal_check(best, outcomes, tuned, ["PPO"], ["flip_noisy"], tuning)
    assert r.baseline == "A (tuned)" and r.met and "vs A (tuned) 70.0 %" in text
    # on equal tuning success the fewer mean steps decide
    tuning[("flip_noisy", "B (tuned)")] = (1.0, 30.0)
    _, (r,) = goal.goal_check(best, outcomes, tuned, ["PPO"], ["flip_noisy"], tuning)
    assert r.baseline == "B (tuned)" and not r.met


def test_nominal_asks_for_parity_in_success_time_and_final_error():
    """Nominal: within 1 point and a time to success within 20 %, and the final error at most twice the
    baseline's: against a baseline that stops at 0.3 px, 1.2 px fails, 0.5 px passes."""
    base = {"IBVS mpj (tuned)": (N, (1.0, 12.0), 12.0)}
    for steps, err, met in ((14.0, 0.5, True), (15.0, 0.5, False), (14.0, 1.2, False)):
        best, outcomes, tuned, tuning = _case([N] * 5, base, "nominal", steps, {"PPO": err, "IBVS mpj (tuned)": 0.3})
        _, (r,) = goal.goal_check(best, outcomes, tuned, ["PPO"], ["nominal"], tuning)
        assert r.met is met, (steps, err)


def test_fewer_than_500_episodes_never_meet_a_separating_goal():
    best, outcomes, tuned, tuning = _case([N] * 5, {"X (tuned)": (350, (1.0, 40.0), 60.0)})
    short = {k: (v[0][:, :400], v[1][:, :400], v[2]) for k, v in outcomes.items()}
    text, (r,) = goal.goal_check(best, short, tuned, ["PPO"], ["flip_noisy"], tuning)
    assert not r.met and "fewer than the 500" in text


def test_the_final_error_test_is_per_seed():
    """Each seed's Wilcoxon test against the baseline's errors on the same episodes, the weakest reported:
    one seed as close as the baseline gives p = 1 however far ahead the others are."""
    best, outcomes, tuned, tuning = _case([N] * 5, {"X (tuned)": (350, (1.0, 40.0), 60.0)})
    S, E, c = outcomes[("flip_noisy", "PPO")]
    E = np.linspace(0.1, 0.5, E.size).reshape(E.shape)
    E[2] = 1.0  # the baseline's errors exactly
    outcomes[("flip_noisy", "PPO")] = (S, E, c)
    text, _ = goal.goal_check(best, outcomes, tuned, ["PPO"], ["flip_noisy"], tuning)
    assert "Wilcoxon p of the weakest seed = 1" in text


def test_a_degenerate_bootstrap_is_marked_and_the_pooled_wilson_interval_shown():
    mean, cell = goal.learned_success(np.ones((5, N)))
    lo = stats.binomtest(5 * N, 5 * N).proportion_ci(method="wilson").low
    assert mean == 1.0 and "[100.0, 100.0] (degenerate)" in cell and f"pooled Wilson [{100 * lo:.1f}, 100.0]" in cell
    _, cell = goal.learned_success(np.stack([_solved(k) for k in (450, 470, 490, 500, 480)]))
    assert "degenerate" not in cell


def test_the_summary_says_what_the_goal_check_decided():
    base = {"A (tuned)": (350, (1.0, 40.0), 60.0)}
    best, outcomes, tuned, tuning = _case([N] * 5, base)
    _, results = goal.goal_check(best, outcomes, tuned, ["PPO"], ["flip_noisy"], tuning)
    summary = goal.summary_report(results, "abc")
    assert "- **flip_noisy**: goal met by PPO." in summary and "Best tuned baseline A (tuned): 70.0 %" in summary
    best, outcomes, tuned, tuning = _case([300] * 5, base)
    _, results = goal.goal_check(best, outcomes, tuned, ["PPO"], ["flip_noisy"], tuning)
    assert "goal met by no learned algorithm" in goal.summary_report(results, "abc")


@pytest.mark.parametrize("alternative", ["greater", "less", "two-sided"])
def test_one_sided_mcnemar_is_the_binomial_test_of_the_discordant_pairs(alternative):
    from ibvs_gym.stats import mcnemar, per_seed_mcnemar

    rng = np.random.default_rng(3)
    a = (rng.random((3, 200)) < 0.8).astype(float)
    b = (rng.random(200) < 0.6).astype(float)
    for row, (n_ab, n_ba, p) in zip(a, per_seed_mcnemar(a, b, alternative), strict=True):
        assert (n_ab, n_ba) == (int(((row == 1) & (b == 0)).sum()), int(((row == 0) & (b == 1)).sum()))
        assert p == pytest.approx(stats.binomtest(n_ab, n_ab + n_ba, 0.5, alternative=alternative).pvalue)
        assert mcnemar(row, b, alternative) == (n_ab, n_ba, p)
    with pytest.raises(ValueError, match="alternative"):
        mcnemar(a, b, "bigger")
