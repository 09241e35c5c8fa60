"""The ibvs-gym benchmark (``make benchmark``).

Five parts, each printed and written into its own folder under ``--out`` (default ``results/``). A run
stages its parts beside ``--out`` and replaces only the parts it ran at the end; it refuses an ``--out``
that holds a file no benchmark run wrote, and a second run on the same ``--out`` while the first holds
its lock (``ibvs_gym._io.results_folder``):

1. ``analytic``: every IBVS variant and PBVS servo the published cases (ViSP's tutorial-ibvs-4pts
   starts, Chaumette's pure rotations about the optical axis) and a seeded sample of random start
   poses in the kinematic simulator: converged or why not, iterations, final error, largest depth,
   camera path length (``analytic/report.md``, ``analytic/runs.json``).
2. ``env``: the baseline policies, a zero-action reference and the shipped PPO and residual PPO
   checkpoints through ``PointServoVectorEnv`` on every scenario tier, with paired seeds (every policy
   sees the same episodes; evaluation seeds start at 10**6, training seeds stay below): success (95 %
   Wilson interval, or for the learned policies the IQM over training seeds with rliable's bootstrap
   interval), steps to converge, final pixel error, failure reasons, depth excursion, path length
   against the straight line, control effort, the goal check, and plots (``env/report.md``,
   ``env/episodes.csv``, ``env/episodes.json``, ``env/plots/``).
3. ``robustness``: success against each noise source's level (``robustness/``).
4. ``arm``: the MuJoCo envs (ArmServo-v0, EyeToHand-v0): the baselines tuned on the arm, the shipped
   PointServo PPO zero-shot, the PPO trained on the arm, IBVS from rendered features; success, steps,
   final error and the failures by reason (``arm/report.md``, ``arm/episodes.csv``).
5. ``features``: the envs of the other visual features (LineServo-v0: the target's edges as image
   lines; EllipseServo-v0: circles seen as ellipses; MomentServo-v0: the image moments of its region;
   homography-based servoing on PointServo-v0; StereoServo-v0: a stereo pair, the depths from the
   disparity) with their analytic baselines, tuned on the tuning seeds first (``features/report.md``,
   ``features/episodes.csv``).

Usage: ``.venv/bin/python agents/benchmark.py [--parts analytic,env,robustness,arm,features] [--episodes 200]
[--seed 0]``
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import itertools
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ibvs_gym._io import ResultsFolderError, git_commit, replace_block, results_folder, shipped_path, write_text
from ibvs_gym.baselines import BASELINES, VISP_TUTORIAL_GAIN, benchmarked, has_tuned, tuned_policy
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.envs import TIERS, PointServoVectorEnv
from ibvs_gym.envs.scenarios import SEPARATING_TIERS
from ibvs_gym.evaluation import Episode, evaluate_batch, rollout, summarize, wilson
from ibvs_gym.geometry import se3
from ibvs_gym.sim import ServoResult, desired_features, run_servo_batch, square_target
from ibvs_gym.stats import hierarchical_interval, iqm_interval, per_seed_mcnemar, per_seed_wilcoxon, time_to_success

TARGET = square_target(0.2)
Z_STAR = 0.75
T_CD_O = se3.from_translation_thetau([0, 0, Z_STAR], [0, 0, 0])
CAMERA = PinholeCamera(fx=800, fy=800, cx=320, cy=240, width=640, height=480)


def controllers() -> dict[str, object]:
    """Every registered baseline whose law has an analytic-part controller, by the name the tables use;
    the constant gains at ViSP's tutorial lambda (see ``ibvs_gym.baselines``)."""
    return {
        name: b.controller(TARGET, gain=VISP_TUTORIAL_GAIN if isinstance(b.gain, float) else None)
        for name, b in BASELINES.items()
        if b.law.controller is not None
    }


def published_cases() -> dict[str, np.ndarray]:
    """Named initial poses T_c_o, all servoed to T_cd_o = (0, 0, 0.75)."""
    rz = lambda deg: se3.from_translation_thetau([0, 0, Z_STAR], [0, 0, math.radians(deg)])  # noqa: E731
    return {
        "ViSP tutorial-ibvs-4pts": se3.from_translation_thetau([0.15, -0.1, 1.0], np.radians([10, -10, 50])),
        "ViSP tutorial, 2nd start": se3.from_translation_thetau([0.3, 0.3, 1.2], [0.349066, 0.349066, 1.5708]),
        "rotation 90 deg about z": rz(90),
        "rotation 170 deg about z": rz(170),
        "rotation 180 deg about z": rz(180),
        **canonical_tasks(),
    }


def canonical_tasks() -> dict[str, np.ndarray]:
    """Gans, Corke & Hutchinson's four canonical tasks (ICRA 2002) as initial poses T_c_o: the camera
    starts moved from the desired pose by a rotation about its optical axis, a translation back along
    it, a rotation about its y axis (an axis parallel to the image plane: the target leaves the image
    sideways), and all of them together."""

    def start(T_cd_c: np.ndarray) -> np.ndarray:  # the camera start in the desired camera frame
        return se3.inverse(T_cd_c) @ T_CD_O

    rot = lambda w: se3.from_translation_thetau([0, 0, 0], np.radians(w))  # noqa: E731
    return {
        "Gans 1: optical-axis rotation 160 deg": start(rot([0, 0, 160])),
        "Gans 2: optical-axis translation, 0.75 m back": start(se3.from_translation_thetau([0, 0, -0.75], [0, 0, 0])),
        "Gans 3: rotation 30 deg about the y axis": start(rot([0, 30, 0])),
        "Gans 4: combined": start(se3.from_translation_thetau([0.1, -0.05, -0.3], [0, 0, 0])
                                  @ rot([0, 0, 120]) @ rot([15, 0, 0]) @ rot([0, -10, 0])),
    }  # fmt: skip


def random_starts(n: int, rng: np.random.Generator) -> np.ndarray:
    """Starts around the desired view: depth 0.5-1.5 m, lateral offset up to 0.2 m, rotation about
    the optical axis up to 90 deg and tilt up to 20 deg, kept only if the target is in the image."""
    xys, _ = desired_features(TARGET, T_CD_O)
    out = []
    while len(out) < n:
        t = np.r_[rng.uniform(-0.2, 0.2, 2), rng.uniform(0.5, 1.5)]
        w = np.r_[rng.uniform(-1, 1, 2) * math.radians(20), rng.uniform(-1, 1) * math.radians(90)]
        T = se3.from_translation_thetau(t, w)
        xy, z = desired_features(TARGET, T)
        if (z > 0.1).all() and CAMERA.in_view(CAMERA.to_pixels(xy), margin=5).all():
            out.append(T)
    del xys
    return np.array(out)


@dataclass
class Row:
    case: str
    controller: str
    reason: str
    iterations: int
    final_error: float
    max_depth: float
    path_length: float
    path_ratio: float

    @classmethod
    def of(cls, case: str, name: str, r: ServoResult) -> Row:
        ratio = r.path_length / r.straight_line if r.straight_line > 1e-9 else math.nan
        return cls(case, name, r.reason, r.iterations, r.final_error, r.max_depth, r.path_length, ratio)


def markdown(headers: list[str], rows: list[list[str]]) -> str:
    widths = [max([len(h), *(len(r[i]) for r in rows)]) for i, h in enumerate(headers)]
    line = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"  # noqa: E731
    return "\n".join([line(headers), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


def analytic_part(episodes: int, seed: int, out: Path) -> str:
    """The kinematic comparison of the analytic controllers; returns the markdown report."""
    ctrls = controllers()
    cases = published_cases()
    by_controller = {name: run_servo_batch(ctrl, TARGET, np.stack(list(cases.values())), T_CD_O, max_iterations=3000)
                     for name, ctrl in ctrls.items()}  # fmt: skip
    case_rows = [Row.of(case, name, by_controller[name][i]) for i, case in enumerate(cases) for name in ctrls]

    starts = random_starts(episodes, np.random.default_rng(seed))
    random_rows: dict[str, list[Row]] = {}
    for name, ctrl in ctrls.items():  # all starts in one batched loop (equal to one run_servo each)
        results = run_servo_batch(ctrl, TARGET, starts, T_CD_O, max_iterations=1500, camera=CAMERA)
        random_rows[name] = [Row.of(f"random {i}", name, r) for i, r in enumerate(results)]

    table1 = markdown(
        ["case", "controller", "result", "iterations", "final ||e||^2", "max depth (m)", "path (m)"],
        [[r.case, r.controller, r.reason, str(r.iterations), fmt(r.final_error), fmt(r.max_depth), fmt(r.path_length)]
         for r in case_rows],
    )  # fmt: skip
    agg = []
    for name, rows in random_rows.items():
        ok = [r for r in rows if r.reason == "converged"]
        lo, hi = wilson(len(ok), len(rows))
        fails: dict[str, int] = {}
        for r in rows:
            if r.reason != "converged":
                fails[r.reason] = fails.get(r.reason, 0) + 1
        agg.append([
            name,
            f"{100 * len(ok) / len(rows):.1f} [{100 * lo:.1f}, {100 * hi:.1f}]",
            fmt(median([r.iterations for r in ok]), ".0f"),
            fmt(median([r.max_depth for r in ok])),
            fmt(median([r.path_ratio for r in ok])),
            ", ".join(f"{k} {v}" for k, v in sorted(fails.items())) or "-",
        ])  # fmt: skip
    table2 = markdown(
        ["controller", "success % [95% Wilson]", "median iterations", "median max depth (m)",
         "median path / straight", "failures"],
        agg,
    )  # fmt: skip
    header = (
        f"# Analytic IBVS/PBVS benchmark\n\ncommit {git_commit()}, `agents/benchmark.py --episodes {episodes} "
        f"--seed {seed}`; kinematic camera, dt = 0.04 s, saturation 1 m/s and 90 deg/s, stop at "
        f"||s - s*||^2 < 1e-4.\n"
    )
    report = (
        f"{header}\n## Published cases and Gans et al.'s canonical tasks (no field-of-view limit, as in ViSP's "
        f"tutorial)\n\n{table1}\n\n"
        f"## {len(starts)} random starts (640x480 image, f = 800 px; leaving the image fails)\n\n{table2}\n"
    )
    print(report, flush=True)  # before anything is written: a failed write loses no result
    write_text(out / "analytic" / "report.md", report)
    payload = {
        "commit": git_commit(),
        "argv": sys.argv,
        "seed": seed,
        "published": [vars(r) for r in case_rows],
        "random": [vars(r) for rows in random_rows.values() for r in rows],
    }
    write_text(out / "analytic" / "runs.json", json.dumps(payload, indent=1))
    return report


#: Evaluation seeds start here; training runs use seeds below it, so the two never share an episode.
EVAL_SEED_BASE = 10**6


def env_policies(venv: PointServoVectorEnv) -> dict[str, object]:
    """The registered baselines that the env benchmark evaluates (``baselines.benchmarked()``), built from the env."""
    return {name: BASELINES[name].policy(venv) for name in benchmarked()}


def zero_policy(venv: PointServoVectorEnv) -> object:
    """The do-nothing reference: action 0 (the camera holds still)."""

    class Zero:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            obs = np.asarray(observation)
            return np.zeros((*obs.shape[:-1], 6), np.float32), state

    return Zero()


#: The goal check's tiers: nominal (time to success) and the separating tiers (success).
GOAL_TIERS = ("nominal", *SEPARATING_TIERS)


def load_learned(checkpoints: Path | None, max_seeds: int | None = None) -> dict[str, list[tuple[int, object]]]:
    """The shipped policies ({algo: [(seed, predictor), ...]}, at most ``max_seeds`` each), or none."""
    if checkpoints is None:
        return {}
    from ibvs_gym.rl.shipped import load_policies

    return {algo: seeds[:max_seeds] for algo, seeds in load_policies(checkpoints).items()}


def env_part(episodes: int, seed: int, out: Path, learned: dict[str, list[tuple[int, object]]],
             tiers: list[str] | None = None, goal_episodes: int = 500) -> tuple[str, list[GoalResult]]:  # fmt: skip
    """The baseline and learned policies through the env on every tier; returns the markdown report and
    the goal check's results."""
    from tqdm import tqdm  # the progress bar, on stderr

    from ibvs_gym.report import (
        camera_paths,
        error_curves,
        image_trajectories,
        success_vs_rotation,
        time_to_success_curves,
    )

    tiers = list(TIERS) if tiers is None else tiers
    template = PointServoVectorEnv(1)
    # per tier: the registry's default gains (labelled "untuned"), the gains tuned for the tier on
    # tuning seeds of their own (ibvs_gym.tuning), and the do-nothing reference
    # one policy per (row name, gain) with the tiers it serves, so that each is evaluated on all of
    # them in one batch (evaluate_batch); the untuned rows only where the earlier tables had them
    from ibvs_gym.baselines import tuned_gain
    from ibvs_gym.controllers.gains import gain_to_json

    groups: dict[tuple[str, str], tuple[object, list[str]]] = {}
    analytic: dict[str, list[str]] = {tier: [] for tier in tiers}  # the row names of each tier, in order
    policy_of: dict[tuple[str, str], object] = {}  # (tier, row name) -> policy
    defaults = env_policies(template)  # the registry's env baselines at their default gains
    untuned: dict[str, list[str]] = {}  # baselines with no tuned gain for a tier: name -> tiers
    for tier in tiers:
        entries: list[tuple[str, str, object]] = []
        if tier not in SEPARATING_TIERS:
            entries += [(f"{n} (untuned)", "default", None) for n in defaults]
        for n in defaults:
            if has_tuned(n, tier):
                entries.append((f"{n} (tuned)", json.dumps(gain_to_json(tuned_gain(n, tier))), tier))
            else:  # a law registered since the table was tuned: shown at its registry gain, said so
                untuned.setdefault(n, []).append(tier)
                if tier in SEPARATING_TIERS:
                    entries.append((f"{n} (untuned)", "default", None))
        entries.append(("zero action", "", None))
        for label, key, tuned_tier in entries:
            analytic[tier].append(label)
            if (label, key) not in groups:
                name = label.rsplit(" (", 1)[0]
                if label == "zero action":
                    policy: object = zero_policy(template)
                elif tuned_tier is None:
                    policy = defaults[name]
                else:
                    policy = tuned_policy(name, template, tuned_tier)
                groups[(label, key)] = (policy, [])
            groups[(label, key)][1].append(tier)
            policy_of[(tier, label)] = groups[(label, key)][0]
    # the goal tiers with at least goal_episodes, so that each seed's paired test has as many
    count = {tier: max(episodes, goal_episodes) if tier in GOAL_TIERS else episodes for tier in tiers}
    records: list[Episode] = []
    # a stateless policy (policy.stateless, the learned networks too) acts on the running rows only,
    # with the same actions; a stateful one (the tracking laws) keeps every row in its place
    assert not any(BASELINES[n].options.get("continuous_start") for n in defaults)
    for (label, _), (policy, on) in (bar := tqdm(groups.items(), desc="env part, analytic", file=sys.stderr)):
        bar.set_postfix_str(f"{label} on {', '.join(on)}")
        batch = evaluate_batch(policy, label, [(t, None) for t in on], [count[t] for t in on],
                               EVAL_SEED_BASE + seed, live_only=getattr(policy, "stateless", True))  # fmt: skip
        for recs in batch:
            records += recs
    runs = [(tier, None) for tier in tiers]
    jobs_l = [(algo, s, p) for algo, seeds in learned.items() for s, p in seeds]
    for algo, s, policy in (bar := tqdm(jobs_l, desc="env part, learned", file=sys.stderr)):
        bar.set_postfix_str(f"{algo} seed {s}")
        counts = [count[tier] for tier in tiers]
        for recs in evaluate_batch(policy, f"{algo} seed {s}", runs, counts, EVAL_SEED_BASE + seed, live_only=True):
            records += recs
    rows, best, outcomes, track, servo = [], {}, {}, [], []
    for tier in tiers:
        for name in list(analytic[tier]) + list(learned):
            seeds = [s for s, _ in learned.get(name, [])]
            labels = [name] if not seeds else [f"{name} seed {s}" for s in seeds]
            recs = [r for r in records if r.tier == tier and r.policy in labels]
            per = [sorted((r for r in recs if r.policy == lab), key=lambda r: r.episode) for lab in labels]
            S = np.array([[float(r.success) for r in p] for p in per])  # (seeds, episodes), paired by episode
            E = np.array([[r.final_pixel_error for r in p] for p in per])
            s_ = summarize(recs)
            if seeds:
                mean, success = learned_success(S)
            else:
                mean = s_["success"]
                success = f"{100 * mean:.1f} [{100 * s_['wilson_low']:.1f}, {100 * s_['wilson_high']:.1f}]"
            tts = time_to_success([r.steps for r in recs], [r.success for r in recs], 250)
            t50 = int(np.argmax(tts >= 0.5)) if tts[-1] >= 0.5 else math.nan
            best[(tier, name)] = (mean, s_["error_p50"], t50)
            outcomes[(tier, name)] = (S, E, tts)
            rows.append([
                tier, name, success, f"{100 * tts[25]:.0f} / {100 * tts[50]:.0f} / {100 * tts[100]:.0f}",
                fmt(t50, ".0f"), f"{fmt(s_['error_p50'], '.2f')} / {fmt(s_['error_p95'], '.2f')}",
                fmt(s_["depth_excursion_median"], ".2f"), fmt(s_["path_ratio_median"], ".2f"),
                fmt(s_["effort_median"], ".2f"),
                ", ".join(f"{k} {v}" for k, v in sorted(s_["failures"].items())) or "-",
            ])  # fmt: skip
            if tier in ("nominal", *SEPARATING_TIERS) and (name.endswith("(tuned)") or seeds):
                med = lambda key, recs=recs: median([getattr(r, key) for r in recs if math.isfinite(getattr(r, key))])  # noqa: E731
                servo.append([
                    tier, name, fmt(med("peak_action"), ".2f"),
                    f"{100 * np.mean([r.saturated_fraction for r in recs]):.0f}", fmt(med("image_straightness"), ".2f"),
                    fmt(med("min_border_px"), ".0f"), fmt(med("max_cond_L"), ".0f"),
                    f"{fmt(med('final_position_error_mm'), '.1f')} / {fmt(med('final_rotation_error_deg'), '.2f')}",
                ])  # fmt: skip
            if TIERS[tier].tracking:
                rms = [r.rms_pixel_error for r in recs if math.isfinite(r.rms_pixel_error)]
                within = 100 * np.mean([r.time_in_tolerance for r in recs])
                track.append([name, fmt(median(rms), ".2f"), f"{within:.1f}", f"{100 * mean:.1f}"])
    table = markdown(
        ["tier", "policy", "success % [95% CI]", "solved by step 25 / 50 / 100 (%)", "time to success p50",
         "final px error p50 / p95", "max depth / start", "path / straight", "effort", "failures"],
        rows,
    )  # fmt: skip
    track_table = markdown(["policy", "RMS px error over the episode (median)", "time within tolerance %",
                            "within tolerance at the last step %"], track)  # fmt: skip
    servo_table = markdown(
        ["tier", "policy", "peak abs(a)", "steps at a twist limit %", "image path / chord", "min border px",
         "max cond(L)", "final camera error mm / deg"],
        servo,
    )  # fmt: skip
    tuned_names = [n for n in analytic[tiers[0]] if n.endswith("(tuned)") and all(n in analytic[t] for t in tiers)]
    goal, goal_results = goal_check(best, outcomes, tuned_names, list(learned), tiers)
    not_tuned = "".join(
        f" Not tuned yet (`agents/tune_baselines.py`), so shown at its registry gain only: {n} on {', '.join(t)}."
        for n, t in untuned.items()
    )
    report = (
        f"# Policies in PointServo-v0\n\ncommit {git_commit()}, `agents/benchmark.py --episodes {episodes} "
        f"--seed {seed}`; {episodes} paired episodes per tier and policy ({max(episodes, goal_episodes)} on the goal "
        f"check's tiers {', '.join(GOAL_TIERS)}; seeds {EVAL_SEED_BASE + seed} + i, "
        f"disjoint from training and validation), 250-step limit, success when every point is within 2 px. "
        f"Analytic baselines twice: at the registry's default gains (untuned) and at the gains tuned for the "
        f"tier on tuning episodes of their own (tuned; grid and choice in `ibvs_gym/data/tuned_baselines.json`, "
        f"`agents/tune_baselines.py`). "
        f"Success: 95 % Wilson interval for the analytic policies; for the learned ones the mean over training "
        f"seeds and episodes with a 95 % hierarchical-bootstrap interval (seeds, then episodes within seeds; "
        f"`ibvs_gym.stats`), marked degenerate where it has no spread (every seed solved all or none of its "
        f"episodes: the bootstrap then says nothing about what the episodes can support), beside it the 95 % "
        f"Wilson interval of all seeds' episodes pooled (which counts the episodes as independent draws, so it "
        f"ignores the spread between seeds), and the interquartile mean over seeds (rliable's IQM, "
        f"`ibvs_gym.stats.iqm_interval`); "
        f"their other columns pooled over seeds. Solved by step "
        f"t: the fraction of all episodes that reached success by then (time-to-success curve; a failure never "
        f"counts); time to success p50: the step by which half of all episodes were solved. Final pixel "
        f"error over all episodes (behind-camera failures excluded); effort = sum of ||a||^2 dt."
        + not_tuned
        + f"\n\n{table}\n\n"
        f"Servoing metrics (medians over episodes; cond(L) of the true point interaction matrix along the "
        f"path; the final camera pose error against the desired pose):\n\n{servo_table}\n\n"
        f"Tracking (the target moves; episodes never end on success):\n\n{track_table}\n\n{goal}\n\n"
        f"Plots in `env/plots/` of the output folder: success_vs_rotation.png, time_to_success_*.png, "
        f"image_trajectories_*.png, camera_paths_*.png, error_curves_nominal.png.\n"
    )
    print(report, flush=True)  # before anything is written: a failed write loses no result
    write_text(out / "env" / "report.md", report)
    write_text(out / "env" / "episodes.csv", episodes_csv(records))
    write_text(out / "env" / "episodes.json", json.dumps([r.as_dict() for r in records], indent=0))
    out_plots = out / "env" / "plots"
    out_plots.mkdir(parents=True, exist_ok=True)
    shown = ["IBVS current (tuned)", "IBVS mean (tuned)", "PBVS camera (tuned)"]
    rot_records = pool_seeds([r for r in records if r.tier in ("nominal", "large_rotation")], list(learned))
    success_vs_rotation(rot_records, shown + list(learned), out_plots / "success_vs_rotation.png")
    first = {f"{algo} seed {seeds[0][0]}": seeds[0][1] for algo, seeds in learned.items()}
    compare = {tier: {"IBVS current (tuned)": policy_of[(tier, "IBVS current (tuned)")], **first}
               for tier in ("nominal", "large_rotation") if tier in tiers}  # fmt: skip
    for tier in [t for t in ("nominal", "large_rotation") if t in tiers]:
        trajs = {name: rollout(p, tier, EVAL_SEED_BASE + seed) for name, p in compare[tier].items()}
        image_trajectories(trajs, template.config.camera.width, template.config.camera.height,
                           out_plots / f"image_trajectories_{tier}.png")  # fmt: skip
        camera_paths(trajs, out_plots / f"camera_paths_{tier}.png")
    if "nominal" in tiers:
        curves = {name: [rollout(p, "nominal", EVAL_SEED_BASE + seed + i).pixel_error for i in range(30)]
                  for name, p in compare["nominal"].items()}  # fmt: skip
        error_curves(curves, out_plots / "error_curves_nominal.png")
    tuned = tuned_names
    for tier in [t for t in ("nominal", "noisy", *SEPARATING_TIERS) if t in tiers]:
        top = pick_baseline(tier, tuned, tuning_scores(tuned, [tier]))  # chosen on the tuning episodes
        shown_curves = {n: outcomes[(tier, n)][2] for n in [top, "IBVS current (tuned)", *learned]}
        time_to_success_curves(shown_curves, tier, out_plots / f"time_to_success_{tier}.png")
    write_text(out / "env" / "goal.json", json.dumps([vars(r) for r in goal_results], indent=1, allow_nan=True) + "\n")
    return report, goal_results


#: The analytic policies of the robustness curves, at their gains tuned on the ``noisy`` tier (whose
#: noise the axes span); the learned ones enter with their first training seed.
ROBUST_ANALYTIC = ("IBVS current", "IBVS mean", "IBVS mpj", "PBVS camera")


def robustness_part(episodes: int, seed: int, out: Path, learned: dict[str, list[tuple[int, object]]]) -> str:
    """Success and final error against one noise level at a time (``ibvs_gym.robustness``), on the
    nominal tier's start poses; returns the markdown report, plots in robustness/plots/*.png."""
    from ibvs_gym.report import robustness_curves
    from ibvs_gym.robustness import AXES, curve, sweep

    template = PointServoVectorEnv(1)
    policies: dict[str, object] = {f"{n} (tuned on noisy)": tuned_policy(n, template, "noisy") for n in ROBUST_ANALYTIC}
    policies.update({f"{algo} seed {seeds[0][0]}": seeds[0][1] for algo, seeds in learned.items()})
    # all of them stateless (no continuous start among the analytic ones): act on running rows only
    results = sweep(policies, episodes, EVAL_SEED_BASE + seed, live_only=True)
    sections = []
    for name, per_policy in results.items():
        axis = AXES[name]
        curves = {p: curve(levels) for p, levels in per_policy.items()}
        rows = [
            [p, *(f"{100 * s_:.0f} / {fmt(e_, '.2f')}" for s_, e_ in zip(*c, strict=True))] for p, c in curves.items()
        ]
        table = markdown(["policy", *(f"{axis.kwarg} = {lv:g}" for lv in axis.levels)], rows)
        sections.append(f"## {axis.label}\n\nsuccess % / median final px error per level:\n\n{table}\n")
        robustness_curves(curves, axis.levels, axis.label, out / "robustness" / "plots" / f"{name}.png")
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


def arm_part(episodes: int, seed: int, out: Path, learned: dict[str, list[tuple[int, object]]],
             arm_checkpoints: Path | None) -> str:  # fmt: skip
    """The MuJoCo arm envs: the baselines tuned on each, the shipped PointServo PPO zero-shot, the PPO
    trained on ArmServo-v0, and IBVS from rendered features; returns the markdown report."""
    from tqdm import tqdm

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
                    jobs.append((env_id, tier, f"{name} (tuned on the arm, {tuned_gain(name, tier, env_id)!r})",
                                 tuned_policy(name, template, tier, env_id), None))  # fmt: skip
                else:  # a law registered since the arm's table was tuned
                    jobs.append((env_id, tier, f"{name} (untuned, {BASELINES[name].gain!r})",
                                 BASELINES[name].policy(template), None))  # fmt: skip
            if env_id == "ibvs_gym/ArmServo-v0":
                for algo, seeds in learned.items():
                    if algo in ZERO_SHOT:
                        jobs += [(env_id, tier, f"{algo} seed {s} (PointServo, zero-shot)", p, None) for s, p in seeds]
                for algo, seeds in arm_learned.items():
                    jobs += [(env_id, tier, f"{algo} seed {s} (trained on ArmServo)", p, None) for s, p in seeds]
    # IBVS current with the QP inverse kinematics (ik="mink": the joint ranges as constraints)
    for tier in ("nominal", "large_rotation"):
        template = vector_env(1, tier, 250, {"ik": "mink"}, env_id="ibvs_gym/ArmServo-v0")
        jobs.append(("ibvs_gym/ArmServo-v0", tier, "IBVS current, mink IK (tuned on the arm)",
                     tuned_policy("IBVS current", template, tier, "ibvs_gym/ArmServo-v0"), {"ik": "mink"}))  # fmt: skip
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
    for env_id, tier, label, policy, kwargs in (bar := tqdm(jobs, desc="arm part", file=sys.stderr)):
        bar.set_postfix_str(f"{env_id[9:]} {tier} {label}")
        recs = evaluate_batch(policy, label, [(tier, kwargs)], episodes, EVAL_SEED_BASE + seed, env_id=env_id,
                              live_only=getattr(policy, "stateless", True))[0]  # fmt: skip
        records += [replace(r, tier=f"{env_id[9:]}:{tier}") for r in recs]
        m = summarize(recs)
        by_row[(env_id, tier, label)] = m
        f = m["failures"]
        other = sum(v for k, v in f.items() if k not in ARM_REASONS)
        rows.append([env_id[9:], tier, label, f"{100 * m['success']:.1f} [{100 * m['wilson_low']:.1f}, "
                     f"{100 * m['wilson_high']:.1f}]", fmt(m["steps_median"], ".0f"), fmt(m["error_p50"], ".2f"),
                     *[str(f.get(k, 0)) for k in ARM_REASONS], str(other)])  # fmt: skip
    (out / "arm").mkdir(parents=True, exist_ok=True)
    write_text(out / "arm" / "episodes.csv", episodes_csv(records))
    table = markdown(["env", "tier", "policy", "success % [95 % Wilson]", "steps p50", "final error p50 (px)",
                      *ARM_REASONS, "other (timeout, depth)"], rows)  # fmt: skip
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


def episodes_csv(records: list[Episode]) -> str:
    """The records as CSV (the Episode fields in order)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(records[0].as_dict()) if records else ["policy"])
    w.writeheader()
    for r in records:
        w.writerow(r.as_dict())
    return buf.getvalue()


def pool_seeds(records: list[Episode], algos: list[str]) -> list[Episode]:
    """Copies of the records with "ALGO seed S" relabelled "ALGO", for plots that pool the seeds; the
    records themselves (and so episodes.csv) keep their seed labels."""
    out = []
    for r in records:
        algo = next((a for a in algos if r.policy.startswith(f"{a} seed ")), None)
        out.append(r if algo is None else replace(r, policy=algo))
    return out


def tuning_report() -> str:
    """The tuned gains per tier (ibvs_gym/data/tuned_baselines.json) as markdown: choice and grid."""
    from ibvs_gym.baselines import TUNED_PATH

    table = json.loads(TUNED_PATH.read_text())
    show = lambda g: (f"adaptive({g['gain_at_zero']:g}, {g['gain_at_inf']:g}, {g['slope_at_zero']:g})"  # noqa: E731
                      if isinstance(g, dict) else f"{g:g}")  # fmt: skip
    rows = []
    for tier, res in table["tiers"].items():
        for name, r in res.items():
            near = sorted(r["grid"], key=lambda x: (-x["success"], x["steps_mean"]))[1:3]
            rows.append([tier, name, show(r["gain"]), f"{100 * r['success']:.1f}", f"{r['steps_mean']:.1f}",
                         "; ".join(f"{show(x['gain'])}: {100 * x['success']:.1f} %, {x['steps_mean']:.1f}"
                                   for x in near)])  # fmt: skip
    g = table["grids"]
    adaptive = g["adaptive"]
    return (
        f"# Tuned baselines\n\n`{table['command'].strip()}` at commit {table['commit']}: every env baseline on "
        f"{table['episodes']} tuning episodes per tier and grid point (seeds {table['seed']} + i, disjoint from "
        f"training, validation and test), under the env's twist limits. Grids: IBVS gain {g['gain']}; PBVS "
        f"gain {g['pbvs_gain']}; the second-order law's Kp (1/s^2, critically damped) {g['kp']}; adaptive gain "
        f"(l0, l_inf, slope0) over l0 {adaptive['gain_at_zero']}, l_inf "
        f"{adaptive['gain_at_inf']}, slope0 {adaptive['slope_at_zero']} with l_inf <= l0. Selection: "
        f"{table['selection']}. Steps: mean steps to success over all tuning episodes, a failure counting as "
        f"the 250-step limit (tracking never ends early).\n\n"
        + markdown(
            ["tier", "baseline", "tuned gain", "success %", "mean steps", "next best (gain: success, steps)"], rows
        )
        + "\n"
    )


def shipped_elsewhere() -> str:
    """The policies trained on the arm's envs, from what their training recorded: the ArmServo-v0 runs'
    manifest (validation success on the config's validation episodes) and the pixel PPO's result file."""
    from ibvs_gym.rl.shipped import read_manifest

    rows = []
    for e in read_manifest(ARM_CHECKPOINTS) if (ARM_CHECKPOINTS / "manifest.json").exists() else []:
        rows.append([f"`{ARM_CHECKPOINTS.name}/{Path(e['weights']).stem}`", e["env_id"][9:], f"{e['timesteps']:,}",
                     f"{e.get('wall_s', math.nan):.0f}", e.get("validation_tier", "nominal"),
                     f"{100 * e['validation_success']:.1f} (the config's validation episodes)"])  # fmt: skip
    pixels = shipped_path("checkpoints", "ArmServoPixels-v0", "ppo_pixels_seed0_result.json")
    if pixels.exists():
        r = json.loads(pixels.read_text())
        cnn, ibvs = r["cnn_ppo"], r["ibvs_current_rendered_tuned"]
        rows.append([f"`{r['policy']}` (CnnPolicy, weights not shipped)", "ArmServoPixels-v0", f"{r['timesteps']:,}",
                     f"{r['wall_s']:.0f}", r["validation_tier"],
                     f"{100 * cnn['success']:.1f} [{100 * cnn['wilson_low']:.1f}, {100 * cnn['wilson_high']:.1f}] of "
                     f"{r['episodes']}, median final error {cnn['median_final_error_px']:.1f} px; tuned IBVS current "
                     f"from the rendered features on the same episodes {100 * ibvs['success']:.1f} in "
                     f"{ibvs['median_steps_success']:.0f} steps"])  # fmt: skip
    if not rows:
        return ""
    return "The policies trained on the arm (from their manifest and result file):\n\n" + markdown(
        ["policy", "env", "steps", "training wall s", "validation tier", "validation success %"], rows
    )


def learning_part(checkpoints: Path, out: Path) -> str:
    """The shipped runs' learning curves: validation success against steps, per seed and on average."""
    import csv as csv_

    from ibvs_gym.report import learning_curves
    from ibvs_gym.rl.shipped import ALGOS, read_manifest

    curves: dict[str, list[list[dict[str, str]]]] = {}
    validation: dict[str, str] = {}
    trained_s: dict[str, list[float]] = {}
    for entry in read_manifest(checkpoints):
        algo = ALGOS[entry["algo"]]
        with open(checkpoints / entry["learning_curve"]) as f:
            curves.setdefault(algo, []).append(list(csv_.DictReader(f)))
        validation[algo] = entry.get("validation_tier", "nominal")
        trained_s.setdefault(algo, []).append(float(entry.get("wall_s", math.nan)))
    rows = []
    for algo, runs in curves.items():
        steps = [int(r["timesteps"]) for r in runs[0]]
        for k, step in enumerate(steps):
            vals = [float(run[k]["success"]) for run in runs if len(run) > k]
            walls = [float(run[k]["wall_s"]) for run in runs if len(run) > k]
            ibvs = 100 * float(runs[0][k]["ibvs_success"])
            rows.append([algo, validation[algo], f"{step:,}", f"{100 * np.mean(vals):.1f}", f"{100 * min(vals):.1f}",
                         f"{100 * max(vals):.1f}", f"{max(walls):.0f}", f"{ibvs:.1f}"])  # fmt: skip
    table = markdown(["algorithm", "validation tier", "steps", "validation success % (mean of seeds)", "worst seed",
                      "best seed", "wall s (slowest seed)", "IBVS current, gain 1"], rows)  # fmt: skip
    wall_rows = [
        [algo, f"{len(w)}", f"{min(w):.0f}", f"{np.median(w):.0f}", f"{max(w):.0f}"] for algo, w in trained_s.items()
    ]
    wall_table = markdown(["algorithm", "runs", "training wall s, min", "median", "max"], wall_rows)
    others = shipped_elsewhere()
    report = (
        f"# Learning curves of the shipped runs\n\n{sum(len(r) for r in curves.values())} runs from "
        f"`agents/sweep.py` (2 jobs at a time on the 2 cores, so the wall times are those of a shared "
        f"machine); success on the 500 validation episodes of each config's validation tier (seeds "
        f"2 000 000 + i), next to IBVS current at its registry gain 1 on the same episodes.\n\n{table}\n\n"
        f"Training wall time per config (the manifest's `wall_s`: the run's time at its last evaluation, "
        f"evaluations included):\n\n{wall_table}\n\n{others}\n"
    )
    print(report, flush=True)
    write_text(out / "env" / "learning_curve.md", report)
    learning_curves(curves, out / "env" / "plots" / "learning_curve.png")
    return report


def learned_success(S: np.ndarray) -> tuple[float, str]:
    """The mean success of a learned algorithm's (seeds, episodes) 0/1 matrix and its table cell: the
    hierarchical-bootstrap interval (marked degenerate when it has no spread: every seed solved all or
    none of its episodes), the Wilson interval of the pooled episodes, and the IQM over seeds."""
    mean, lo, hi = hierarchical_interval(S)
    iqm, _, _ = iqm_interval(S.mean(axis=1))
    w_lo, w_hi = wilson(int(S.sum()), S.size)
    degenerate = " (degenerate)" if lo == hi else ""
    return mean, (f"{100 * mean:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]{degenerate}, pooled Wilson "
                  f"[{100 * w_lo:.1f}, {100 * w_hi:.1f}], IQM {100 * iqm:.1f}")  # fmt: skip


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
) -> tuple[str, list[GoalResult]]:
    """The project's goal (``GOAL_RULE``) from paired tests: the markdown and one ``GoalResult`` per
    (learned algorithm, goal tier). ``best`` maps (tier, row) to (mean success, median final error, time
    to success p50), ``outcomes`` to the (seeds, episodes) success and error matrices (and the
    time-to-success curve); ``tuning`` to the (success, mean steps) of the tuned rows on the tuning
    episodes (default: the tuned table's)."""
    goal_tiers = [t for t in GOAL_TIERS if t in tiers]
    if not learned or not goal_tiers:
        return "Goal check: no learned policies evaluated.", []
    tuning = tuning_scores(tuned, goal_tiers) if tuning is None else tuning
    lines = [f"**Goal check**: {GOAL_RULE}.", ""]
    results = []
    for algo in learned:
        for tier in goal_tiers:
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
    lines = ["# The result in brief", "",
             f"Generated by `make benchmark` at commit {commit} from the goal check (rule and tests: Benchmark "
             "below); test episodes, the baselines tuned on tuning episodes of their own.", ""]  # fmt: skip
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


#: The features part's suite: each env of the other visual features with its tiers (a tier, or (tier, env
#: kwargs)). Its rows are the registry's features-part baselines whose law runs on the env
#: (``baselines.benchmarked(env, "features")``), each tuned here over its law's grid (``Law.grid``, with the
#: options of ``Law.option_grids``). The homography-based law works on PointServo-v0's own points.
_FEATURE_TIERS = ("nominal", "large_rotation", "fov_critical", "noisy")
FEATURE_ENVS: dict[str, tuple[str | tuple[str, dict], ...]] = {
    "ibvs_gym/LineServo-v0": _FEATURE_TIERS,
    "ibvs_gym/EllipseServo-v0": _FEATURE_TIERS,
    "ibvs_gym/MomentServo-v0": _FEATURE_TIERS,
    "ibvs_gym/PointServo-v0": _FEATURE_TIERS,
    "ibvs_gym/StereoServo-v0": _FEATURE_TIERS,
    # a direct method's basin is local: the nominal tier, and the `near` tier (LOCAL_TIERS) with and
    # without image noise, in the OpenCV (warping) and MuJoCo renderings
    "ibvs_gym/PhotometricServo-v0": (
        "nominal",
        "near",
        ("near", {"image_noise": 5.0}),
        ("near", {"renderer": "mujoco"}),
    ),
}
FEATURE_TUNING_EPISODES = 100


def features_part(episodes: int, seed: int, out: Path, tuning_episodes: int = FEATURE_TUNING_EPISODES,
                  tiers: list[str] | None = None) -> str:  # fmt: skip
    """The other visual features' envs: each baseline tuned over the gain grid (``tuning_episodes``,
    seeds TUNING_SEED + i: max success, then min mean steps, then the smaller gain), then evaluated on
    the evaluation seeds, on each env's tiers (or ``tiers``); returns the markdown report."""
    from ibvs_gym.baselines import LAWS
    from ibvs_gym.evaluation import vector_env
    from ibvs_gym.tuning import GRIDS, TUNING_SEED, preference, tune_gain

    rows, records = [], []
    for env_id, env_tiers in FEATURE_ENVS.items():
        for entry in env_tiers if tiers is None else tiers:
            tier, env_kwargs = (entry, None) if isinstance(entry, str) else entry
            shown = ", ".join([tier, *(f"{k.replace('_', ' ')} {v}" for k, v in (env_kwargs or {}).items())])
            template = vector_env(1, tier, 250, env_kwargs, env_id=env_id)
            for name in benchmarked(env_id, "features"):
                b = BASELINES[name]
                option_grid = b.law.option_grids
                extras = [dict(zip(option_grid, v, strict=True)) for v in itertools.product(*option_grid.values())]
                candidates = []
                for extra in extras:
                    make = lambda g, b=b, t=template, e=extra: b.policy(t, g, **e)  # noqa: E731
                    tuned = tune_gain(make, GRIDS[b.law.grid], name, tier, tuning_episodes, env_id=env_id,
                                      env_kwargs=env_kwargs)  # fmt: skip
                    candidates.append((tuned, extra))
                # the same rule across the options (ties: the first, the smaller option)
                tuned, extra = max(candidates, key=lambda c: preference(c[0]))
                gain = tuned["gain"]
                shown_extra = "".join(f", {k} {v:g}" for k, v in extra.items())
                label = f"{name} (gain {gain:g}{shown_extra}, tuned: {100 * tuned['success']:.0f} %)"
                policy = b.policy(template, gain, **extra)
                recs = evaluate_batch(policy, label, [(tier, env_kwargs)], episodes, EVAL_SEED_BASE + seed,
                                      env_id=env_id)[0]  # fmt: skip
                records += [replace(r, tier=f"{env_id[9:]}:{shown}") for r in recs]
                m = summarize(recs)
                failures = ", ".join(f"{k} {v}" for k, v in sorted(m["failures"].items(), key=lambda kv: -kv[1]))
                interval = f"{100 * m['success']:.1f} [{100 * m['wilson_low']:.1f}, {100 * m['wilson_high']:.1f}]"
                rows.append([env_id[9:], shown, label, interval, fmt(m["steps_median"], ".0f"),
                             fmt(m["error_p50"], ".2f"), failures or "-"])  # fmt: skip
            template.close()
    (out / "features").mkdir(parents=True, exist_ok=True)
    write_text(out / "features" / "episodes.csv", episodes_csv(records))
    cases = reference_cases()
    write_text(out / "features" / "reference_cases.json", json.dumps(cases, indent=1) + "\n")
    table = markdown(["env", "tier", "policy", "success % [95 % Wilson]", "steps p50", "final error p50 (px)",
                      "failures"], rows)  # fmt: skip
    report = "\n".join(
        [
            "# The other visual features",
            "",
            f"{episodes} episodes per row, seeds {EVAL_SEED_BASE + seed} + i (the env part's starts); each baseline "
            f"tuned over the gain grid {GRIDS['gain']} (the photometric law over {GRIDS['photometric_gain']} and its "
            f"damping mu over {list(LAWS['photometric'].option_grids['mu'])}) on "
            f"{tuning_episodes} tuning episodes (seeds {TUNING_SEED} + i) of its tier. Success is the corners' pixel "
            "error within tolerance, as PointServo's. The photometric rows' `near` tier (LOCAL_TIERS: +-5 cm, "
            "+-20 deg about the optical axis, +-5 deg tilt) is a direct method's basin; the nominal tier's starts "
            "mostly lie outside it.",
            "",
            table,
            "",
            "## Reference cases",
            "",
            markdown(
                ["case", "setting", "control updates", "result"],
                [[str(c["case"]), str(c["setting"]), str(c["iterations"]), str(c["result"])] for c in cases],
            ),
        ]
    )
    write_text(out / "features" / "report.md", report + "\n")
    return report


def reference_cases() -> list[dict[str, object]]:
    """ViSP's moment-polygon and photometric examples, run here (the kinematic camera, dt = 0.04 s): the
    moments exact from the projected polygon and from MuJoCo's binary image, the photometric images by
    OpenCV's warping and by MuJoCo's textured plane."""
    from ibvs_gym.arm.textured_plane import MujocoPlaneRenderer, region_renderer
    from ibvs_gym.controllers.law import servo_law
    from ibvs_gym.controllers.photometric import photometric_twist
    from ibvs_gym.features.lines import plane_in_camera
    from ibvs_gym.features.moments import (
        image_moments,
        inverse_depth_plane,
        moment_features,
        moment_features_interaction_matrix,
        polygon_moments,
    )
    from ibvs_gym.features.photometric import (
        PlaneRenderer,
        image_gradients,
        luminance,
        luminance_interaction_matrix,
    )

    def visp_pose(t: list[float], thetau_deg: list[float]) -> np.ndarray:
        return se3.from_translation_thetau(np.array(t), np.radians(thetau_deg))

    def moved(T: np.ndarray, twist: np.ndarray) -> np.ndarray:
        return se3.inverse(se3.exp(twist * 0.04)) @ T

    def angle_deg(T: np.ndarray) -> float:
        return float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))))

    def pose_error(T: np.ndarray, T_star: np.ndarray) -> str:
        return f"{1000 * float(np.abs(T[:3, 3] - T_star[:3, 3]).max()):.3f} mm, {angle_deg(T):.3f} deg"

    rect = np.array([[-0.2, -0.1, 0.0], [0.2, -0.1, 0.0], [0.2, 0.1, 0.0], [-0.2, 0.1, 0.0]])
    K_moments = np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]])
    binary = region_renderer(K_moments, 640, 480, (0.4, 0.2))

    def polygon(T: np.ndarray, order: int) -> np.ndarray:
        return polygon_moments(desired_features(rect, T)[0], order)

    def rendered(T: np.ndarray, order: int) -> np.ndarray:
        return image_moments(binary.render(T) > 127, K_moments, order)

    T_star = visp_pose([0, 0, 1.0], [0, 0, 0])
    start = se3.inverse(visp_pose([-0.1, -0.1, 1.5], [-20, -20, -30]))[:3, 3]
    straight = float(np.linalg.norm(start - se3.inverse(T_star)[:3, 3]))
    cases: list[dict[str, object]] = []
    for moments, source in ((polygon, "exact, the projected polygon"),
                            (rendered, "MuJoCo's 640 x 480 binary image, f 600 px")):  # fmt: skip
        a_star = moments(T_star, 0)[0, 0]
        s_star = moment_features(moments(T_star, 3), a_star, 1.0)
        T = visp_pose([-0.1, -0.1, 1.5], [-20, -20, -30])
        path, updates, e = 0.0, 0, np.ones(6)
        while updates < 1500:
            M = moments(T, 4)
            e = moment_features(M, a_star, 1.0) - s_star
            if e @ e < 1e-8:
                break
            L = moment_features_interaction_matrix(M, inverse_depth_plane(plane_in_camera(T)), a_star, 1.0)
            T_next = moved(T, servo_law(e, L, interaction="current", gain=0.4))
            path += float(np.linalg.norm(se3.inverse(T_next)[:3, 3] - se3.inverse(T)[:3, 3]))
            T, updates = T_next, updates + 1
        cases.append({
            "case": f"ViSP servoMomentPolygon (0.4 x 0.2 m rectangle; moments {source})",
            "setting": "start (-0.1, -0.1, 1.5 m, theta u (-20, -20, -30) deg), goal 1 m parallel; x_n, y_n, a_n, "
                       "s_x, s_y, alpha; L current, lambda 0.4; stop at ||e||^2 < 1e-8",
            "iterations": updates,
            "result": f"camera path {path:.3f} m (straight line {straight:.3f} m); ||e||^2 {float(e @ e):.2g}; "
                      f"final error {pose_error(T, T_star)}",
        })  # fmt: skip
    binary.close()
    K = np.array([[870.0, 0, 160.0], [0, 870.0, 120.0], [0, 0, 1]])
    for renderer, source in ((PlaneRenderer(K, 320, 240), "OpenCV's warping"),
                             (MujocoPlaneRenderer(K, 320, 240), "MuJoCo's textured plane")):  # fmt: skip
        I_star = renderer.render(T_star)
        L_star = luminance_interaction_matrix(*image_gradients(I_star), K, 1.0)
        T = visp_pose([0, 0, 1.2], [15, -5, 20])
        ssd, updates = math.inf, 0
        for updates in range(400):  # ViSP counts its iterations from 1: update k is its iteration k + 1
            e = luminance(renderer.render(T)) - luminance(I_star)
            ssd = float(e @ e)
            if ssd < 1e4:
                break
            T = moved(T, photometric_twist(e, L_star, 30.0, 0.01 if updates + 1 <= 90 else 1e-4))
        getattr(renderer, "close", lambda: None)()
        cases.append({
            "case": f"ViSP photometricVisualServoing (scikit-image's camera texture, 320 x 240; {source})",
            "setting": "K (870, 870, 160, 120), plane at 1 m, start (0, 0, 1.2 m, theta u (15, -5, 20) deg); "
                       "lambda 30, Levenberg-Marquardt mu 0.01 then 1e-4 after 90 iterations; stop at SSD < 1e4",
            "iterations": updates,
            "result": f"SSD {ssd:.0f}; final error {pose_error(T, T_star)}",
        })  # fmt: skip
    return cases


def update_readme(path: Path, reports: dict[str, str]) -> None:
    """Replace the text between ``<!-- benchmark:NAME -->`` and ``<!-- /benchmark:NAME -->`` with the
    report NAME, its top-level heading dropped (the README has its own)."""
    for name, report in reports.items():
        body = "\n".join(line for line in report.splitlines() if not line.startswith("# ")).strip()
        try:
            replace_block(path, f"benchmark:{name}", body.replace("\n## ", "\n### "))
        except ValueError as exc:
            raise SystemExit(f"--readme: {exc}") from None


def fmt(x: float, spec: str = ".3g") -> str:
    return "-" if not math.isfinite(x) else format(x, spec)


def median(xs: list[float]) -> float:
    return float(np.median(xs)) if xs else math.nan


#: What --quick sets (later arguments win, so these override the command line's).
QUICK = ("--episodes", "30", "--goal-episodes", "30", "--tiers", "nominal,large_rotation_noisy,flip_noisy",
         "--robust-episodes", "10", "--arm-episodes", "5", "--feature-tuning-episodes", "10",
         "--feature-tiers", "nominal")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="The ibvs-gym benchmark")
    parser.add_argument("--parts", default="analytic,env,robustness,arm,features",
                        help="comma-separated: analytic, env, robustness, arm, features (default all)")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=200, help="episodes per tier / random starts (200)")
    parser.add_argument("--seed", type=int, default=0, help="seed offset of the episodes (default 0)")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder (default results/)")
    parser.add_argument("--checkpoints", type=Path, default=Path("checkpoints/PointServo-v0"),
                        help="the shipped learned policies (default checkpoints/PointServo-v0)")  # fmt: skip
    parser.add_argument("--no-learned", action="store_true", help="evaluate the analytic policies only")
    parser.add_argument("--goal-episodes", type=int, default=500,
                        help="episodes on the goal check's tiers, at least --episodes (500)")  # fmt: skip
    parser.add_argument("--robust-episodes", type=int, default=100, help="episodes per robustness level (100)")
    parser.add_argument("--arm-episodes", type=int, default=100, help="episodes per row of the arm part (100)")
    parser.add_argument("--feature-tiers", default=None, help="comma-separated tiers of the features part (default: "
                        f"{','.join(_FEATURE_TIERS)})")  # fmt: skip
    parser.add_argument("--feature-tuning-episodes", type=int, default=FEATURE_TUNING_EPISODES,
                        help=f"tuning episodes per gain of the features part ({FEATURE_TUNING_EPISODES})")  # fmt: skip
    parser.add_argument("--tiers", default=None, help="comma-separated tiers of the env part (default all)")
    parser.add_argument(
        "--readme", type=Path, default=None, help="also replace the generated tables between the markers in this README"
    )
    quick = f"a smoke run in under a minute: {' '.join(QUICK)}, and each learned policy's first seed"
    parser.add_argument("--quick", action="store_true", help=quick)
    args = parser.parse_args(argv)
    if args.quick:
        args = parser.parse_args([*(argv if argv is not None else sys.argv[1:]), *QUICK])
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = set(parts) - {"analytic", "env", "robustness", "arm", "features"}
    if unknown:
        parser.error(f"--parts: unknown {sorted(unknown)}; choose from analytic, env, robustness, arm, features")
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.goal_episodes < 1:
        parser.error("--goal-episodes must be >= 1")
    if args.robust_episodes < 1:
        parser.error("--robust-episodes must be >= 1")
    if args.arm_episodes < 1:
        parser.error("--arm-episodes must be >= 1")
    if args.feature_tuning_episodes < 1:
        parser.error("--feature-tuning-episodes must be >= 1")
    tiers = None if args.tiers is None else [t for t in args.tiers.split(",") if t]
    if tiers is not None and (not tiers or set(tiers) - set(TIERS)):
        parser.error(f"--tiers: choose from {', '.join(TIERS)}")
    t0 = time.perf_counter()
    if not args.no_learned:
        import torch

        # one thread: the learned policies' batches are small and this machine has 2 cores (torch's
        # default of one thread per core loses to the other work on them)
        torch.set_num_threads(1)
    reports = {}
    laps: list[str] = []
    last = [t0]

    def lap(part: str) -> None:
        now = time.perf_counter()
        laps.append(f"{part} {now - last[0]:.1f} s")
        last[0] = now

    # Every part writes into a staging folder beside --out, which replaces the parts that ran when all of
    # them are done (the other parts of an earlier run are kept); a kill or a failed write leaves --out
    # as it was. --out is refused before any computation if it holds a file the benchmark did not write.
    meta = {"commit": git_commit(), "argv": sys.argv if argv is None else ["agents/benchmark.py", *argv]}
    with contextlib.ExitStack() as stack:
        try:
            stage = stack.enter_context(results_folder(args.out, parts, meta))
        except ResultsFolderError as exc:
            parser.error(str(exc))
        if "analytic" in parts:
            reports["analytic"] = analytic_part(args.episodes, args.seed, stage)
            lap("analytic")
        ckpt = None if args.no_learned else args.checkpoints
        learned = load_learned(ckpt, 1 if args.quick else None) if {"env", "robustness", "arm"} & set(parts) else {}
        if "env" in parts:
            reports["tuning"] = tuning_report()
            write_text(stage / "env" / "tuning.md", reports["tuning"])
            reports["env"], goal_results = env_part(args.episodes, args.seed, stage, learned, tiers, args.goal_episodes)
            reports["summary"] = summary_report(goal_results, git_commit())
            write_text(stage / "env" / "summary.md", reports["summary"])
            if ckpt is not None:
                reports["learning"] = learning_part(ckpt, stage)
            lap("env")
        if "robustness" in parts:
            reports["robustness"] = robustness_part(args.robust_episodes, args.seed, stage, learned)
            lap("robustness")
        if "arm" in parts:
            arm_ckpt = None if args.no_learned else ARM_CHECKPOINTS
            reports["arm"] = arm_part(args.arm_episodes, args.seed, stage, learned, arm_ckpt)
            lap("arm")
        if "features" in parts:
            feature_tiers = None if args.feature_tiers is None else [t for t in args.feature_tiers.split(",") if t]
            reports["features"] = features_part(args.episodes, args.seed, stage, args.feature_tuning_episodes,
                                                feature_tiers)  # fmt: skip
            lap("features")
    if args.readme is not None:
        update_readme(args.readme, reports)
    print(f"wrote {args.out}/ in {time.perf_counter() - t0:.1f} s ({', '.join(laps)})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
