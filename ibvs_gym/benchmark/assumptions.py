"""Part ``assumptions``: where the analytic laws' assumptions break (``envs.scenarios.ASSUMPTION_TIERS``).

Each tier breaks one assumption the analytic laws are built on (a planar target, known intrinsics and lens,
points that stay visible, correct correspondences, a static target, a first-order plant) or the combination
that breaks the best of them. Every env baseline runs at the gains tuned for the tier
(``agents/tune_baselines.py``), the do-nothing reference beside them, the shipped learned policies trained
on the separating tiers zero-shot (the strongest shipped ones off nominal: the command line leaves out those
trained on nominal alone, which the env part evaluates), and those trained on these tiers
(``checkpoints/PointServo-v0/assumptions``, ``configs/ppo_assumptions.yaml`` and the others), a learner
trained on one tier alone on that tier only (``specialists``); on the cube's eight points the learned
policies have no input and are not run. The goal check is the separating tiers' rule
(``goal.GOAL_RULE``) on every tier; a verdict per tier comes with the table that supports it.
"""

from __future__ import annotations

import json
from pathlib import Path

from ibvs_gym._io import git_commit, write_text
from ibvs_gym.benchmark.common import EVAL_SEED_BASE, episodes_csv, markdown
from ibvs_gym.benchmark.goal import goal_check, pick_baseline, tuning_scores
from ibvs_gym.benchmark.point_env import Learned, aggregate, analytic_rows, evaluate_rows
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.envs.scenarios import ASSUMPTION_TIERS, get_tier

#: The moving target's best law (the tuned tracking tiers' first), in the severity curves at its gain tuned on
#: the noise-free `tracking` tier.
TRACKING_LAW = "IBVS tracking integral"

#: A tier leaves room for the goal (+10 points) when its best tuned law solves less than this fraction of its
#: tuning episodes (the rule that chose the env part's separating tiers).
SEPARATES = 0.9

#: What each tier breaks, as the report's table says it.
BROKEN = {
    "relief_noisy": "planar target (4 points off the plane by +-8 cm)",
    "cube_noisy": "planar target (the 8 corners of a cube)",
    "miscalibrated_noisy": "known intrinsics and lens (25 % error, radial distortion)",
    "occluded_noisy": "points stay visible (an occluder, in bursts)",
    "mismatched_noisy": "correct correspondences (5 % wrong per point and step)",
    "tracking_noisy": "static target (it moves, seen through the noisy sensor)",
    "sluggish_noisy": "first-order plant (3 steps of latency, acceleration limits)",
    "relief_miscalibrated_noisy": "planar target and known intrinsics together",
}


def specialists(learned: Learned, trained: dict[str, set[str]]) -> dict[str, set[str]]:
    """{algorithm: its one tier} of the learned algorithms whose config trained on a single tier: the
    assumptions part runs them on that tier only (their zero-shot results elsewhere answer no question
    the part asks, and cost the full suite its time)."""
    return {a: set(trained[a]) for a in learned if len(trained.get(a, ())) == 1}


def assumptions_part(
    episodes: int,
    seed: int,
    out: Path,
    learned: Learned,
    tiers: list[str] | None = None,
    runner: Runner | None = None,
    severity_episodes: int = 0,
    trained: dict[str, set[str]] | None = None,
    goal_episodes: int = 500,
) -> tuple[str, str]:
    """The tuned baselines, the zero action and the learned policies on the assumption tiers (or ``tiers``):
    ``episodes`` paired test episodes each; with ``severity_episodes``, the severity curves of the
    assumptions that one env argument sets (``robustness.SEVERITY_AXES``, on nominal's starts, the robustness
    part's policies); writes assumptions/report.md, summary.md (the answer per assumption and the goal's
    verdicts, for the README's intro), episodes.csv, goal.json and the plots; returns the report and the
    summary. ``trained``: the tiers each learned algorithm trained on (``common.trained_tiers``), to mark its
    results zero-shot or not. The tiers whose best tuned law solves less than SEPARATES of its tuning
    episodes get ``goal_episodes`` (at least ``episodes``)."""
    from ibvs_gym.baselines import TUNED_PATH, benchmarked, has_tuned
    from ibvs_gym.report import time_to_success_curves

    tiers = list(ASSUMPTION_TIERS) if tiers is None else tiers
    missing = [t for t in tiers if not any(has_tuned(n, t) for n in benchmarked())]
    if missing:  # no verdict rests on untuned baselines
        raise ValueError(
            f"the assumptions part: no tuned gains for {', '.join(missing)} in {TUNED_PATH.name}; run "
            f"`agents/tune_baselines.py --tiers {','.join(missing)}` first"
        )
    rows = analytic_rows(tiers, PointServoVectorEnv(1), untuned=False)
    tuned = [n for n in rows.labels[tiers[0]] if n.endswith("(tuned)") and all(n in rows.labels[t] for t in tiers)]
    scores = tuning_scores(tuned, tiers)
    # where the best tuned law stays below SEPARATES on its tuning episodes, a learner can be 10 points ahead:
    # those tiers get the goal's episodes (the rule that chose the env part's separating tiers)
    open_tiers = [t for t in tiers if scores[(t, pick_baseline(t, tuned, scores))][0] < SEPARATES]
    count = {t: max(episodes, goal_episodes) if t in open_tiers else episodes for t in tiers}
    # a learner trained on one tier alone (a specialist: the imitations of a tier's best law, the recurrent
    # policy of the moving target) runs there only; the others run on every tier, zero-shot where untrained
    only = specialists(learned, trained or {})
    records, _ = evaluate_rows(
        rows, learned, tiers, count, seed, runner or Runner(), desc="assumptions part", only=only
    )
    tables = aggregate(records, rows.labels, learned, tiers)
    goal, results = goal_check(tables.best, tables.outcomes, tuned, list(learned), tiers, scores, tuple(tiers))
    answer = []
    for tier in tiers:
        top = pick_baseline(tier, tuned, scores)  # chosen on the tuning episodes, as the goal check does
        best_test = max(tuned, key=lambda n: tables.best[(tier, n)][0])
        fits = [a for a in learned if (tier, a) in tables.best]
        best_learned = max(fits, key=lambda a: tables.best[(tier, a)][0]) if fits else None
        how = (
            ""
            if best_learned is None
            else (" (trained on it)" if tier in (trained or {}).get(best_learned, ()) else " (zero-shot)")
        )
        hybrid = tables.best.get((tier, "2.5D hybrid (tuned)"))
        answer.append(
            [
                tier,
                BROKEN.get(tier, "-"),
                f"{top} {100 * tables.best[(tier, top)][0]:.1f}",
                f"{best_test} {100 * tables.best[(tier, best_test)][0]:.1f}",
                "-" if hybrid is None else f"{100 * hybrid[0]:.1f}",
                "not run (another target size)"
                if best_learned is None
                else f"{best_learned}{how} {100 * tables.best[(tier, best_learned)][0]:.1f}",
            ]
        )
    answer_table = markdown(
        [
            "tier",
            "assumption broken",
            "best tuned analytic, chosen on tuning episodes: success %",
            "best tuned analytic on these test episodes: success %",
            "2.5D hybrid %",
            "best learned (mean over seeds) %",
        ],
        answer,
    )
    main_table = markdown(
        ["tier", "policy", "success % [95% CI]", "solved by step 25 / 50 / 100 (%)", "time to success p50",
         "final px error p50 / p95", "max depth / start", "path / straight", "effort", "failures"],
        tables.rows,
    )  # fmt: skip
    severity = ""
    if severity_episodes:
        from ibvs_gym.baselines import tuned_policy
        from ibvs_gym.benchmark.robust import SEVERITY_ANALYTIC, curve_sections, robust_policies
        from ibvs_gym.robustness import SEVERITY_AXES, sweep

        generalists = {a: seeds for a, seeds in learned.items() if a not in only}  # the specialists' one tier
        policies = robust_policies(generalists, SEVERITY_ANALYTIC)
        # the moving target's axis has its own best law: the tracking law at its gain tuned on `tracking`
        policies[f"{TRACKING_LAW} (tuned on tracking)"] = tuned_policy(TRACKING_LAW, PointServoVectorEnv(1), "tracking")
        results_by_axis = sweep(policies, severity_episodes,
                                EVAL_SEED_BASE + seed,
                                list(SEVERITY_AXES), live_only=True, run=(runner or Runner()).map,
                                desc="assumptions part, severity")  # fmt: skip
        sections = curve_sections(results_by_axis, out / "assumptions" / "plots")
        severity = (
            f"## Severity curves\n\n{severity_episodes} episodes per level and policy on the nominal tier's starts "
            "(the same at every level; the moving target's on the tracking tier's, which are nominal's with the "
            "target moving), one assumption broken at a time with every noise at zero; the policies of the "
            f"robustness curves, 2.5D hybrid (the analytic ones at their gains tuned on noisy) and {TRACKING_LAW} "
            "at its gain tuned on tracking, and each learned algorithm's first seed. Plots: "
            "`assumptions/plots/<axis>.png`.\n\n" + "\n".join(s_.replace("## ", "### ", 1) for s_ in sections)
        )
    report = (
        f"# Where the analytic laws' assumptions break\n\ncommit {git_commit()}, `agents/benchmark.py --parts "
        f"assumptions --episodes {episodes} --seed {seed}`; {episodes} paired test episodes per tier and policy "
        f"({max(episodes, goal_episodes)} on {', '.join(open_tiers) or 'none'}: the tiers whose best tuned law "
        f"solves less than {100 * SEPARATES:.0f} % of its tuning episodes, where the goal's +10 points can be "
        "reached) "
        f"(seeds {EVAL_SEED_BASE + seed} + i), 250-step limit, success when every point is within 2 px (on the "
        "tracking tier: at the last step). Every tier adds one broken assumption to the noisy sensor (pixel noise "
        "1 px, depth bias +-20 %, depth noise 2 %, intrinsics +-5 %, one step of latency, 2 % dropout), whose "
        "desired depths are measured by the same biased sensor (`envs.scenarios.ASSUMPTION_TIERS`). The analytic "
        "baselines at the gains tuned for each tier (`agents/tune_baselines.py`); the learned policies: "
        + "; ".join(
            f"{a} trained on {', '.join(sorted((trained or {}).get(a, ()))) or 'unknown tiers'}" for a in learned
        )
        + " (zero-shot elsewhere"
        + (
            f"; {', '.join(sorted(only))}, trained on one tier alone, run on that tier only and are left out of the "
            "severity curves"
            if only
            else ""
        )
        + "). Statistics as in the env part.\n\n"
        f"{answer_table}\n\n{main_table}\n\n{goal}\n\nPlots in `assumptions/plots/`: "
        "time_to_success_*.png (none for a tracking tier, judged at its last step).\n"
        + (f"\n{severity}" if severity else "")
    )
    verdicts = (
        "; ".join(f"{r.tier}: {r.algo} {'meets' if r.met else 'does not meet'} it" for r in results if r.met)
        or "no learned policy meets it on any of these tiers"
    )
    # the learners tried on these tiers (trained on one of them at least), with the one budget rule they keep
    from ibvs_gym.benchmark.learning import BUDGET_SEEDS, BUDGET_STEPS

    tried = [a for a in learned if set((trained or {}).get(a, ())) & set(ASSUMPTION_TIERS)]
    budget = (
        f" The learners trained on these tiers: {', '.join(tried)}; each by one budget rule, {BUDGET_SEEDS} seeds "
        f"of {BUDGET_STEPS:,} env-steps (the training page's learning table checks it); the others zero-shot."
        if tried
        else " No learner was trained on these tiers; the learned rows are zero-shot."
    )
    summary = (
        f"# Where the assumptions break, in brief\n\nGenerated by the benchmark's assumptions part at commit "
        f"{git_commit()} ({episodes} test episodes per tier and policy, {max(episodes, goal_episodes)} on "
        f"{', '.join(open_tiers) or 'none'}, where the best tuned law leaves room; the baselines tuned per tier on "
        f"tuning episodes of their own). The goal (+10 points over the best tuned baseline, every seed ahead, "
        f"one-sided p < 0.01 on at least 500 episodes): {verdicts}.{budget}\n\n{answer_table}\n"
    )
    print(report, flush=True)  # before anything is written: a failed write loses no result
    write_text(out / "assumptions" / "report.md", report)
    write_text(out / "assumptions" / "summary.md", summary)
    write_text(out / "assumptions" / "episodes.csv", episodes_csv(records))
    write_text(out / "assumptions" / "goal.json", json.dumps([vars(r) for r in results], indent=1) + "\n")
    (out / "assumptions" / "plots").mkdir(parents=True, exist_ok=True)
    # a tracking tier's episodes never end on success (it is judged at the last step): no time to success
    for tier in [t for t in tiers if not get_tier(t).tracking]:
        shown = dict.fromkeys([pick_baseline(tier, tuned, scores), "IBVS current (tuned)", *learned])
        curves = {n: tables.outcomes[(tier, n)][2] for n in shown if (tier, n) in tables.outcomes}
        time_to_success_curves(curves, tier, out / "assumptions" / "plots" / f"time_to_success_{tier}.png")
    return report, summary
