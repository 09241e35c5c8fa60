"""Run (config x seed) training-and-evaluation jobs: local processes by default, Ray with --address.

Example (the shipped checkpoints):
    .venv/bin/python agents/sweep.py --configs configs/ppo.yaml configs/residual_ppo.yaml --seeds 0 1 2 3 4
    .venv/bin/python agents/sweep.py ... --address local        # a local Ray instance
    .venv/bin/python agents/sweep.py ... --address ray://head:10001
    .venv/bin/python agents/sweep.py ... --resume   # after a kill: finished jobs reused, the others resumed
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ibvs_gym._io import write_text
from ibvs_gym.rl.sweep import Job, SweepBroken, SweepInterrupted, sweep


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--configs", nargs="+", type=Path, default=[Path("configs/ppo.yaml")])
    parser.add_argument("--env", default="ibvs_gym/PointServo-v0")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--runs-dir", type=Path, default=Path("runs"))
    parser.add_argument("--total-timesteps", type=int, default=None)
    parser.add_argument("--eval-episodes", type=int, default=500)
    parser.add_argument("--workers", type=int, default=2, help="parallel jobs (local processes or local Ray)")
    parser.add_argument("--address", default=None, help="Ray address, or 'local' for a local Ray instance")
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    parser.add_argument(
        "--progress-every",
        type=float,
        default=5.0,
        help="seconds between each running job's progress lines (default 5)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="reuse the runs folder's runs of these configs and seeds: finished ones give their "
        "result, unfinished ones resume from their last checkpoint (after a kill)",
    )
    args = parser.parse_args(argv)
    if not args.progress_every > 0:
        parser.error(f"--progress-every must be > 0 seconds, got {args.progress_every}")
    jobs = [
        Job(
            str(c),
            args.env,
            s,
            str(args.runs_dir),
            args.total_timesteps,
            args.eval_episodes,
            args.progress_every,
            args.resume,
        )
        for c in args.configs
        for s in args.seeds
    ]
    try:
        results = sweep(jobs, args.address, args.workers, report=lambda line: print(line, flush=True))
    except SweepInterrupted as stop:
        if args.out is not None:  # the finished and the stopped jobs, marked "interrupted"
            write_text(args.out, json.dumps(stop.results, indent=1))
        return 130
    except SweepBroken as broken:
        print(broken, file=sys.stderr)
        if args.out is not None:  # the finished jobs
            write_text(args.out, json.dumps(broken.results, indent=1))
        return 1
    if args.out is not None:
        write_text(args.out, json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
