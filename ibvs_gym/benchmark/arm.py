"""Part 4, ``arm``: the MuJoCo arm envs."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from ibvs_gym._io import shipped_path, write_text
from ibvs_gym.baselines import BASELINES, benchmarked, has_tuned, tuned_policy
from ibvs_gym.benchmark.common import EVAL_SEED_BASE, episodes_csv, fmt, markdown, median
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.evaluation import evaluate_job, stateless, summarize

#: The arm part: each MuJoCo env and its tiers; its rows are the registry's env baselines whose law runs on
#: it (``baselines.benchmarked(env)``: every one eye-in-hand, the IBVS laws eye-to-hand), at the gains tuned
#: on it (tuned_baselines_<env>.json).
ARM_ENVS = {
    "ibvs_gym/ArmServo-v0": ("nominal", "large_rotation", "fov_critical", "noisy"),
    "ibvs_gym/EyeToHand-v0": ("nominal", "large_rotation"),
}


ARM_CHECKPOINTS = shipped_path("checkpoints", "ArmServo-v0")


#: The PointServo policies the arm part runs zero-shot (the residual ones carry their IBVS base, which the arm
#: rows already cover tuned).
ZERO_SHOT = ("PPO", "PPO separating tiers")


ARM_REASONS = ("joint_limit", "singular", "collision", "out_of_view")


def arm_part(
    episodes: int,
    seed: int,
    out: Path,
    learned: dict[str, list[tuple[int, object]]],
    arm_checkpoints: Path | None,
    runner: Runner | None = None,
) -> str:
    """The MuJoCo arm envs: the baselines tuned on each, the shipped PointServo PPO zero-shot, the PPO
    trained on ArmServo-v0, and IBVS from rendered features; returns the markdown report."""
    from ibvs_gym.baselines import tuned_gain
    from ibvs_gym.evaluation import vector_env
    from ibvs_gym.rl.shipped import load_policies

    arm_learned = {} if arm_checkpoints is None or not arm_checkpoints.exists() else load_policies(arm_checkpoints)
    jobs: list[tuple[str, str, str, object, dict | None]] = []  # (env, tier, row, policy, env_kwargs)
    for env_id, tiers in ARM_ENVS.items():
        for tier in tiers:
            template = vector_env(1, tier, 250, None, env_id=env_id)
            for name in benchmarked(env_id):
                if has_tuned(name, tier, env_id):
                    jobs.append(
                        (
                            env_id,
                            tier,
                            f"{name} (tuned on the arm, {tuned_gain(name, tier, env_id)!r})",
                            tuned_policy(name, template, tier, env_id),
                            None,
                        )
                    )
                else:  # a law registered since the arm's table was tuned
                    jobs.append(
                        (
                            env_id,
                            tier,
                            f"{name} (untuned, {BASELINES[name].gain!r})",
                            BASELINES[name].policy(template),
                            None,
                        )
                    )
            if env_id == "ibvs_gym/ArmServo-v0":
                for algo, seeds in learned.items():
                    if algo in ZERO_SHOT:
                        jobs += [(env_id, tier, f"{algo} seed {s} (PointServo, zero-shot)", p, None) for s, p in seeds]
                for algo, seeds in arm_learned.items():
                    jobs += [(env_id, tier, f"{algo} seed {s} (trained on ArmServo)", p, None) for s, p in seeds]
    # IBVS current with the QP inverse kinematics (ik="mink": the joint ranges as constraints)
    for tier in ("nominal", "large_rotation"):
        template = vector_env(1, tier, 250, {"ik": "mink"}, env_id="ibvs_gym/ArmServo-v0")
        jobs.append(
            (
                "ibvs_gym/ArmServo-v0",
                tier,
                "IBVS current, mink IK (tuned on the arm)",
                tuned_policy("IBVS current", template, tier, "ibvs_gym/ArmServo-v0"),
                {"ik": "mink"},
            )
        )
    # IBVS from the markers detected in the rendered images, on nominal (a 640x480 render a step)
    template = vector_env(1, "nominal", 250, {"features": "rendered"}, env_id="ibvs_gym/ArmServo-v0")
    jobs.append(
        (
            "ibvs_gym/ArmServo-v0",
            "nominal",
            "IBVS current, rendered features (tuned on the arm)",
            tuned_policy("IBVS current", template, "nominal", "ibvs_gym/ArmServo-v0"),
            {"features": "rendered"},
        )
    )
    rows, records, by_row = [], [], {}
    batches = (runner or Runner()).map(
        evaluate_job,
        [
            (
                policy,
                label,
                [(tier, kwargs)],
                episodes,
                EVAL_SEED_BASE + seed,
                stateless(policy),
                env_id,
            )
            for env_id, tier, label, policy, kwargs in jobs
        ],
        "arm part",
        [f"{env_id[9:]} {tier} {label}" for env_id, tier, label, _, _ in jobs],
    )
    for (env_id, tier, label, _, _), batch in zip(jobs, batches, strict=True):
        recs = batch[0]
        records += [replace(r, tier=f"{env_id[9:]}:{tier}") for r in recs]
        m = summarize(recs)
        by_row[(env_id, tier, label)] = m
        f = m["failures"]
        other = sum(v for k, v in f.items() if k not in ARM_REASONS)
        rows.append(
            [
                env_id[9:],
                tier,
                label,
                f"{100 * m['success']:.1f} [{100 * m['wilson_low']:.1f}, {100 * m['wilson_high']:.1f}]",
                fmt(m["steps_median"], ".0f"),
                fmt(m["error_p50"], ".2f"),
                *[str(f.get(k, 0)) for k in ARM_REASONS],
                str(other),
            ]
        )
    (out / "arm").mkdir(parents=True, exist_ok=True)
    write_text(out / "arm" / "episodes.csv", episodes_csv(records))
    table = markdown(
        [
            "env",
            "tier",
            "policy",
            "success % [95 % Wilson]",
            "steps p50",
            "final error p50 (px)",
            *ARM_REASONS,
            "other (timeout, depth)",
        ],
        rows,
    )
    brief = arm_brief(by_row, learned)
    report = "\n".join(
        [
            "# The MuJoCo arm envs",
            "",
            f"{episodes} episodes per row, seeds {EVAL_SEED_BASE + seed} + i (the same starts for every policy of a "
            "tier); the baselines at the gains tuned on the arm itself (`agents/tune_baselines.py --env`, 100 "
            "tuning episodes, other seeds), both PointServo PPOs as shipped (trained on nominal, and on the separating "
            "tiers; never on the arm), the PPO "
            "trained on ArmServo-v0 (`checkpoints/ArmServo-v0`). Starts the arm cannot take are redrawn (the "
            "same redraws for every policy). Failures by reason: the arm's (joint limit, singularity, contact) "
            "and the image's.",
            "",
            brief,
            "",
            table,
        ]
    )
    write_text(out / "arm" / "report.md", report + "\n")
    return report


def arm_brief(by_row: dict[tuple[str, str, str], dict], learned: dict[str, list[tuple[int, object]]]) -> str:
    """The arm table in brief, per (env, tier): the tuned baseline the tuning ranks first on the arm (its
    own tuning episodes; reported on these), and each zero-shot PointServo algorithm's mean success over
    its seeds and median steps (pooled), next to the PPO trained on the arm."""
    from ibvs_gym.baselines import tuned_score

    def said(m: dict) -> str:
        return f"{100 * m['success']:.1f} % in {fmt(m['steps_median'], '.0f')} steps"

    lines = ["In brief (generated from the table below):", ""]
    for env_id, tier in dict.fromkeys((e, t) for e, t, _ in by_row):
        here = {lab: m for (e, t, lab), m in by_row.items() if (e, t) == (env_id, tier)}
        tuned = {lab.split(" (tuned on the arm, ")[0]: m for lab, m in here.items() if "(tuned on the arm, " in lab}
        scores = {n: tuned_score(n, tier, env_id) for n in tuned}
        parts = []
        if tuned:  # (a tier of the mink rows only has none)
            top = max(tuned, key=lambda n: (scores[n]["success"], -scores[n]["steps_mean"]))
            parts.append(f"the tuning's first, {top}: {said(tuned[top])}")
        for algo in [*ZERO_SHOT, *(a for a in learned if a not in ZERO_SHOT)]:
            rows = [m for lab, m in here.items() if lab.startswith(f"{algo} seed ") and lab.endswith("zero-shot)")]
            if rows:
                mean = 100 * float(np.mean([r["success"] for r in rows]))
                steps = median([r["steps_median"] for r in rows if math.isfinite(r["steps_median"])])
                parts.append(f"{algo} zero-shot (mean of {len(rows)} seeds): {mean:.1f} % in {fmt(steps, '.0f')} steps")
        parts += [f"{lab}: {said(m)}" for lab, m in here.items() if "(trained on ArmServo)" in lab]
        lines.append(f"- {env_id[9:]}, {tier}: " + "; ".join(parts) + ".")
    return "\n".join(lines)
