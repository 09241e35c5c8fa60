"""Tune the baselines of a benchmark part per tier (``ibvs_gym.tuning``) and write the table the benchmark reads.

Writes ``ibvs_gym/data/tuned_baselines.json`` (the env part on PointServo-v0), or
``tuned_baselines_<env>.json`` (``--env``: the arm's, or a feature env's with ``--part features``): the
chosen gain (and options) per tier and baseline, with the whole grid's scores, the seeds and the
commit; prints the grid as markdown. The features part's tiers are its suite's entries
(``ibvs_gym.benchmark.features.FEATURE_ENVS``, e.g. "near, image noise 5.0").

The tiers are tuned side by side, one per worker process (``--workers``, default one per usable core):
each tier's result is that of a serial run (its episodes are seeded), so the table does not depend on it.

Usage: .venv/bin/python agents/tune_baselines.py [--episodes 200] [--tiers nominal,noisy] [--workers 2]
       (--tiers "nominal;nominal, lighting 0.5": ";" between labels that hold commas)
       .venv/bin/python agents/tune_baselines.py --part features --env ibvs_gym/LineServo-v0
       .venv/bin/python agents/tune_baselines.py --part impedance   (ImpedanceServo-v0's vision-impedance law,
       ``ibvs_gym.contact_evaluation``: ``ibvs_gym/data/tuned_impedance.json``)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

from ibvs_gym import tuning
from ibvs_gym._io import git_commit, loaded_sources, write_text
from ibvs_gym.baselines import PARTS, benchmarked, tuned_path
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.envs import TIERS
from ibvs_gym.envs.scenarios import ASSUMPTION_TIERS
from ibvs_gym.tuning import tune


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _tune_tier(tier: str, names: list[str] | None, episodes: int, env_id: str | None,
               env_kwargs: dict[str, Any] | None, part: str) -> tuple[dict[str, Any], list[str]]:  # fmt: skip
    """One tier's tuning, as a worker's job (module-level: the pool pickles it), and the package's sources
    its process has loaded (the table's ``depends_on`` is their union over the workers)."""
    out = tune(tier, names, episodes=episodes, env_id=env_id, env_kwargs=env_kwargs, part=part, progress=_progress)
    return out, loaded_sources()


def _tune_contact_tier(tier: str, episodes: int) -> tuple[dict[str, Any], list[str]]:
    """One ImpedanceServo tier's tuning (``contact_evaluation.tune``), as a worker's job, with the loaded sources."""
    from ibvs_gym import contact_evaluation

    return contact_evaluation.tune(tier, episodes, progress=_progress), loaded_sources()


def tune_contact(args: argparse.Namespace, argv: list[str] | None, parser: argparse.ArgumentParser) -> int:
    """``--part impedance``: the vision-impedance law per ImpedanceServo tier (``contact_evaluation.TUNED_PATH``)."""
    from ibvs_gym import contact_evaluation
    from ibvs_gym.envs.impedance_task import TIERS as CONTACT_TIERS

    if args.env not in (None, contact_evaluation.ENV_ID) or args.baselines or args.merge:
        parser.error("--part impedance: tunes ImpedanceServo-v0's one law per tier (no --env, --baselines, --merge)")
    tiers = list(CONTACT_TIERS) if args.tiers is None else [t.strip() for t in args.tiers.split(",") if t.strip()]
    if not tiers or set(tiers) - set(CONTACT_TIERS):
        parser.error(f"--tiers: unknown {sorted(set(tiers) - set(CONTACT_TIERS))}; choose from {list(CONTACT_TIERS)}")
    episodes = 100 if args.episodes is None else args.episodes
    if episodes < 10:
        parser.error("--episodes must be >= 10")
    t0, commit = time.perf_counter(), git_commit()
    workers = len(os.sched_getaffinity(0)) if args.workers is None else args.workers
    if workers < 1:
        parser.error("--workers must be >= 1")
    with Runner(min(workers, len(tiers))) as runner:
        done = runner.map(_tune_contact_tier, [(t, episodes) for t in tiers], "tuning", tiers)
    results = {t: r for t, (r, _) in zip(tiers, done, strict=True)}
    sources = sorted(set(loaded_sources()).union(*(loaded for _, loaded in done)))
    command = "agents/tune_baselines.py " + " ".join(argv if argv is not None else sys.argv[1:])
    table = contact_evaluation.table(results, episodes, command, commit, sources)
    print("| tier | stage | parameters | success % | mean steps | mean peak force (N) |\n|---|---|---|---|---|---|")
    for tier, res in results.items():
        for stage, rows in res["stages"].items():
            for r in rows:
                mark = " (chosen)" if all(res["params"][k] == v for k, v in r["params"].items()) else ""
                print(f"| {tier} | {stage} | {json.dumps(r['params'])}{mark} | {100 * r['success']:.1f} | "
                      f"{r['steps_mean']:.1f} | {r['peak_force_mean']:.2f} |")  # fmt: skip
    write_text(contact_evaluation.TUNED_PATH, json.dumps(table, indent=1) + "\n")
    print(f"wrote {contact_evaluation.TUNED_PATH} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    from ibvs_gym.benchmark.features import (
        FEATURE_ENVS,
        FEATURE_TUNING_EPISODES,
        episodes_of,
        suite_entries,
        tier_label,
        tuned_on,
    )

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=None,
                        help=f"episodes per tier and grid point (200; features {FEATURE_TUNING_EPISODES}, "
                             "at most the env's features.EPISODE_CAPS)")  # fmt: skip
    parser.add_argument("--tiers", default=None, help="comma-separated tiers (default all of the part's)")
    parser.add_argument("--env", default=None, help="another env id (e.g. ibvs_gym/ArmServo-v0): its own table")
    parser.add_argument("--part", default="env", choices=(*PARTS, "impedance"),
                        help="the benchmark part whose baselines to tune")  # fmt: skip
    parser.add_argument("--baselines", default=None, help="comma-separated baselines (default every one of the part)")
    parser.add_argument("--merge", action="store_true",
                        help="replace only the rows this run tunes in the table (each says which run)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=None,
                        help="processes tuning tiers side by side (default: one per usable core; 1: here)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.part == "impedance":
        return tune_contact(args, argv, parser)
    env_id = args.env or "ibvs_gym/PointServo-v0"
    if args.part == "features":
        if env_id not in FEATURE_ENVS:
            parser.error(f"--env: the features part runs on {sorted(FEATURE_ENVS)}, got {env_id!r}")
        # the entries tuned on their own (the keypoint envs' appearance tiers run at their nominal tier's gains)
        entries = {tier_label(t, kw): (t, kw) for t, kw in suite_entries(env_id) if tuned_on(env_id, t, kw) ==
                   tier_label(t, kw)}  # fmt: skip
    else:
        entries = {t: (t, None) for t in (*TIERS, *ASSUMPTION_TIERS)}
    # the features part's labels hold commas ("nominal, lighting 0.5"): a list of them is separated by ";"
    # (one label alone, commas and all, is taken as it is)
    sep = ";" if args.tiers is not None and ";" in args.tiers else ","
    tiers = list(entries) if args.tiers is None else [t.strip() for t in args.tiers.split(sep) if t.strip()]
    if args.tiers is not None and args.tiers.strip() in entries:
        tiers = [args.tiers.strip()]
    unknown = set(tiers) - set(entries)
    if unknown or not tiers:
        parser.error(f"--tiers: unknown {sorted(unknown)}; choose from {list(entries)}")
    names = None if args.baselines is None else [n for n in args.baselines.split(",") if n]
    try:
        path = tuned_path(args.env, args.part)
    except ValueError as exc:
        parser.error(f"--env: {exc}")
    allowed = benchmarked(env_id, args.part)
    if not allowed:
        parser.error(f"--env: no baseline of the {args.part} part runs on {env_id}")
    if names is not None and (not names or set(names) - set(allowed)):
        parser.error(
            f"--baselines: not {args.part}-part baselines of {env_id}: {sorted(set(names or ['']) - set(allowed))}"
        )
    episodes = (
        args.episodes if args.episodes is not None else (FEATURE_TUNING_EPISODES if args.part == "features" else 200)
    )
    if args.episodes is None and args.part == "features":
        episodes = episodes_of(env_id, episodes)  # the envs whose step costs a render and a front end
    if episodes < 10:
        parser.error("--episodes must be >= 10")
    t0 = time.perf_counter()
    commit = git_commit()  # of the code that runs, taken before it runs
    if commit.endswith("-dirty"):
        print(f"warning: uncommitted changes ({commit}); the table's provenance will say so", file=sys.stderr)
    workers = len(os.sched_getaffinity(0)) if args.workers is None else args.workers
    if workers < 1:
        parser.error("--workers must be >= 1")
    jobs = [(entries[label][0], names, episodes, args.env, entries[label][1], args.part) for label in tiers]
    with Runner(min(workers, len(jobs))) as runner:
        done = runner.map(_tune_tier, jobs, "tuning", tiers)
    results = {label: result for label, (result, _) in zip(tiers, done, strict=True)}
    sources = sorted(set(loaded_sources()).union(*(loaded for _, loaded in done)))
    command = "agents/tune_baselines.py " + " ".join(argv if argv is not None else sys.argv[1:])
    table = tuning.table(results, episodes, args.env, command, commit, depends_on=sources)
    lines = [
        "| tier | baseline | tuned gain | success % | mean steps | grid (gain: success %) |",
        "|---|---|---|---|---|---|",
    ]
    for tier, res in results.items():
        for name, r in res.items():
            cells = ", ".join(f"{json.dumps(g['gain'])}: {100 * g['success']:.0f}" for g in r["grid"])
            if "options" in r:
                cells = f"options {json.dumps(r['options'])}; " + cells
            lines.append(
                f"| {tier} | {name} | {json.dumps(r['gain'])} | {100 * r['success']:.1f} | "
                f"{r['steps_mean']:.1f} | {cells} |"
            )
    print("\n".join(lines))
    if args.merge:
        if not path.exists():
            parser.error(f"--merge: no table at {path} to merge into")
        try:
            table = tuning.merge(json.loads(path.read_text()), table)
        except ValueError as exc:
            parser.error(str(exc))
    write_text(path, json.dumps(table, indent=1) + "\n")
    print(f"wrote {path} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
