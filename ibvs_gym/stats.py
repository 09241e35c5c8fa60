"""Statistics of paired episodes: hierarchical bootstrap, paired tests, time-to-success curves.

Every policy of the benchmark is evaluated on the same episodes (episode i of a tier has seed
``base + i`` for every policy), and a learned algorithm has several training seeds. So:

- ``hierarchical_interval``: the success rate of a learned algorithm with a 95 % interval that
  includes both sources of variation, a two-stage bootstrap (resample training seeds, then episodes
  within each resampled seed); with one seed it is the episode bootstrap.
- ``iqm_interval``: rliable's interquartile mean across seeds with its percentile-bootstrap interval.
- ``mcnemar``: the exact McNemar test of two success vectors on the same episodes (a binomial test on
  the discordant pairs), two-sided or one-sided; ``per_seed_mcnemar`` tests each training seed of a
  learned algorithm on its own against the analytic policy's results on the same episodes (the seeds
  share the baseline's episodes, so pooling them would be pseudo-replication).
- ``wilcoxon_error``: the Wilcoxon signed-rank test of paired final errors (scipy), for the claim
  that one policy ends closer to the goal than another; ``per_seed_wilcoxon`` per training seed.
- ``time_to_success``: the fraction of episodes solved by step t, for every t (not survivor-biased:
  a failure never counts as solved).

References:
    Agresti, "Categorical Data Analysis", 3rd ed., sec. 11.1 (McNemar's test); Davison & Hinkley,
    "Bootstrap Methods and their Application", 1997, sec. 3.8 (hierarchical data).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from ibvs_gym._checks import as_array, as_int


def _matrix(success: object, name: str) -> np.ndarray:
    a = as_array(success, name)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.size == 0 or not np.isin(a, (0.0, 1.0)).all():
        raise ValueError(f"{name} must be a (seeds, episodes) array of 0/1 outcomes, got shape {a.shape}")
    return a


def hierarchical_interval(
    success: object, reps: int = 10_000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, float]:
    """(mean success, low, high) over a (seeds, episodes) 0/1 matrix, by a two-stage bootstrap:
    resample the seeds, then the episodes within each drawn seed, and take the percentile interval of
    the overall mean.

    Resampling n 0/1 outcomes with replacement sums to a Binomial(n, p) draw, p the seed's own rate,
    so the second stage draws that count instead of n indices: the same bootstrap distribution
    exactly, written by hand because it is n times less work (10 000 x 5 seeds x 500 episodes would be
    25 M index draws per interval).
    """
    s = _matrix(success, "success")
    reps = as_int(reps, "reps", low=100, high=1_000_000)
    rng = np.random.default_rng(as_int(seed, "seed", low=0))
    k, n = s.shape
    rates = s.mean(axis=1)
    seeds = rng.integers(0, k, size=(reps, k))
    means = rng.binomial(n, rates[seeds]).sum(axis=1) / (k * n)
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(means, [alpha, 1 - alpha])
    return float(s.mean()), float(lo), float(hi)


def iqm_interval(
    per_seed: object, reps: int = 5000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, float]:
    """(interquartile mean, low, high) across seeds with a percentile-bootstrap interval, as rliable's
    ``get_interval_estimates(..., metrics.aggregate_iqm)`` computes it for one task (Agarwal et al.,
    NeurIPS 2021): the IQM is scipy's ``trim_mean(x, 0.25)``, exactly rliable's ``aggregate_iqm``.
    Vectorized over the replications by hand (one ``trim_mean`` call on all of them): rliable calls
    its metric once per replication, 3 s per interval at 5000 (a test checks the two agree).
    """
    x = as_array(per_seed, "per_seed").reshape(-1)
    if x.size == 0 or not np.isfinite(x).all():
        raise ValueError(f"per_seed must be finite scores, one per seed, got {x.size} values")
    reps = as_int(reps, "reps", low=100, high=1_000_000)
    rng = np.random.default_rng(as_int(seed, "seed", low=0))
    boot = stats.trim_mean(x[rng.integers(0, x.size, size=(reps, x.size))], 0.25, axis=1)
    alpha = (1 - confidence) / 2
    lo, hi = np.percentile(boot, [100 * alpha, 100 * (1 - alpha)])
    return float(stats.trim_mean(x, 0.25)), float(lo), float(hi)


def mcnemar(a: object, b: object, alternative: str = "two-sided") -> tuple[int, int, float]:
    """(n_ab, n_ba, p): episodes a solved and b did not, the reverse, and the exact McNemar p-value
    (the binomial test of n_ab among the n_ab + n_ba discordant pairs). ``a`` may be (seeds, episodes),
    each row paired with ``b`` (episodes,); the counts are then pooled over the rows.

    Args:
        alternative: ``"two-sided"`` (a and b differ), ``"greater"`` (a solves more than b: the one-sided
            test of a claim that a is ahead, whose p is large when a is behind) or ``"less"``.
    """
    if alternative not in ("two-sided", "greater", "less"):
        raise ValueError(f"alternative must be 'two-sided', 'greater' or 'less', got {alternative!r}")
    sa = _matrix(a, "a")
    sb = _matrix(b, "b")
    if sb.shape[0] != 1 or sb.shape[1] != sa.shape[1]:
        raise ValueError(f"b must hold one outcome per episode of a ({sa.shape[1]}), got shape {sb.shape}")
    sb = np.broadcast_to(sb, sa.shape)
    n_ab = int(((sa == 1) & (sb == 0)).sum())
    n_ba = int(((sa == 0) & (sb == 1)).sum())
    if n_ab + n_ba == 0:
        return 0, 0, 1.0
    return n_ab, n_ba, float(stats.binomtest(n_ab, n_ab + n_ba, 0.5, alternative=alternative).pvalue)


def per_seed_mcnemar(a: object, b: object, alternative: str = "greater") -> list[tuple[int, int, float]]:
    """``mcnemar`` of each row (training seed) of ``a`` (seeds, episodes) against ``b`` (episodes,) on its
    own. Each seed's episodes are paired with the baseline's; pooling the seeds would count each baseline
    episode once per seed (pseudo-replication), so a claim about an algorithm needs every seed's test."""
    return [mcnemar(row, b, alternative) for row in _matrix(a, "a")]


def per_seed_wilcoxon(a: object, b: object) -> list[tuple[float, float]]:
    """``wilcoxon_error`` of each row (training seed) of ``a`` (seeds, episodes) against ``b`` (episodes,),
    for the reason ``per_seed_mcnemar`` gives."""
    return [wilcoxon_error(row, b) for row in np.atleast_2d(as_array(a, "a"))]


def wilcoxon_error(a: object, b: object) -> tuple[float, float]:
    """(median of a - b, two-sided Wilcoxon signed-rank p) over paired finite errors; a (seeds,
    episodes) or (episodes,), b (episodes,). Pairs with a non-finite error are left out."""
    ea = np.atleast_2d(as_array(a, "a"))
    eb = as_array(b, "b").reshape(1, -1)
    if eb.shape[1] != ea.shape[1]:
        raise ValueError(f"b must hold one error per episode of a ({ea.shape[1]}), got {eb.shape[1]}")
    eb = np.broadcast_to(eb, ea.shape)
    keep = np.isfinite(ea) & np.isfinite(eb)
    d = ea[keep] - eb[keep]
    if d.size == 0 or not d.any():
        return 0.0 if d.size else math.nan, 1.0
    return float(np.median(d)), float(stats.wilcoxon(d).pvalue)


def time_to_success(steps: object, success: object, horizon: int) -> np.ndarray:
    """(horizon + 1,) fraction of episodes solved by step t = 0 .. horizon."""
    st = as_array(steps, "steps").reshape(-1)
    ok = as_array(success, "success").reshape(-1)
    if st.shape != ok.shape or st.size == 0:
        raise ValueError(f"steps and success must have the same non-empty shape, got {st.shape} and {ok.shape}")
    horizon = as_int(horizon, "horizon", low=1)
    solved = np.where(ok == 1, st, np.inf)
    return (solved[None, :] <= np.arange(horizon + 1)[:, None]).mean(axis=1)
