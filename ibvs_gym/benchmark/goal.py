"""The goal check: learned against the best tuned baseline of each goal tier, by paired tests per seed."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ibvs_gym.benchmark.common import fmt
from ibvs_gym.envs.scenarios import SEPARATING_TIERS
from ibvs_gym.evaluation import wilson
from ibvs_gym.stats import hierarchical_interval, iqm_interval, per_seed_mcnemar, per_seed_wilcoxon

#: The goal check's tiers: nominal (time to success) and the separating tiers (success).
GOAL_TIERS = ("nominal", *SEPARATING_TIERS)


def learned_success(S: np.ndarray) -> tuple[float, str]:
    """The mean success of a learned algorithm's (seeds, episodes) 0/1 matrix and its table cell: the
    hierarchical-bootstrap interval (marked degenerate when it has no spread: every seed solved all or
    none of its episodes), the Wilson interval of the pooled episodes, and the IQM over seeds."""
    mean, lo, hi = hierarchical_interval(S)
    iqm, _, _ = iqm_interval(S.mean(axis=1))
    w_lo, w_hi = wilson(int(S.sum()), S.size)
    degenerate = " (degenerate)" if lo == hi else ""
    return mean, (
        f"{100 * mean:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]{degenerate}, pooled Wilson "
        f"[{100 * w_lo:.1f}, {100 * w_hi:.1f}], IQM {100 * iqm:.1f}"
    )


#: The goal check's rule, in words (the report and the README print it with the verdicts).
GOAL_RULE = (
    "per learned algorithm and goal tier, against the best tuned analytic baseline of the tier, chosen by "
    "the tuning's own rule on the tuning episodes (max success, then min mean steps; never on the test "
    "episodes it is then compared on) and evaluated on the same test episodes as the learned policy. On each "
    "separating tier: at least 10 points more success (mean over training seeds), and for every training "
    "seed on its own an exact one-sided McNemar test that the learned policy solves more episodes than the "
    "baseline, p < 0.01 (each seed paired with the baseline's episodes; pooling the seeds would count each "
    "baseline episode once per seed), on at least 500 episodes. On nominal: success within 1 point and the "
    "time to success p50 within 20 % of the baseline's. Everywhere: a median final pixel error at most twice "
    "the baseline's. The error rule applies on nominal too, where deadbeat-tuned laws stop at about 0 px: a "
    "policy that stops as soon as every point is within the 2 px tolerance cannot meet it there (the rule "
    "is kept as it was stated before the results, not relaxed after them)"
)


@dataclass
class GoalResult:
    """One learned algorithm against the best tuned baseline of one goal tier (``goal_check``)."""

    algo: str
    tier: str
    baseline: str  # the row name of the baseline, chosen on the tuning episodes
    met: bool
    success: float  # learned, mean over seeds and episodes (test)
    baseline_success: float
    t50: float  # time to success p50 (steps), learned and baseline
    baseline_t50: float
    error: float  # median final pixel error, learned and baseline
    baseline_error: float
    line: str  # the report's bullet


def pick_baseline(tier: str, tuned: list[str], tuning: dict[tuple[str, str], tuple[float, float]]) -> str:
    """The best of the tuned rows on a tier by the tuning's rule on the tuning episodes (max success, then
    min mean steps; ties: the first row)."""
    return max(tuned, key=lambda n: (tuning[(tier, n)][0], -tuning[(tier, n)][1]))


def tuning_scores(tuned: list[str], tiers: list[str]) -> dict[tuple[str, str], tuple[float, float]]:
    """{(tier, row name): (success, mean steps)} on the tuning episodes (``baselines.tuned_score``)."""
    from ibvs_gym.baselines import tuned_score

    out = {}
    for tier in tiers:
        for label in tuned:
            r = tuned_score(label.rsplit(" (", 1)[0], tier)
            out[(tier, label)] = (r["success"], r["steps_mean"])
    return out


def goal_check(
    best: dict[tuple[str, str], tuple[float, float, float]],
    outcomes: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]],
    tuned: list[str],
    learned: list[str],
    tiers: list[str],
    tuning: dict[tuple[str, str], tuple[float, float]] | None = None,
    goal_tiers: tuple[str, ...] = GOAL_TIERS,
) -> tuple[str, list[GoalResult]]:
    """The project's goal (``GOAL_RULE``) from paired tests: the markdown and one ``GoalResult`` per
    (learned algorithm, goal tier). ``best`` maps (tier, row) to (mean success, median final error, time
    to success p50), ``outcomes`` to the (seeds, episodes) success and error matrices (and the
    time-to-success curve); ``tuning`` to the (success, mean steps) of the tuned rows on the tuning
    episodes (default: the tuned table's). ``goal_tiers``: where to check (nominal's rule on nominal, the
    separating tiers' everywhere else); a learned algorithm absent from a tier is skipped there."""
    goal_tiers = [t for t in goal_tiers if t in tiers]
    if not learned or not goal_tiers:
        return "Goal check: no learned policies evaluated.", []
    tuning = tuning_scores(tuned, goal_tiers) if tuning is None else tuning
    lines = [f"**Goal check**: {GOAL_RULE}.", ""]
    results = []
    for algo in learned:
        for tier in goal_tiers:
            if (tier, algo) not in best:
                continue
            need = -1.0 if tier == "nominal" else 10.0
            top = pick_baseline(tier, tuned, tuning)
            (s_l, e_l, t_l), (s_i, e_i, t_i) = best[(tier, algo)], best[(tier, top)]
            S_l, E_l, _ = outcomes[(tier, algo)]
            S_i, E_i, _ = outcomes[(tier, top)]
            tests = per_seed_mcnemar(S_l, S_i[0], alternative="greater")
            n_li, n_il = sum(t[0] for t in tests), sum(t[1] for t in tests)
            p = max(t[2] for t in tests)  # the weakest seed's one-sided test
            behind = sum(t[0] < t[1] for t in tests)
            errors = per_seed_wilcoxon(E_l, E_i[0])
            p_err = max(w[1] for w in errors)
            d_lo, d_hi = min(w[0] for w in errors), max(w[0] for w in errors)
            few = need > 0 and S_l.shape[1] < 500
            gap = 100 * (s_l - s_i)
            err_ok = not math.isfinite(e_i) or e_l <= 2 * e_i
            if need < 0:
                ok = gap >= need and err_ok and math.isfinite(t_l) and t_l <= 1.2 * t_i
                want = "within 1 point, time to success within 20 %, final error at most 2x"
            else:
                ok = gap >= need and p < 0.01 and err_ok and not few
                short = f"; only {S_l.shape[1]} episodes, fewer than the 500 the goal asks" if few else ""
                want = f">= {need:.0f} points above, one-sided McNemar p < 0.01 each seed, final error <= 2x{short}"
            r_i = tuning[(tier, top)]
            line = (
                f"- {algo}, {tier}: {100 * s_l:.1f} % vs {top} {100 * s_i:.1f} % ({gap:+.1f} points; the baseline "
                f"chosen on the tuning episodes, where it solved {100 * r_i[0]:.1f} % in {r_i[1]:.1f} mean steps); "
                f"solved by one only: {n_li} vs {n_il} over {S_l.shape[0]} seeds x {S_l.shape[1]} episodes, "
                f"{behind} seed(s) behind the baseline, one-sided McNemar p of the weakest seed = {p:.2g}; time to "
                f"success p50 {fmt(t_l, '.0f')} vs {fmt(t_i, '.0f')} steps; final error {e_l:.2f} vs {e_i:.2f} px "
                f"(paired median difference per seed {d_lo:+.2f} .. {d_hi:+.2f}, Wilcoxon p of the weakest seed = "
                f"{p_err:.2g}); goal {want}: **{'met' if ok else 'not met'}**"
            )
            lines.append(line)
            results.append(GoalResult(algo, tier, top, bool(ok), s_l, s_i, t_l, t_i, e_l, e_i, line))
    return "\n".join(lines), results


def summary_report(results: list[GoalResult], commit: str) -> str:
    """The result in brief, per goal tier: which learned algorithms meet the goal and the best tuned
    baseline's and the best learned algorithm's numbers (all from ``goal_check``'s results)."""
    if not results:
        return "# The result in brief\n\nNo learned policies were evaluated on the goal tiers.\n"
    lines = [
        "# The result in brief",
        "",
        f"Generated by `make benchmark` at commit {commit} from the goal check (rule and tests: the "
        "benchmark's documentation page); test episodes, the baselines tuned on tuning episodes of their own.",
        "",
    ]
    for tier in dict.fromkeys(r.tier for r in results):
        rows = [r for r in results if r.tier == tier]
        met = [r.algo for r in rows if r.met]
        top = max(rows, key=lambda r: (r.success, -r.t50 if math.isfinite(r.t50) else -math.inf))
        base = rows[0]
        verdict = f"met by {', '.join(met)}" if met else "met by no learned algorithm"
        lines.append(
            f"- **{tier}**: goal {verdict}. Best tuned baseline {base.baseline}: {100 * base.baseline_success:.1f} %, "
            f"time to success p50 {fmt(base.baseline_t50, '.0f')} steps, final error {base.baseline_error:.2f} px; "
            f"best learned {top.algo}: {100 * top.success:.1f} %, {fmt(top.t50, '.0f')} steps, {top.error:.2f} px."
        )
    return "\n".join(lines) + "\n"
