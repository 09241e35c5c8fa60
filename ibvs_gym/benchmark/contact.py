"""Part ``contact``: ImpedanceServo-v0, the vision-impedance law tuned per tier against the learners trained on it.

Every row runs the same test episodes of a tier (seeds ``EVAL_SEED_BASE + seed + i``), measured by
``contact_evaluation.evaluate_contact``. The law runs at the parameters tuned on each tier's own tuning episodes
(``ibvs_gym/data/tuned_impedance.json``); the learners are the shipped ones of ``checkpoints/ImpedanceServo-v0``
(trained on the four tiers mixed, one budget rule for each: ``CONTACT_BUDGET_STEPS`` env-steps a seed, 5 seeds).
A learner is *ahead* on a tier by the goal check's rule: its mean success over the seeds at least
``GOAL_MARGIN`` above the law's, and every seed ahead on its own with the one-sided exact McNemar p < ``GOAL_P``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ibvs_gym._io import git_commit, shipped_path, write_text
from ibvs_gym.benchmark.common import EVAL_SEED_BASE, episodes_csv, fmt, markdown, median, report_section
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.contact_evaluation import ContactEpisode, env_limits, evaluate_contact, tuned_table
from ibvs_gym.contact_evaluation import law as tuned_at

CONTACT_CHECKPOINTS = shipped_path("checkpoints", "ImpedanceServo-v0")
#: The learners' budget on the contact task: a step of the arm with its 500 Hz impedance costs about 600 of
#: PointServo's, so fewer env-steps a seed than the point tiers' rule (``learning.BUDGET_STEPS``), the same seeds.
CONTACT_BUDGET_STEPS = 1_000_000
#: The goal check's rule (``benchmark.goal``'s): 10 points ahead, every seed with one-sided p < 0.01.
GOAL_MARGIN = 0.10
GOAL_P = 0.01
VERSUS_HEADING = "## Learned against the tuned law"
VERSUS_HEADERS = [
    "tier",
    "learner",
    "seeds x episodes",
    "law success %",
    "learned mean success %",
    "difference (points)",
    "largest per-seed p",
    "time to stable contact, learned - law p50 (s)",
    "verdict",
]
REASONS = ("force_limit", "contact_lost", "joint_limit", "collision", "out_of_view", "truncated")


def contact_job(policy: Any, label: str, tier: str, episodes: int, seed: int) -> list[ContactEpisode]:
    """``evaluate_contact`` as a module-level job (the Runner's processes pickle it)."""
    return evaluate_contact(policy, label, tier, episodes, seed)


def _p50(xs: list[float]) -> float:
    """The median of the finite values (NaN if none)."""
    return median([x for x in xs if math.isfinite(x)])


def row_metrics(recs: list[ContactEpisode]) -> dict[str, Any]:
    """A row's numbers: success with its 95 % Wilson interval, and the medians of the module's metrics (the time
    to stable contact over the successes, the others over every episode that has them), failures by reason."""
    from ibvs_gym.evaluation import wilson

    n, ok = len(recs), sum(r.success for r in recs)
    lo, hi = wilson(ok, n)
    return {
        "success": ok / n,
        "wilson": (lo, hi),
        "time_to_contact": _p50([r.time_to_contact for r in recs]),
        "time_to_stable": _p50([r.time_to_stable for r in recs]),
        "force_rms_error": _p50([r.force_rms_error for r in recs]),
        "peak_force": _p50([r.peak_force for r in recs]),
        "peak_force_max": max(r.peak_force for r in recs),
        "final_position_error_mm": _p50([r.final_position_error_mm for r in recs]),
        "failures": {k: sum(r.outcome == k for r in recs) for k in REASONS},
    }


def versus(law: list[ContactEpisode], seeds: list[list[ContactEpisode]]) -> dict[str, Any]:
    """A learner's seeds against the law on the same episodes: mean success, the difference, each seed's one-sided
    McNemar p (the learner ahead), the median paired difference of the time to stable contact over the episodes
    both solved, and the goal rule's verdict."""
    from ibvs_gym.stats import per_seed_mcnemar

    base = np.array([r.success for r in law], dtype=float)
    runs = np.array([[r.success for r in s] for s in seeds], dtype=float)
    ps = [p for _, _, p in per_seed_mcnemar(runs, base, "greater")]
    mean = float(runs.mean())
    diffs = [a.time_to_stable - b.time_to_stable for s in seeds for a, b in zip(s, law, strict=True)
             if a.success and b.success]  # fmt: skip
    ahead = mean - float(base.mean()) >= GOAL_MARGIN and all(p < GOAL_P for p in ps)
    return {"mean": mean, "law": float(base.mean()), "ps": ps, "stable_diff": _p50(diffs), "ahead": ahead}


def contact_part(episodes: int, seed: int, out: Path, checkpoints: Path | None, runner: Runner | None = None) -> str:
    """The contact part's report (``out/contact/report.md``, with ``episodes.csv``): the law and each learner's
    seeds on every tier, and the learned-against-law table with its verdicts."""
    from ibvs_gym.benchmark.learning import budget_check
    from ibvs_gym.envs.impedance_task import TIERS
    from ibvs_gym.rl.shipped import load_policies, read_manifest

    table = tuned_table()
    learned = {} if checkpoints is None or not (checkpoints / "manifest.json").exists() else load_policies(checkpoints)
    jobs: list[tuple[str, str, Any]] = []  # (tier, row, policy)
    limits = env_limits()
    for tier in TIERS:
        jobs.append((tier, "vision-impedance law (tuned)", tuned_at(limits, **table["tiers"][tier]["params"])))
        for algo, runs in learned.items():
            jobs += [(tier, f"{algo} seed {s}", p) for s, p in runs]
    base = EVAL_SEED_BASE + seed
    done = (runner or Runner()).map(
        contact_job,
        [(policy, label, tier, episodes, base) for tier, label, policy in jobs],
        "contact part",
        [f"{tier} {label}" for tier, label, _ in jobs],
    )
    by = {(tier, label): recs for (tier, label, _), recs in zip(jobs, done, strict=True)}
    rows, records = [], [r for recs in done for r in recs]
    for (tier, label), recs in by.items():
        m = row_metrics(recs)
        lo, hi = m["wilson"]
        rows.append(
            [
                tier,
                label,
                f"{100 * m['success']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]",
                fmt(m["time_to_contact"], ".2f"),
                fmt(m["time_to_stable"], ".2f"),
                fmt(m["force_rms_error"], ".2f"),
                f"{fmt(m['peak_force'], '.1f')} / {fmt(m['peak_force_max'], '.1f')}",
                fmt(m["final_position_error_mm"], ".2f"),
                *[str(m["failures"][k]) for k in REASONS],
            ]
        )
    head = ["tier", "policy", "success % [95 % Wilson]", "time to contact p50 (s)", "time to stable contact p50 (s)",
            "force RMS error p50 (N)", "peak force p50 / max (N)", "final position error p50 (mm)",
            *REASONS]  # fmt: skip
    vs_rows = []
    for tier in TIERS:
        law = by[(tier, "vision-impedance law (tuned)")]
        for algo, runs in learned.items():
            v = versus(law, [by[(tier, f"{algo} seed {s}")] for s, _ in runs])
            vs_rows.append(
                [
                    tier,
                    algo,
                    f"{len(runs)} x {episodes}",
                    f"{100 * v['law']:.1f}",
                    f"{100 * v['mean']:.1f}",
                    f"{100 * (v['mean'] - v['law']):+.1f}",
                    fmt(max(v["ps"]), ".3g"),
                    fmt(v["stable_diff"], "+.2f"),
                    "ahead" if v["ahead"] else "not ahead",
                ]
            )
    params = [
        [tier, ", ".join(f"{k} {v:g}" for k, v in table["tiers"][tier]["params"].items()),
         f"{100 * table['tiers'][tier]['success']:.1f}", f"{table['tiers'][tier]['steps_mean']:.1f}"]
        for tier in TIERS
    ]  # fmt: skip
    lines = [
        "# Vision-impedance control on the MuJoCo arm (ImpedanceServo-v0)",
        "",
        f"{episodes} episodes per row, seeds {base} + i (the same starts for every policy of a tier). The "
        f"vision-impedance law runs at the parameters tuned on each tier ({table['episodes']} tuning episodes, seeds "
        f"{table['seed']} + i; `{table['command']}` at {table['commit']}; rule: {table['selection']}):",
        "",
        markdown(["tier", "tuned parameters", "tuning success %", "tuning mean steps"], params),
        "",
        markdown(head, rows),
        "",
    ]
    if vs_rows:
        lines += [
            VERSUS_HEADING,
            "",
            f"Generated by the contact part at commit {git_commit()} ({episodes} test episodes per tier and "
            "policy). "
            f"Ahead: the mean success over the seeds at least {100 * GOAL_MARGIN:.0f} points above the law's, and "
            f"every seed ahead on its own (one-sided exact McNemar p < {GOAL_P}; the largest p is shown). The time "
            "difference is the median over the episodes both solved of the learner's time to stable contact less "
            "the law's (negative: the learner is faster).",
            "",
            markdown(VERSUS_HEADERS, vs_rows),
            "",
            budget_check(read_manifest(checkpoints), CONTACT_BUDGET_STEPS, "ImpedanceServo-v0's learners")
            if checkpoints is not None
            else "",
            "",
            learning_table(checkpoints, out) if checkpoints is not None else "",
        ]
    report = "\n".join(lines).rstrip() + "\n"
    (out / "contact").mkdir(parents=True, exist_ok=True)
    write_text(out / "contact" / "episodes.csv", episodes_csv(records))
    write_text(out / "contact" / "report.md", report)
    return report


def learning_table(checkpoints: Path, out: Path) -> str:
    """The shipped learners' validation rows (their ``learning_curve.csv``: success on the validation tier's
    episodes, next to the law tuned on it), the mean and range over the seeds at each evaluation, and their plot
    (``out/contact/plots/learning_curve.png``)."""
    from ibvs_gym.benchmark.learning import read_curves, validation_rows
    from ibvs_gym.report import learning_curves
    from ibvs_gym.rl.shipped import read_manifest

    curves, tiers = read_curves([(checkpoints, e) for e in read_manifest(checkpoints)])
    rows = validation_rows(curves, tiers, wall=False)
    learning_curves(curves, out / "contact" / "plots" / "learning_curve.png")
    head = ["learner", "validation tier", "env-steps", "validation success % (mean of seeds)", "worst seed",
            "best seed", "the law tuned on the tier, same episodes %"]  # fmt: skip
    return "The learners' validation during training (`learning_curve.csv` of each shipped seed):\n\n" + markdown(
        head, rows
    )


def contact_versus(report: str) -> str:
    """The part's learned-against-law section as a report of its own (the README's ``contact_summary`` block), or ""
    when the part ran no learned policy."""
    body = report_section(report, VERSUS_HEADING)
    if not body:
        return ""
    return (
        "# Learned against the tuned vision-impedance law\n\n"
        "ImpedanceServo-v0's shipped learners against the law tuned on each tier, on the same test episodes (the "
        f"vision-impedance page gives every row):\n\n{body}\n"
    )


__all__ = [
    "CONTACT_BUDGET_STEPS",
    "CONTACT_CHECKPOINTS",
    "contact_job",
    "contact_part",
    "contact_versus",
    "row_metrics",
    "versus",
]
