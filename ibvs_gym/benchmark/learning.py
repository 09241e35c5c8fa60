"""The learning part: what the shipped runs' training recorded."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ibvs_gym._io import shipped_path, write_text
from ibvs_gym.benchmark.arm import ARM_CHECKPOINTS
from ibvs_gym.benchmark.common import markdown


def shipped_elsewhere() -> str:
    """The policies trained on the arm's envs, from what their training recorded: the ArmServo-v0 runs'
    manifest (validation success on the config's validation episodes) and the pixel PPO's result file."""
    from ibvs_gym.rl.shipped import read_manifest

    rows = []
    for e in read_manifest(ARM_CHECKPOINTS) if (ARM_CHECKPOINTS / "manifest.json").exists() else []:
        rows.append(
            [
                f"`{ARM_CHECKPOINTS.name}/{Path(e['weights']).stem}`",
                e["env_id"][9:],
                f"{e['timesteps']:,}",
                f"{e.get('wall_s', math.nan):.0f}",
                e.get("validation_tier", "nominal"),
                f"{100 * e['validation_success']:.1f} (the config's validation episodes)",
            ]
        )
    pixels = shipped_path("checkpoints", "ArmServoPixels-v0", "ppo_pixels_seed0_result.json")
    if pixels.exists():
        r = json.loads(pixels.read_text())
        cnn, ibvs = r["cnn_ppo"], r["ibvs_current_rendered_tuned"]
        rows.append(
            [
                f"`{r['policy']}` (CnnPolicy, weights not shipped)",
                "ArmServoPixels-v0",
                f"{r['timesteps']:,}",
                f"{r['wall_s']:.0f}",
                r["validation_tier"],
                f"{100 * cnn['success']:.1f} [{100 * cnn['wilson_low']:.1f}, {100 * cnn['wilson_high']:.1f}] of "
                f"{r['episodes']}, median final error {cnn['median_final_error_px']:.1f} px; tuned IBVS current "
                f"from the rendered features on the same episodes {100 * ibvs['success']:.1f} in "
                f"{ibvs['median_steps_success']:.0f} steps",
            ]
        )
    if not rows:
        return ""
    return "The policies trained on the arm (from their manifest and result file):\n\n" + markdown(
        ["policy", "env", "steps", "training wall s", "validation tier", "validation success %"], rows
    )


#: The runs of configs/ppo_fast.yaml (``agents/ship_checkpoints.py --dest`` this folder): their curves
#: and wall times are reported here; the benchmark's tiers evaluate the shipped policies of the main folder.
FAST_FOLDER = "fast"
#: issue 23's target for the fast config: this validation success within FAST_TARGET_S of wall time
FAST_TARGET_SUCCESS = 0.95
FAST_TARGET_S = 60.0


def fast_verdict(runs: list[tuple[int, list[dict[str, str]]]]) -> str:
    """Per seed (``runs``: (seed, learning curve rows)), the first validation row at FAST_TARGET_SUCCESS or
    more (steps, wall s), and whether every seed got there within FAST_TARGET_S: the verdict with the rows
    it rests on."""
    rows, met = [], True
    for k, run in sorted(runs):
        first = next((r for r in run if float(r["success"]) >= FAST_TARGET_SUCCESS), None)
        if first is None:
            met = False
            rows.append([f"{k}", "not reached", "-", f"{100 * max(float(r['success']) for r in run):.1f}"])
            continue
        met &= float(first["wall_s"]) <= FAST_TARGET_S
        rows.append(
            [
                f"{k}",
                f"{int(first['timesteps']):,}",
                f"{float(first['wall_s']):.0f}",
                f"{100 * float(first['success']):.1f}",
            ]
        )
    table = markdown(
        ["seed", f"steps to >= {100 * FAST_TARGET_SUCCESS:.0f} %", "wall s then", "validation success % then"], rows
    )
    walls = [float(r[2]) for r in rows if r[2] != "-"]
    return (
        f"PPO fast config (`configs/ppo_fast.yaml`, {len(runs)} runs one at a time, evaluations included in the "
        f"wall time): the first validation row at >= {100 * FAST_TARGET_SUCCESS:.0f} % on nominal.\n\n{table}\n\n"
        f"Target: every run at >= {100 * FAST_TARGET_SUCCESS:.0f} % within {FAST_TARGET_S:.0f} s of wall time: "
        f"**{'met' if met else 'not met'}**" + (f" (slowest {max(walls):.0f} s)." if walls else ".")
    )


#: The assumption tiers' learners (``agents/ship_checkpoints.py --dest`` this folder of the main one) and the
#: budget rule every one of them keeps: BUDGET_SEEDS training seeds of BUDGET_STEPS env-steps each (SB3's PPO
#: stops at the end of the rollout that passes it: at most BUDGET_SLACK more), the same rule for each learner.
ASSUMPTION_FOLDER = "assumptions"
BUDGET_STEPS = 2_000_000
BUDGET_SEEDS = 5
BUDGET_SLACK = 0.01
#: The keypoint learners (``checkpoints/KeypointServo-v0`` and ``checkpoints/KeypointServoImages-v0``, beside
#: PointServo-v0's folder) and their rule: a render (and a keypoint front end) a step make an env-step cost ~40 of
#: PointServo's, so fewer steps a seed.
KEYPOINT_FOLDERS = ("KeypointServo-v0", "KeypointServoImages-v0")
KEYPOINT_BUDGET_STEPS = 100_000


def budget_check(entries: list[dict], budget: int = BUDGET_STEPS, who: str = "The assumption tiers' learners") -> str:
    """Per algorithm of a learners' folder (its manifest ``entries``, by default the assumption tiers'): the
    seeds, env-steps a seed and training wall time, and whether every algorithm keeps the budget rule (
    BUDGET_SEEDS seeds of ``budget`` env-steps each): the verdict with its table."""
    from ibvs_gym.rl.shipped import ALGOS

    by_algo: dict[str, list[dict]] = {}
    for e in entries:
        by_algo.setdefault(e["algo"], []).append(e)
    rows, met = [], True
    for algo, es in by_algo.items():
        steps = [int(e["timesteps"]) for e in es]
        walls = [float(e.get("wall_s", math.nan)) for e in es]
        keeps = len(es) == BUDGET_SEEDS and all(budget <= n <= budget * (1 + BUDGET_SLACK) for n in steps)
        met &= keeps
        rows.append(
            [
                ALGOS[algo],
                f"`{es[0].get('config', '?')}`",
                f"{len(es)}",
                f"{min(steps):,}" + ("" if min(steps) == max(steps) else f" - {max(steps):,}"),
                f"{min(walls):.0f} / {np.median(walls):.0f} / {max(walls):.0f}",
                "yes" if keeps else "no",
            ]
        )
    table = markdown(
        ["learner", "config", "seeds", "env-steps a seed", "training wall s min / median / max", "keeps the rule"],
        rows,
    )
    return (
        f"{who} and their budget (one rule for every learner: {BUDGET_SEEDS} seeds of "
        f"{budget:,} env-steps each, PPO stopping at the end of the rollout that passes it; the wall times "
        f"are those of 2 runs at a time on the 2 cores):\n\n{table}\n\n"
        f"Every learner keeps the rule: **{'met' if met else 'not met'}**."
    )


def read_curves(
    entries: list[tuple[Path, dict]],
) -> tuple[dict[str, list[list[dict[str, str]]]], dict[str, str]]:
    """({algorithm: each seed's ``learning_curve.csv`` rows}, {algorithm: its validation tier}) of manifest
    entries (each with the folder it is listed in)."""
    import csv as csv_

    from ibvs_gym.rl.shipped import ALGOS

    curves: dict[str, list[list[dict[str, str]]]] = {}
    validation: dict[str, str] = {}
    for folder, entry in entries:
        algo = ALGOS[entry["algo"]]
        with open(folder / entry["learning_curve"]) as f:
            curves.setdefault(algo, []).append(list(csv_.DictReader(f)))
        validation[algo] = entry.get("validation_tier", "nominal")
    return curves, validation


def validation_rows(
    curves: dict[str, list[list[dict[str, str]]]], validation: dict[str, str], wall: bool = True
) -> list[list[str]]:
    """A row per algorithm and evaluation of its first seed: the algorithm, its validation tier, the env-steps,
    the seeds' mean, worst and best validation success %, (with ``wall``) the slowest seed's wall s there, and the
    reference law's success % on the same episodes (the seeds that evaluated that far)."""
    rows = []
    for algo, runs in curves.items():
        for k, row in enumerate(runs[0]):
            vals = [float(run[k]["success"]) for run in runs if len(run) > k]
            walls = [f"{max(float(run[k]['wall_s']) for run in runs if len(run) > k):.0f}"] if wall else []
            ibvs = 100 * float(row["ibvs_success"])
            rows.append([algo, validation[algo], f"{int(row['timesteps']):,}", f"{100 * np.mean(vals):.1f}",
                         f"{100 * min(vals):.1f}", f"{100 * max(vals):.1f}", *walls, f"{ibvs:.1f}"])  # fmt: skip
    return rows


def learning_part(checkpoints: Path, out: Path) -> str:
    """The shipped runs' learning curves: validation success against steps, per seed and on average."""
    from ibvs_gym.report import learning_curves
    from ibvs_gym.rl.shipped import ALGOS, read_manifest

    trained_s: dict[str, list[float]] = {}
    seeds: dict[str, list[int]] = {}
    fast = checkpoints / FAST_FOLDER
    entries = [(checkpoints, e) for e in read_manifest(checkpoints)]
    if (fast / "manifest.json").exists():
        entries += [(fast, e) for e in read_manifest(fast)]
    broken = checkpoints / ASSUMPTION_FOLDER
    broken_entries = read_manifest(broken) if (broken / "manifest.json").exists() else []
    entries += [(broken, e) for e in broken_entries]
    keypoint_entries: dict[str, list[dict]] = {}
    for name in KEYPOINT_FOLDERS:
        keypoints = checkpoints.parent / name
        if (keypoints / "manifest.json").exists():
            keypoint_entries[name] = read_manifest(keypoints)
            entries += [(keypoints, e) for e in keypoint_entries[name]]
    curves, validation = read_curves(entries)
    for _, entry in entries:
        algo = ALGOS[entry["algo"]]
        seeds.setdefault(algo, []).append(int(entry["seed"]))
        trained_s.setdefault(algo, []).append(float(entry.get("wall_s", math.nan)))
    rows = validation_rows(curves, validation)
    table = markdown(
        [
            "algorithm",
            "validation tier",
            "steps",
            "validation success % (mean of seeds)",
            "worst seed",
            "best seed",
            "wall s (slowest seed)",
            "reference law on the same episodes",
        ],
        rows,
    )
    wall_rows = [
        [algo, f"{len(w)}", f"{min(w):.0f}", f"{np.median(w):.0f}", f"{max(w):.0f}"] for algo, w in trained_s.items()
    ]
    wall_table = markdown(["algorithm", "runs", "training wall s, min", "median", "max"], wall_rows)
    others = shipped_elsewhere()
    fast = ALGOS["ppo_fast"]
    fast_runs = list(zip(seeds[fast], curves[fast], strict=True)) if fast in curves else []
    report = (
        f"# Learning curves of the shipped runs\n\n{sum(len(r) for r in curves.values())} runs from "
        f"`agents/sweep.py` (2 jobs at a time on the 2 cores, so the wall times are those of a shared "
        f"machine, but for the fast config's, one at a time); success on the 500 validation episodes of "
        f"each config's validation tier (seeds 2 000 000 + i), next to a reference law at its registry gain on the "
        f"same episodes: IBVS current (gain 1) on the point envs, keypoint IBVS current at the depth prior on "
        f"KeypointServo-v0, the photometric law on KeypointServoImages-v0.\n\n{table}\n\n"
        f"Training wall time per config (the manifest's `wall_s`: the run's time at its last evaluation, "
        f"evaluations included):\n\n{wall_table}\n\n"
        + (f"{fast_verdict(fast_runs)}\n\n" if fast_runs else "")
        + (f"{budget_check(broken_entries)}\n\n" if broken_entries else "")
        + "".join(
            f"{budget_check(kept, KEYPOINT_BUDGET_STEPS, f'The keypoint learners ({name})')}\n\n"
            for name, kept in keypoint_entries.items()
        )
        + f"{others}\n"
    )
    print(report, flush=True)
    write_text(out / "env" / "learning_curve.md", report)
    learning_curves(curves, out / "env" / "plots" / "learning_curve.png")
    learning_curves(curves, out / "env" / "plots" / "learning_curve_wall.png", against="wall_s")
    return report
