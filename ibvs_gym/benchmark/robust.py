"""Part 3, ``robustness``: success against one noise source's level at a time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ibvs_gym._io import git_commit, write_text
from ibvs_gym.baselines import tuned_policy
from ibvs_gym.benchmark.common import EVAL_SEED_BASE, fmt, markdown
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.envs import PointServoVectorEnv

#: The analytic policies of the robustness curves, at their gains tuned on the ``noisy`` tier (whose
#: noise the axes span); the learned ones enter with their first training seed.
ROBUST_ANALYTIC = ("IBVS current", "IBVS mean", "IBVS mpj", "PBVS camera")


#: The severity curves' (the assumptions part's): the robustness curves' laws and 2.5D hybrid, the best tuned
#: law of most assumption tiers and the one whose homography a target's relief breaks.
SEVERITY_ANALYTIC = (*ROBUST_ANALYTIC, "2.5D hybrid")


def robust_policies(
    learned: dict[str, list[tuple[int, object]]], analytic: tuple[str, ...] = ROBUST_ANALYTIC
) -> dict[str, object]:
    """The curves' policies: the ``analytic`` laws at their gains tuned on ``noisy``, each learned algorithm's
    first seed."""
    template = PointServoVectorEnv(1)
    policies: dict[str, object] = {f"{n} (tuned on noisy)": tuned_policy(n, template, "noisy") for n in analytic}
    policies.update({f"{algo} seed {seeds[0][0]}": seeds[0][1] for algo, seeds in learned.items()})
    return policies


def curve_sections(results: dict, plots: Path) -> list[str]:
    """One markdown section (success % / median steps to success / median final error per level) and one plot per
    axis of ``sweep``'s results. An axis on a tracking tier has no time to success (its episodes are judged at
    their last step): "-" there."""
    from ibvs_gym.envs.scenarios import get_tier
    from ibvs_gym.report import robustness_curves
    from ibvs_gym.robustness import ALL_AXES, curve, steps_to_success

    sections = []
    for name, per_policy in results.items():
        axis = ALL_AXES[name]
        timed = not (axis.tier is not None and get_tier(axis.tier).tracking)
        curves = {p: curve(levels) for p, levels in per_policy.items()}
        steps = {p: steps_to_success(lv) if timed else np.full(len(lv), np.nan) for p, lv in per_policy.items()}
        rows = [[p, *(f"{100 * s_:.0f} / {fmt(t_, '.0f')} / {fmt(e_, '.2f')}"
                      for s_, t_, e_ in zip(success, steps[p], error, strict=True))]
                for p, (success, error) in curves.items()]  # fmt: skip
        table = markdown(["policy", *(f"{axis.kwarg} = {lv:g}" for lv in axis.levels)], rows)
        what = "median steps to success" if timed else "- (judged at the last step)"
        sections.append(f"## {axis.label}\n\nsuccess % / {what} / median final px error per level:\n\n{table}\n")
        robustness_curves(curves, axis.levels, axis.label, plots / f"{name}.png", steps if timed else None)
    return sections


def robustness_part(
    episodes: int, seed: int, out: Path, learned: dict[str, list[tuple[int, object]]], runner: Runner | None = None
) -> str:
    """Success and final error against one noise level at a time (``ibvs_gym.robustness``), on the
    nominal tier's start poses; returns the markdown report, plots in robustness/plots/*.png."""
    from ibvs_gym.robustness import sweep

    policies = robust_policies(learned)
    # all of them stateless (no continuous start among the analytic ones): act on running rows only
    results = sweep(policies, episodes, EVAL_SEED_BASE + seed, live_only=True, run=(runner or Runner()).map)
    sections = curve_sections(results, out / "robustness" / "plots")
    report = (
        f"# Robustness curves\n\ncommit {git_commit()}: {episodes} episodes per level and policy on the nominal "
        f"tier's start poses (seeds {EVAL_SEED_BASE + seed} + i, the same at every level), one noise varied at a "
        f"time with every other at zero (`ibvs_gym.robustness`); the analytic policies at their gains tuned on the "
        f"noisy tier, the learned ones at their first training seed. Plots: `robustness/plots/*.png`; the "
        f"rotation axis is `env/plots/success_vs_rotation.png`.\n\n" + "\n".join(sections)
    )
    print(report, flush=True)
    write_text(out / "robustness" / "report.md", report)
    return report
