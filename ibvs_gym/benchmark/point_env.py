"""Part 2, ``env``: the baselines (untuned and tuned), a zero-action reference and the learned policies
through PointServo-v0 on every tier, the goal check and the plots."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ibvs_gym._io import git_commit, write_text
from ibvs_gym.baselines import BASELINES, benchmarked, has_tuned, tuned_policy
from ibvs_gym.benchmark.common import (
    EVAL_SEED_BASE,
    episodes_csv,
    fmt,
    markdown,
    median,
    pool_seeds,
    zero_policy,
)
from ibvs_gym.benchmark.goal import GOAL_TIERS, GoalResult, goal_check, learned_success, pick_baseline, tuning_scores
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.envs import TIERS, PointServoVectorEnv
from ibvs_gym.envs.scenarios import SEPARATING_TIERS, get_tier
from ibvs_gym.evaluation import Episode, Trajectory, evaluate_job, rollout, stateless, summarize
from ibvs_gym.stats import time_to_success


def env_policies(venv: PointServoVectorEnv) -> dict[str, object]:
    """The registered baselines that the env benchmark evaluates (``baselines.benchmarked()``), built from the env."""
    return {name: BASELINES[name].policy(venv) for name in benchmarked()}


Learned = dict[str, list[tuple[int, object]]]


@dataclass
class AnalyticRows:
    """The analytic rows of the env part. Each policy is built once per (row label, gain) and evaluated on
    every tier it serves in one batch (``groups``: (label, gain key) -> (policy, tiers)); ``labels`` are each
    tier's row labels in order, ``policy_of`` (tier, label) -> policy, and ``untuned`` the baselines with no
    tuned gain for some tiers (name -> tiers)."""

    groups: dict[tuple[str, str], tuple[object, list[str]]]
    labels: dict[str, list[str]]
    policy_of: dict[tuple[str, str], object]
    untuned: dict[str, list[str]]


def analytic_rows(tiers: list[str], template: PointServoVectorEnv, untuned: bool = True) -> AnalyticRows:
    """Per tier: the registry's env baselines at their default gains (labelled "untuned"; not on the
    separating tiers, where the earlier tables had none, nor anywhere with ``untuned=False``), at the gains
    tuned for the tier on tuning seeds of their own (``ibvs_gym.tuning``; a baseline with no tuned entry
    shown untuned instead), and the do-nothing reference. A tier with a target of its own
    (``Tier.object_points``) gets policies built from an env of that tier (PBVS needs the target's model)."""
    from ibvs_gym.baselines import tuned_gain
    from ibvs_gym.controllers.gains import gain_to_json

    rows = AnalyticRows({}, {tier: [] for tier in tiers}, {}, {})
    # a stateless policy acts on the running rows only (evaluate_batch's live_only); the continuous start
    # keeps a clock per row, which that would break
    assert not any(BASELINES[n].options.get("continuous_start") for n in benchmarked())
    own: dict[str, PointServoVectorEnv] = {}  # the templates of the tiers with targets of their own
    for tier in tiers:
        t_env = template
        if get_tier(tier).object_points is not None:
            t_env = own[tier] = PointServoVectorEnv(1, tier=tier)
        target = tier if tier in own else ""  # a policy is shared between tiers of the same target only
        defaults = env_policies(t_env)  # the registry's env baselines at their default gains
        entries: list[tuple[str, str, str | None]] = []
        if untuned and tier not in SEPARATING_TIERS:
            entries += [(f"{n} (untuned)", f"default{target}", None) for n in defaults]
        for n in defaults:
            if has_tuned(n, tier):
                entries.append((f"{n} (tuned)", json.dumps(gain_to_json(tuned_gain(n, tier))) + target, tier))
            else:  # a law registered since the table was tuned: shown at its registry gain, said so
                rows.untuned.setdefault(n, []).append(tier)
                if tier in SEPARATING_TIERS or not untuned:
                    entries.append((f"{n} (untuned)", f"default{target}", None))
        entries.append(("zero action", target, None))
        for label, key, tuned_tier in entries:
            rows.labels[tier].append(label)
            if (label, key) not in rows.groups:
                name = label.rsplit(" (", 1)[0]
                if label == "zero action":
                    policy: object = zero_policy(t_env)
                elif tuned_tier is None:
                    policy = defaults[name]
                else:
                    policy = tuned_policy(name, t_env, tuned_tier)
                rows.groups[(label, key)] = (policy, [])
            rows.groups[(label, key)][1].append(tier)
            rows.policy_of[(tier, label)] = rows.groups[(label, key)][0]
    return rows


def call(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``: the one job function of ``evaluate_rows``'s map, whose jobs are of two kinds."""
    return fn(*args)


def rollouts(policy: object, tier: str, seed: int, count: int) -> list[Trajectory]:
    """``count`` episodes of ``policy`` on ``tier`` recorded step by step, seeds ``seed``, ``seed + 1``, ...
    (``evaluation.rollout``), for the plots."""
    return [rollout(policy, tier, seed + i) for i in range(count)]


def evaluate_rows(
    rows: AnalyticRows,
    learned: Learned,
    tiers: list[str],
    count: dict[str, int],
    seed: int,
    runner: Runner,
    extra: Sequence[tuple[str, Callable[..., Any], tuple[Any, ...]]] = (),
    desc: str = "env part",
    only: dict[str, set[str]] | None = None,
) -> tuple[list[Episode], list[Any]]:
    """Every analytic row's and every learned seed's episodes (``count[tier]`` each, seeds
    ``EVAL_SEED_BASE + seed + i``: paired across policies), each row one job of ``runner``. A stateless
    policy (``policy.stateless``, the learned networks too) acts on the running rows only, with the same
    actions; a stateful one (the tracking laws) keeps every row in its place. The learned policies (trained
    on ViSP's square) run on the tiers whose observation has that target's size only. ``extra``: more jobs
    (label, function, arguments) for the same workers, whose results come second, in order (the plots'
    rollouts: run beside the rows, they are not left to this process after them). ``desc``: the progress bar's
    name. ``only``: {learned algorithm: the tiers it runs on} for those that run on some of ``tiers`` only."""
    jobs: list[tuple] = []
    labels: list[str] = []
    for (label, _), (policy, on) in rows.groups.items():
        live = stateless(policy)
        args = (policy, label, [(t, None) for t in on], [count[t] for t in on], EVAL_SEED_BASE + seed, live)
        jobs.append((evaluate_job, *args))
        labels.append(f"{label} on {', '.join(on)}")
    square = PointServoVectorEnv(1).config.n_points
    runs = [(tier, None) for tier in tiers if learned_fits(tier, square)]
    for algo, seeds in learned.items():
        on = [r for r in runs if only is None or algo not in only or r[0] in only[algo]]
        if not on:
            continue
        for s, policy in seeds:
            live = stateless(policy)  # a network on stacked frames keeps its rows in place
            args = (policy, f"{algo} seed {s}", on, [count[t] for t, _ in on], EVAL_SEED_BASE + seed, live)
            jobs.append((evaluate_job, *args))
            labels.append(f"{algo} seed {s}")
    n_rows = len(jobs)
    for label, fn, fn_args in extra:
        jobs.append((fn, *fn_args))
        labels.append(label)
    out = runner.map(call, jobs, desc, labels)
    return [r for batch in out[:n_rows] for recs in batch for r in recs], out[n_rows:]


def learned_fits(tier: str, n_points: int) -> bool:
    """Whether a policy for the observation of ``n_points`` points (the square target's) can act on ``tier``:
    the observation's layout is fixed by the number of points (``ObservationLayout``), and a tier with a target
    of its own may have another."""
    pts = get_tier(tier).object_points
    return pts is None or len(pts) == n_points


@dataclass
class Tables:
    """The env part's aggregates: the main table's rows, the servoing metrics' and the tracking tier's;
    ``best`` (tier, row) -> (mean success, median final error, time to success p50) and ``outcomes`` (tier,
    row) -> (the (seeds, episodes) success and final-error matrices, the time-to-success curve), which the
    goal check and the plots read."""

    rows: list[list[str]]
    servo: list[list[str]]
    track: list[list[str]]
    best: dict[tuple[str, str], tuple[float, float, float]]
    outcomes: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]]


def aggregate(records: list[Episode], labels: dict[str, list[str]], learned: Learned, tiers: list[str]) -> Tables:
    """The tables of every tier's rows: the analytic ones (``labels``) and each learned algorithm's, its
    seeds paired by episode."""
    t = Tables([], [], [], {}, {})
    where: dict[tuple[str, str], list[int]] = {}  # (tier, policy) -> its records' places, grouped once
    for i, r in enumerate(records):
        where.setdefault((r.tier, r.policy), []).append(i)
    for tier in tiers:
        for name in list(labels[tier]) + list(learned):
            seeds = [s for s, _ in learned.get(name, [])]
            names = [name] if not seeds else [f"{name} seed {s}" for s in seeds]
            recs = [records[i] for i in sorted(i for n in names for i in where.get((tier, n), []))]
            if not recs:  # a learned algorithm that cannot act on this tier's observation
                continue
            per = [sorted((r for r in recs if r.policy == lab), key=lambda r: r.episode) for lab in names]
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
            t.best[(tier, name)] = (mean, s_["error_p50"], t50)
            t.outcomes[(tier, name)] = (S, E, tts)
            t.rows.append(
                [
                    tier,
                    name,
                    success,
                    f"{100 * tts[25]:.0f} / {100 * tts[50]:.0f} / {100 * tts[100]:.0f}",
                    fmt(t50, ".0f"),
                    f"{fmt(s_['error_p50'], '.2f')} / {fmt(s_['error_p95'], '.2f')}",
                    fmt(s_["depth_excursion_median"], ".2f"),
                    fmt(s_["path_ratio_median"], ".2f"),
                    fmt(s_["effort_median"], ".2f"),
                    ", ".join(f"{k} {v}" for k, v in sorted(s_["failures"].items())) or "-",
                ]
            )
            if tier in ("nominal", *SEPARATING_TIERS) and (name.endswith("(tuned)") or seeds):
                med = lambda key, recs=recs: median([getattr(r, key) for r in recs if math.isfinite(getattr(r, key))])  # noqa: E731
                t.servo.append(
                    [
                        tier,
                        name,
                        fmt(med("peak_action"), ".2f"),
                        f"{100 * np.mean([r.saturated_fraction for r in recs]):.0f}",
                        fmt(med("image_straightness"), ".2f"),
                        fmt(med("min_border_px"), ".0f"),
                        fmt(med("max_cond_L"), ".0f"),
                        f"{fmt(med('final_position_error_mm'), '.1f')} / {fmt(med('final_rotation_error_deg'), '.2f')}",
                    ]
                )
            if get_tier(tier).tracking:
                rms = [r.rms_pixel_error for r in recs if math.isfinite(r.rms_pixel_error)]
                within = 100 * np.mean([r.time_in_tolerance for r in recs])
                t.track.append([name, fmt(median(rms), ".2f"), f"{within:.1f}", f"{100 * mean:.1f}"])
    return t


def report_text(
    tables: Tables,
    goal: str,
    untuned: dict[str, list[str]],
    episodes: int,
    seed: int,
    goal_episodes: int,
    defaults: bool = True,
) -> str:
    """The env part's markdown: what was run and how it is summarised, the tables, the goal check; ``defaults``:
    whether the rows include the baselines at their registry gains."""
    table = markdown(
        [
            "tier",
            "policy",
            "success % [95% CI]",
            "solved by step 25 / 50 / 100 (%)",
            "time to success p50",
            "final px error p50 / p95",
            "max depth / start",
            "path / straight",
            "effort",
            "failures",
        ],
        tables.rows,
    )
    track_table = markdown(
        [
            "policy",
            "RMS px error over the episode (median)",
            "time within tolerance %",
            "within tolerance at the last step %",
        ],
        tables.track,
    )
    servo_table = markdown(
        [
            "tier",
            "policy",
            "peak abs(a)",
            "steps at a twist limit %",
            "image path / chord",
            "min border px",
            "max cond(L)",
            "final camera error mm / deg",
        ],
        tables.servo,
    )
    not_tuned = "".join(
        f" Not tuned yet (`agents/tune_baselines.py`), so shown at its registry gain only: {n} on {', '.join(t)}."
        for n, t in untuned.items()
    )
    return (
        f"# Policies in PointServo-v0\n\ncommit {git_commit()}, `agents/benchmark.py --episodes {episodes} "
        f"--seed {seed}`; {episodes} paired episodes per tier and policy ({max(episodes, goal_episodes)} on the goal "
        f"check's tiers {', '.join(GOAL_TIERS)}; seeds {EVAL_SEED_BASE + seed} + i, "
        f"disjoint from training and validation), 250-step limit, success when every point is within 2 px. "
        + (
            "Analytic baselines twice: at the registry's default gains (untuned) and at the gains tuned for the tier "
            "on tuning episodes of their own"
            if defaults
            else "Analytic baselines at the gains tuned for the tier on tuning episodes of their own (`--untuned` adds "
            "them at the registry's default gains)"
        )
        + " (tuned; grid and choice in `ibvs_gym/data/tuned_baselines.json`, `agents/tune_baselines.py`). "
        "Success: 95 % Wilson interval for the analytic policies; for the learned ones the mean over training "
        "seeds and episodes with a 95 % hierarchical-bootstrap interval (seeds, then episodes within seeds; "
        "`ibvs_gym.stats`), marked degenerate where it has no spread (every seed solved all or none of its "
        "episodes: the bootstrap then says nothing about what the episodes can support), beside it the 95 % "
        "Wilson interval of all seeds' episodes pooled (which counts the episodes as independent draws, so it "
        "ignores the spread between seeds), and the interquartile mean over seeds (rliable's IQM, "
        "`ibvs_gym.stats.iqm_interval`); "
        "their other columns pooled over seeds. Solved by step "
        "t: the fraction of all episodes that reached success by then (time-to-success curve; a failure never "
        "counts); time to success p50: the step by which half of all episodes were solved. Final pixel "
        "error over all episodes (behind-camera failures excluded); effort = sum of ||a||^2 dt."
        + not_tuned
        + f"\n\n{table}\n\n"
        f"Servoing metrics (medians over episodes; cond(L) of the true point interaction matrix along the "
        f"path; the final camera pose error against the desired pose):\n\n{servo_table}\n\n"
        f"Tracking (the target moves; episodes never end on success):\n\n{track_table}\n\n{goal}\n\n"
        f"Plots in `env/plots/` of the output folder: success_vs_rotation.png, time_to_success_*.png, "
        f"image_trajectories_*.png, camera_paths_*.png, error_curves_nominal.png.\n"
    )


def plot_rollouts(
    rows: AnalyticRows, learned: Learned, tiers: list[str], seed: int
) -> dict[tuple[str, str], tuple[str, Callable[..., Any], tuple[Any, ...]]]:
    """The plots' rollout jobs ((tier, policy label) -> ``evaluate_rows`` extra job): IBVS current (tuned) and
    each learned algorithm's first seed, one episode on large_rotation and 30 on nominal (the error curves),
    from the rows' first seed on."""
    first = {f"{algo} seed {seeds[0][0]}": seeds[0][1] for algo, seeds in learned.items()}
    jobs = {}
    for tier, n in (("nominal", 30), ("large_rotation", 1)):
        if tier in tiers:
            for name, policy in {
                "IBVS current (tuned)": rows.policy_of[(tier, "IBVS current (tuned)")],
                **first,
            }.items():
                jobs[(tier, name)] = (f"plots: {name} on {tier}", rollouts, (policy, tier, EVAL_SEED_BASE + seed, n))
    return jobs


#: The rotation plot's two ranges, each from its noise-free tier or, where that did not run (``--quick``,
#: ``--tiers``), its noisy one: nominal's rotations (up to 60 deg) and large_rotation's (90 to 180 deg).
ROTATION_TIERS = (("nominal", "noisy"), ("large_rotation", "large_rotation_noisy"))


def rotation_tiers(tiers: list[str]) -> list[str]:
    """The tiers of ``tiers`` the rotation plot draws (``ROTATION_TIERS``)."""
    return [next(t for t in pair if t in tiers) for pair in ROTATION_TIERS if set(pair) & set(tiers)]


def plots(
    out_plots: Path,
    records: list[Episode],
    tables: Tables,
    rows: AnalyticRows,
    tuned: list[str],
    learned: Learned,
    tiers: list[str],
    template: PointServoVectorEnv,
    rolled: dict[tuple[str, str], list[Trajectory]],
) -> None:
    """The env part's figures: success against the rotation, image trajectories and camera paths, error
    curves on nominal (from ``rolled``: ``plot_rollouts``'s episodes), and the time-to-success curves of the
    tuning's first baseline, IBVS current and the learned algorithms."""
    from ibvs_gym.report import (
        camera_paths,
        error_curves,
        image_trajectories,
        success_vs_rotation,
        time_to_success_curves,
    )

    out_plots.mkdir(parents=True, exist_ok=True)
    shown = ["IBVS current (tuned)", "IBVS mean (tuned)", "PBVS camera (tuned)"]
    drawn = rotation_tiers(tiers)
    rot_records = pool_seeds([r for r in records if r.tier in drawn], list(learned))
    rotation = out_plots / "success_vs_rotation.png"
    success_vs_rotation(rot_records, shown + list(learned), rotation, tiers=", ".join(drawn))
    for tier in [t for t in ("nominal", "large_rotation") if t in tiers]:
        trajs = {name: episodes[0] for (on, name), episodes in rolled.items() if on == tier}
        image_trajectories(
            trajs,
            template.config.camera.width,
            template.config.camera.height,
            out_plots / f"image_trajectories_{tier}.png",
        )
        camera_paths(trajs, out_plots / f"camera_paths_{tier}.png")
    if "nominal" in tiers:
        curves = {name: [e.pixel_error for e in episodes] for (on, name), episodes in rolled.items() if on == "nominal"}
        error_curves(curves, out_plots / "error_curves_nominal.png")
    for tier in [t for t in ("nominal", "noisy", *SEPARATING_TIERS) if t in tiers]:
        top = pick_baseline(tier, tuned, tuning_scores(tuned, [tier]))  # chosen on the tuning episodes
        shown_curves = {n: tables.outcomes[(tier, n)][2] for n in [top, "IBVS current (tuned)", *learned]}
        time_to_success_curves(shown_curves, tier, out_plots / f"time_to_success_{tier}.png")


def env_part(
    episodes: int,
    seed: int,
    out: Path,
    learned: Learned,
    tiers: list[str] | None = None,
    goal_episodes: int = 500,
    runner: Runner | None = None,
    untuned: bool = True,
) -> tuple[str, list[GoalResult]]:
    """The baseline and learned policies through the env on every tier (or ``tiers``): built
    (``analytic_rows``), evaluated (``evaluate_rows``), aggregated (``aggregate``), checked against the goal
    (``goal.goal_check``), written (``report_text``, env/episodes.csv and .json, env/goal.json) and drawn
    (``plots``); returns the markdown report and the goal check's results. ``runner``: where the rows'
    jobs run (default: here, one after the other). ``untuned``: also every baseline at its registry gain (the
    full suite's rows; the default suite's tuned rows alone are what the goal check compares with)."""
    tiers = list(TIERS) if tiers is None else tiers
    template = PointServoVectorEnv(1)
    rows = analytic_rows(tiers, template, untuned)
    # the goal tiers with at least goal_episodes, so that each seed's paired test has as many
    count = {tier: max(episodes, goal_episodes) if tier in GOAL_TIERS else episodes for tier in tiers}
    shown = plot_rollouts(rows, learned, tiers, seed)
    records, rolled = evaluate_rows(rows, learned, tiers, count, seed, runner or Runner(), list(shown.values()))
    tables = aggregate(records, rows.labels, learned, tiers)
    labels = rows.labels
    tuned = [n for n in labels[tiers[0]] if n.endswith("(tuned)") and all(n in labels[t] for t in tiers)]
    goal, goal_results = goal_check(tables.best, tables.outcomes, tuned, list(learned), tiers)
    report = report_text(tables, goal, rows.untuned, episodes, seed, goal_episodes, untuned)
    print(report, flush=True)  # before anything is written: a failed write loses no result
    write_text(out / "env" / "report.md", report)
    write_text(out / "env" / "episodes.csv", episodes_csv(records))
    # one record a line, each by json's C encoder (an indent makes it use its Python one: 4.1 s -> 2.3 s here)
    write_text(out / "env" / "episodes.json", "[\n" + ",\n".join(json.dumps(r.as_dict()) for r in records) + "\n]\n")
    plots(
        out / "env" / "plots",
        records,
        tables,
        rows,
        tuned,
        learned,
        tiers,
        template,
        dict(zip(shown, rolled, strict=True)),
    )
    write_text(out / "env" / "goal.json", json.dumps([vars(r) for r in goal_results], indent=1, allow_nan=True) + "\n")
    return report, goal_results


def tuning_report() -> str:
    """The tuned gains per tier (ibvs_gym/data/tuned_baselines.json) as markdown: choice and grid."""
    from ibvs_gym.baselines import TUNED_PATH

    table = json.loads(TUNED_PATH.read_text())

    def show(g):
        return (
            f"adaptive({g['gain_at_zero']:g}, {g['gain_at_inf']:g}, {g['slope_at_zero']:g})"
            if isinstance(g, dict)
            else f"{g:g}"
        )

    rows = []
    for tier, res in table["tiers"].items():
        for name, r in res.items():
            near = sorted(r["grid"], key=lambda x: (-x["success"], x["steps_mean"]))[1:3]
            rows.append(
                [
                    tier,
                    name + (f" (run {r['run']})" if "run" in r else ""),
                    show(r["gain"]),
                    f"{100 * r['success']:.1f}",
                    f"{r['steps_mean']:.1f}",
                    "; ".join(f"{show(x['gain'])}: {100 * x['success']:.1f} %, {x['steps_mean']:.1f}" for x in near),
                ]
            )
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
        + "".join(
            f"Rows marked (run {k}) were tuned again by `{run['command'].strip()}` at commit {run['commit']} "
            f"(`--merge`: {sum(len(v) for v in run['tuned'].values())} rows, on the same episodes and grids).\n\n"
            for k, run in enumerate(table.get("runs", []), start=1)
        )
        + markdown(
            ["tier", "baseline", "tuned gain", "success %", "mean steps", "next best (gain: success, steps)"], rows
        )
        + "\n"
    )
