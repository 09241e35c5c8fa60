"""Statistics of paired episodes: hierarchical bootstrap, paired tests, time-to-success curves.

Every policy of the benchmark is evaluated on the same episodes (episode i of a tier has seed
``base + i`` for every policy), and a learned algorithm has several training seeds. So:

- ``hierarchical_interval``: the success rate of a learned algorithm with a 95 % interval that
  includes both sources of variation, a two-stage bootstrap (resample training seeds, then episodes
  within each resampled seed); with one seed it is the episode bootstrap.
- ``mcnemar``: the exact McNemar test of two success vectors on the same episodes (a binomial test on
  the discordant pairs); a learned algorithm's seeds are stacked, each (seed, episode) paired with
  the analytic policy's result on that episode.
- ``wilcoxon_error``: the Wilcoxon signed-rank test of paired final errors (scipy), for the claim
  that one policy ends closer to the goal than another.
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
    """(mean success, low, high) over a (seeds, episodes) 0/1 matrix, by a two-stage bootstrap."""
    s = _matrix(success, "success")
    reps = as_int(reps, "reps", low=100, high=100_000)  # the index array is reps x seeds x episodes
    rng = np.random.default_rng(as_int(seed, "seed", low=0))
    k, n = s.shape
    seeds = rng.integers(0, k, size=(reps, k))
    episodes = rng.integers(0, n, size=(reps, k, n))
    means = s[seeds[..., None], episodes].mean(axis=(1, 2))
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(means, [alpha, 1 - alpha])
    return float(s.mean()), float(lo), float(hi)


def mcnemar(a: object, b: object) -> tuple[int, int, float]:
    """(n_ab, n_ba, p): episodes a solved and b did not, the reverse, and the exact two-sided McNemar
    p-value. ``a`` may be (seeds, episodes), each row paired with ``b`` (episodes,)."""
    sa = _matrix(a, "a")
    sb = _matrix(b, "b")
    if sb.shape[0] != 1 or sb.shape[1] != sa.shape[1]:
        raise ValueError(f"b must hold one outcome per episode of a ({sa.shape[1]}), got shape {sb.shape}")
    sb = np.broadcast_to(sb, sa.shape)
    n_ab = int(((sa == 1) & (sb == 0)).sum())
    n_ba = int(((sa == 0) & (sb == 1)).sum())
    if n_ab + n_ba == 0:
        return 0, 0, 1.0
    return n_ab, n_ba, float(stats.binomtest(n_ab, n_ab + n_ba, 0.5).pvalue)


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
