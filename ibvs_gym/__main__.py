"""``python -m ibvs_gym``: list the envs, evaluate a policy beside the tuned baselines, run the benchmark.

    python -m ibvs_gym envs
    python -m ibvs_gym evaluate ppo_seed0 --tier noisy --episodes 200 [--baselines "IBVS current,PBVS camera"]
    python -m ibvs_gym evaluate path/to/policy.safetensors --tier tracking_noisy
    python -m ibvs_gym evaluate runs/PointServo-v0__ppo__0__<time> --tier noisy --baselines   # your own run
    python -m ibvs_gym benchmark [the options of agents/benchmark.py]

``evaluate`` runs PointServo-v0's episodes of one tier on the benchmark's test seeds (1 000 000 + seed + i,
paired across policies), the policy next to baselines at the gains tuned for that tier, and prints each one's
success with its 95 % Wilson interval, steps to success, final pixel error and failures (``evaluation.summarize``,
the env part's statistics for a single policy).
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any


def _envs() -> str:
    from gymnasium.envs.registration import registry

    import ibvs_gym

    lines = []
    for env_id in ibvs_gym.ENV_IDS:
        spec = registry[env_id]
        vector = " (native vector form)" if spec.vector_entry_point else ""
        lines.append(f"{env_id:32} {spec.entry_point}{vector}, {spec.max_episode_steps} steps")
    return "\n".join(lines)


def _row(name: str, s: dict[str, Any]) -> str:
    fails = ", ".join(f"{k} {v}" for k, v in sorted(s["failures"].items())) or "-"
    steps = "-" if math.isnan(s["steps_median"]) else f"{s['steps_median']:.0f}"
    return (
        f"| {name} | {100 * s['success']:.1f} [{100 * s['wilson_low']:.1f}, {100 * s['wilson_high']:.1f}] | "
        f"{steps} | {s['error_p50']:.2f} | {fails} |"
    )


def _evaluate(args: argparse.Namespace) -> str:
    from ibvs_gym.baselines import get_point, has_tuned, tuned_policy
    from ibvs_gym.benchmark.common import EVAL_SEED_BASE
    from ibvs_gym.envs.scenarios import get_tier
    from ibvs_gym.envs.vector import PointServoVectorEnv
    from ibvs_gym.evaluation import evaluate, summarize

    get_tier(args.tier)  # ValueError naming the tier
    names = [n.strip() for n in args.baselines.split(",") if n.strip()]
    for n in names:
        get_point(n, "--baselines")
    untuned = [n for n in names if not has_tuned(n, args.tier)]
    if untuned:
        raise ValueError(f"--baselines: no gains tuned for {args.tier!r}: {untuned} (agents/tune_baselines.py)")
    policy = _load(args.policy)
    seed = EVAL_SEED_BASE + args.seed
    env = PointServoVectorEnv(1, tier=args.tier)
    rows = [_row(str(args.policy), summarize(evaluate(policy, str(args.policy), args.tier, args.episodes, seed)))]
    for n in names:
        records = evaluate(tuned_policy(n, env, args.tier), n, args.tier, args.episodes, seed)
        rows.append(_row(f"{n} (tuned)", summarize(records)))
    return (
        f"PointServo-v0, tier {args.tier}: {args.episodes} episodes, seeds {seed} + i (paired), 250-step limit, "
        f"success when every point is within 2 px\n\n"
        "| policy | success % [95% Wilson] | steps to success p50 | final px error p50 | failures |\n"
        "|---|---|---|---|---|\n" + "\n".join(rows)
    )


def _load(name_or_path: str) -> Any:
    """A shipped policy by name or ``.safetensors`` path, a training run's folder (``ibvs_gym.load_policy``),
    or a registered baseline at its registry gain."""
    from ibvs_gym.baselines import BASELINES, get_point
    from ibvs_gym.envs.vector import PointServoVectorEnv

    if name_or_path in BASELINES:
        return get_point(name_or_path, "policy").policy(PointServoVectorEnv(1))
    import ibvs_gym

    return ibvs_gym.load_policy(name_or_path)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["benchmark"]:  # the benchmark's own parser reads the rest
        from ibvs_gym.benchmark.cli import main as benchmark

        return benchmark(argv[1:])
    parser = argparse.ArgumentParser(prog="python -m ibvs_gym", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("envs", help="the registered env ids")
    ev = sub.add_parser("evaluate", help="a policy beside tuned baselines on the benchmark's test episodes")
    ev.add_argument(
        "policy", help="a shipped policy's name, its .safetensors path, a training run's folder, a registered baseline"
    )
    ev.add_argument("--tier", default="nominal", help="PointServo-v0's tier (default nominal)")
    ev.add_argument("--episodes", type=int, default=200, help="episodes (default 200)")
    ev.add_argument("--seed", type=int, default=0, help="seed offset, as the benchmark's --seed (default 0)")
    ev.add_argument(
        "--baselines",
        default="IBVS current,IBVS mean,PBVS camera",
        help="comma-separated baselines at their gains tuned for the tier ('' for none)",
    )
    sub.add_parser("benchmark", help="agents/benchmark.py (its options follow)")
    args = parser.parse_args(argv)
    if args.command == "envs":
        print(_envs())
        return 0
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    try:
        print(_evaluate(args))
    except (ValueError, FileNotFoundError, ModuleNotFoundError) as exc:
        parser.error(str(exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
