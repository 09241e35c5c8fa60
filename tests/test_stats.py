"""The benchmark's statistics against independent implementations (statsmodels, closed forms)."""

import numpy as np
import pytest
from statsmodels.stats.contingency_tables import mcnemar as sm_mcnemar

from ibvs_gym.stats import hierarchical_interval, iqm_interval, mcnemar, time_to_success, wilcoxon_error


def test_mcnemar_equals_statsmodels_exact(rng):
    for _ in range(20):
        a = rng.random(300) < rng.uniform(0.2, 0.9)
        b = rng.random(300) < rng.uniform(0.2, 0.9)
        n_ab, n_ba, p = mcnemar(a, b)
        table = [[np.sum(a & b), np.sum(a & ~b)], [np.sum(~a & b), np.sum(~a & ~b)]]
        assert (n_ab, n_ba) == (table[0][1], table[1][0])
        assert p == pytest.approx(sm_mcnemar(table, exact=True).pvalue, rel=1e-12)
    assert mcnemar(np.ones(5), np.ones(5)) == (0, 0, 1.0)


def test_mcnemar_pairs_every_seed_with_the_same_episodes():
    a = np.array([[1, 1, 0, 0], [1, 0, 0, 1]])
    b = np.array([0, 1, 1, 0])
    assert mcnemar(a, b)[:2] == (3, 3)  # counted per (seed, episode): seed 0 gives 1 and 1, seed 1 2 and 2


def test_hierarchical_interval_collapses_without_variation_and_widens_with_seeds(rng):
    assert hierarchical_interval(np.ones((5, 100)), reps=500) == (1.0, 1.0, 1.0)
    same = (rng.random((1, 200)) < 0.5).astype(float)
    _, lo1, hi1 = hierarchical_interval(np.repeat(same, 5, axis=0), reps=2000)
    varied = np.vstack([(rng.random(200) < p).astype(float) for p in (0.2, 0.35, 0.5, 0.65, 0.8)])
    _, lo2, hi2 = hierarchical_interval(varied, reps=2000)
    assert hi2 - lo2 > 1.5 * (hi1 - lo1)  # seed-to-seed spread enters the interval


def test_hierarchical_interval_covers_the_true_rate(rng):
    """Coverage of the two-stage bootstrap on Bernoulli data with seed effects, near its 95 %."""
    hits = 0
    for _ in range(100):
        rates = np.clip(0.7 + 0.05 * rng.normal(size=5), 0, 1)
        s = (rng.random((5, 100)) < rates[:, None]).astype(float)
        _, lo, hi = hierarchical_interval(s, reps=1000, seed=int(rng.integers(1000)))
        hits += lo <= 0.7 <= hi
    assert hits >= 85


def test_hierarchical_interval_equals_the_index_bootstrap_in_distribution(rng):
    """The binomial second stage against the literal two-stage bootstrap (episode indices drawn),
    written out here: the two intervals agree to Monte Carlo precision."""
    s = np.vstack([(rng.random(300) < p).astype(float) for p in (0.55, 0.7, 0.8, 0.9, 0.95)])
    k, n = s.shape
    draw = np.random.default_rng(9)
    means = np.empty(4000)
    for r in range(means.size):
        seeds = draw.integers(0, k, k)
        means[r] = np.mean([s[j, draw.integers(0, n, n)].mean() for j in seeds])
    lo_ref, hi_ref = np.quantile(means, [0.025, 0.975])
    _, lo, hi = hierarchical_interval(s, reps=40_000)
    assert abs(lo - lo_ref) < 0.01 and abs(hi - hi_ref) < 0.01, (lo, hi, lo_ref, hi_ref)


def test_iqm_interval_agrees_with_rliable():
    import warnings

    from rliable import library as rly
    from rliable import metrics

    scores = np.array([0.62, 0.71, 0.93, 0.88, 0.40, 0.99, 0.05, 0.77])  # 8: trimming 2 a side
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # rliable's legacy RandomState, passed on to arch
        point, ci = rly.get_interval_estimates(
            {"x": scores.reshape(-1, 1)},
            lambda x: np.array([metrics.aggregate_iqm(x)]),
            reps=20_000,
            random_state=np.random.RandomState(0),
        )
    iqm, lo, hi = iqm_interval(scores, reps=20_000)
    assert iqm == pytest.approx(point["x"][0], abs=1e-12)
    assert lo == pytest.approx(ci["x"][0, 0], abs=0.02) and hi == pytest.approx(ci["x"][1, 0], abs=0.02)
    assert iqm_interval(np.ones(5)) == (1.0, 1.0, 1.0)


def test_wilcoxon_and_time_to_success():
    a = np.array([1.0, 2.0, 3.0, np.inf, 5.0, 6.0, 7.0, 8.0])
    b = a + 0.5
    med, p = wilcoxon_error(a, b)
    assert med == -0.5 and p < 0.05
    curve = time_to_success([3, 5, 10, 2], [1, 1, 0, 1], 6)
    np.testing.assert_allclose(curve, [0, 0, 0.25, 0.5, 0.5, 0.75, 0.75])  # the failure never counts
    with pytest.raises(ValueError, match=r"^success"):
        hierarchical_interval(np.full((2, 3), 0.5))
