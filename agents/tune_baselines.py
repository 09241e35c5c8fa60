"""Tune every env baseline per tier (``ibvs_gym.tuning``) and write the table the benchmark reads.

Writes ``ibvs_gym/data/tuned_baselines.json`` (the chosen gain per tier and baseline, with the
whole grid's scores, the seeds and the commit) and prints the grid as markdown.

Usage: .venv/bin/python agents/tune_baselines.py [--episodes 200] [--tiers nominal,noisy]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from ibvs_gym import tuning
from ibvs_gym._io import git_commit, write_text
from ibvs_gym.baselines import benchmarked, tuned_path
from ibvs_gym.envs import TIERS
from ibvs_gym.tuning import tune


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=200, help="tuning episodes per tier and grid point")
    parser.add_argument("--tiers", default=",".join(TIERS), help="comma-separated tiers (default all)")
    parser.add_argument("--env", default=None, help="another env id (e.g. ibvs_gym/ArmServo-v0): its own table")
    parser.add_argument("--baselines", default=None, help="comma-separated baselines (default every env one)")
    args = parser.parse_args(argv)
    tiers = [t for t in args.tiers.split(",") if t]
    unknown = set(tiers) - set(TIERS)
    if unknown:
        parser.error(f"--tiers: unknown {sorted(unknown)}")
    names = None if args.baselines is None else [n for n in args.baselines.split(",") if n]
    try:
        path = tuned_path(args.env)
    except ValueError as exc:
        parser.error(f"--env: {exc}")
    allowed = benchmarked(args.env or "ibvs_gym/PointServo-v0")
    if names is not None and (not names or set(names) - set(allowed)):
        parser.error(f"--baselines: not env baselines of this env: {sorted(set(names or ['']) - set(allowed))}")
    if args.episodes < 10:
        parser.error("--episodes must be >= 10")
    t0 = time.perf_counter()
    commit = git_commit()  # of the code that runs, taken before it runs
    if commit.endswith("-dirty"):
        print(f"warning: uncommitted changes ({commit}); the table's provenance will say so", file=sys.stderr)
    results = {}
    for tier in tiers:
        results[tier] = tune(
            tier,
            names,
            episodes=args.episodes,
            env_id=args.env,
            progress=lambda m: print(m, file=sys.stderr, flush=True),
        )
    command = "agents/tune_baselines.py " + " ".join(argv if argv is not None else sys.argv[1:])
    table = tuning.table(results, args.episodes, args.env, command, commit)
    lines = [
        "| tier | baseline | tuned gain | success % | mean steps | grid (gain: success %) |",
        "|---|---|---|---|---|---|",
    ]
    for tier, res in results.items():
        for name, r in res.items():
            cells = ", ".join(f"{json.dumps(g['gain'])}: {100 * g['success']:.0f}" for g in r["grid"])
            lines.append(
                f"| {tier} | {name} | {json.dumps(r['gain'])} | {100 * r['success']:.1f} | "
                f"{r['steps_mean']:.1f} | {cells} |"
            )
    print("\n".join(lines))
    write_text(path, json.dumps(table, indent=1) + "\n")
    print(f"wrote {path} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
