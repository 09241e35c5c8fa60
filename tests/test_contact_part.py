"""The benchmark's contact part: its verdict rule against scipy's binomial test written out, its rows against the
evaluation run directly."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binomtest

from ibvs_gym import contact_evaluation as ce
from ibvs_gym.benchmark.common import EVAL_SEED_BASE
from ibvs_gym.benchmark.contact import GOAL_MARGIN, contact_part, row_metrics, versus


def _episodes(success, stable=None):
    return [
        ce.ContactEpisode("p", "nominal", i, i, bool(ok), "success" if ok else "contact_lost", 100, 1.0,
                          (stable[i] if stable is not None else 2.0) if ok else math.nan, 0.5, 6.0, 0.3, 0.5)
        for i, ok in enumerate(success)
    ]  # fmt: skip


def test_the_verdict_is_the_goal_rule_with_each_seeds_exact_one_sided_test():
    """A learner ahead by 30 points on 100 episodes with every seed's discordant pairs 30 to 0 is ahead; one seed
    that only ties makes it not ahead, though the mean is still 20 points up; the p-values are binomtest's."""
    law = _episodes([1] * 60 + [0] * 40)
    strong = _episodes([1] * 90 + [0] * 10)
    tie = _episodes([1] * 60 + [0] * 40)
    v = versus(law, [strong, strong])
    assert v["ahead"] and v["mean"] == pytest.approx(0.9) and v["law"] == pytest.approx(0.6)
    assert v["ps"][0] == pytest.approx(binomtest(30, 30, 0.5, alternative="greater").pvalue)
    w = versus(law, [strong, tie])
    assert not w["ahead"] and w["mean"] - w["law"] >= GOAL_MARGIN and w["ps"][1] == 1.0
    # the time difference: the median over the episodes both solved, learner minus law
    fast = _episodes([1] * 100, stable=[1.5] * 100)
    assert versus(law, [fast])["stable_diff"] == pytest.approx(-0.5)


def test_row_metrics_are_the_records_medians_with_a_wilson_interval():
    recs = _episodes([1, 1, 0, 1], stable=[1.0, 3.0, 0.0, 2.0])
    m = row_metrics(recs)
    ci = binomtest(3, 4).proportion_ci(method="wilson")
    assert m["success"] == 0.75 and m["wilson"] == pytest.approx((ci.low, ci.high))
    assert m["time_to_stable"] == 2.0  # over the successes only
    assert m["failures"]["contact_lost"] == 1 and m["peak_force_max"] == 6.0


def test_the_part_runs_the_tuned_law_on_the_test_seeds_of_every_tier(tmp_path):
    report = contact_part(3, 7, tmp_path, None)
    assert (tmp_path / "contact" / "report.md").read_text() == report
    rows = (tmp_path / "contact" / "episodes.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 4 * 3
    for tier in ("nominal", "noisy", "compliant", "compliant_noisy"):
        direct = ce.evaluate_contact(ce.tuned_law(ce.env_limits(), tier), "law", tier, 3, EVAL_SEED_BASE + 7)
        m = row_metrics(direct)
        line = next(r for r in report.splitlines() if r.startswith(f"| {tier} ") and "law (tuned)" in r)
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[2].startswith(f"{100 * m['success']:.1f} [")
        assert cells[5] == (f"{m['force_rms_error']:.2f}" if np.isfinite(m["force_rms_error"]) else "-")
    assert "Learned against the tuned law" not in report  # no learners given
