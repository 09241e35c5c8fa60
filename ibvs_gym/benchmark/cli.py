"""The benchmark's command line (``agents/benchmark.py``, ``make benchmark``)."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from ibvs_gym._io import (
    TOP,
    ResultsFolderError,
    default_mode,
    git_commit,
    read_results_manifest,
    replace_block,
    replace_folder,
    results_folder,
    write_text,
)
from ibvs_gym.benchmark.analytic import analytic_part
from ibvs_gym.benchmark.arm import ARM_CHECKPOINTS, arm_part
from ibvs_gym.benchmark.assumptions import assumptions_part
from ibvs_gym.benchmark.common import load_learned, report_section, trained_tiers
from ibvs_gym.benchmark.contact import CONTACT_CHECKPOINTS, contact_part, contact_versus
from ibvs_gym.benchmark.features import FEATURE_TIERS, features_part
from ibvs_gym.benchmark.goal import SEPARATING_TIERS, summary_report
from ibvs_gym.benchmark.learning import learning_part
from ibvs_gym.benchmark.point_env import env_part, tuning_report
from ibvs_gym.benchmark.robust import robustness_part
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.envs import TIERS
from ibvs_gym.envs.scenarios import ASSUMPTION_TIERS
from ibvs_gym.report import colour_order

#: The features part's section that the README shows (``features_versus``).
VERSUS_HEADING = "## Learned against the best tuned baseline"


def features_versus(report: str) -> str:
    """The features part's learned-against-best section as a report of its own (the README's
    ``features_summary`` block), or "" when the part ran no learned policy."""
    body = report_section(report, VERSUS_HEADING)
    if not body:
        return ""
    return (
        "# Learned against the best tuned law on the other features\n\n"
        "The features part's shipped learners against the best tuned baseline of their env and tier, on the same "
        f"test episodes (the features page gives every row):\n\n{body}\n"
    )


def update_readme(path: Path, reports: dict[str, str]) -> None:
    """Replace the text between ``<!-- benchmark:NAME -->`` and ``<!-- /benchmark:NAME -->`` in the README
    ``path`` and the docs pages beside it with the report NAME, its top-level heading dropped (each page
    has its own)."""
    for name, report in reports.items():
        body = "\n".join(line for line in report.splitlines() if not line.startswith("# ")).strip()
        try:
            replace_block(path, f"benchmark:{name}", body)
        except ValueError as exc:
            raise SystemExit(f"--readme: {exc}") from None


#: The docs pages' plot blocks (``<!-- benchmark:plots:NAME -->``): NAME -> the part whose ``plots/``
#: folder they show and which of its files. The learning curves (drawn by the env part) go to the
#: training page, the env part's other plots to the benchmark page.
PLOT_BLOCKS: dict[str, tuple[str, Callable[[str], bool]]] = {
    "env": ("env", lambda f: not f.startswith("learning_curve")),
    "learning": ("env", lambda f: f.startswith("learning_curve")),
    "robustness": ("robustness", lambda f: True),
    "assumptions": ("assumptions", lambda f: True),
    "contact": ("contact", lambda f: True),
}
#: Where the docs keep the plots of the last ``--readme`` run, one folder per part (beside the pages).
DOCS_PLOTS = Path("docs") / "plots"


def update_plots(readme: Path, out: Path, parts: list[str]) -> None:
    """Copy the plots of the ``parts`` that ran from the results folder ``out`` into the docs
    (``DOCS_PLOTS`` beside ``readme``: each part's folder replaced whole, so that a plot the run no longer
    draws goes too) and list them in the pages' plot blocks (``PLOT_BLOCKS``), each linked relative to its
    page. A page without the block is left alone; a block whose part did not run keeps its plots."""
    docs = Path(readme).parent / DOCS_PLOTS
    for part in sorted({part for part, _ in PLOT_BLOCKS.values()} & set(parts)):
        found = sorted((out / part / "plots").glob("*.png"))
        if not found:
            continue
        docs.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(dir=docs, prefix=f".{part}.partial-"))
        try:
            for f in found:
                shutil.copyfile(f, stage / f.name)
            os.chmod(stage, default_mode(directory=True))
            replace_folder(stage, docs / part)
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise
    for name, (part, wanted) in PLOT_BLOCKS.items():
        if part not in parts:
            continue
        files = sorted(f.name for f in (docs / part).glob("*.png") if wanted(f.name)) if (docs / part).is_dir() else []

        def body(page: Path, part: str = part, files: list[str] = files) -> str:
            where = Path(os.path.relpath(docs / part, page.parent)).as_posix()
            shown = [f"![{f.removesuffix('.png').replace('_', ' ')}]({where}/{f})" for f in files]
            return "\n\n".join(shown) or f"(no plots: the {part} part drew none)"

        with contextlib.suppress(ValueError):  # no page shows this block
            replace_block(readme, f"benchmark:plots:{name}", body)


#: The line a --quick run puts under the heading of every report and summary it writes.
QUICK_NOTE = (
    "> **A `--quick` smoke run** (fewer episodes and tiers, one seed per learned algorithm): it checks that "
    "the benchmark runs; its numbers are not the benchmark's result (`make benchmark`)."
)


def policy_names() -> list[str]:
    """Every policy a benchmark plot may draw, in a fixed order: the registry's baselines, the do-nothing
    reference, the shipped learned algorithms (their plots' colours, ``report.colour_order``)."""
    from ibvs_gym.baselines import BASELINES

    return [*BASELINES, "zero action", *learned_names()]


def learned_names() -> list[str]:
    """The shipped learned algorithms' names (drawn dashed in the plots), none without the rl extra."""
    try:
        from ibvs_gym.rl.shipped import ALGOS
    except ModuleNotFoundError:  # pragma: no cover - the rl extra is needed for the learned parts only
        return []
    return list(ALGOS.values())


def own_policies(specs: list[str], taken: set[str]) -> dict[str, list[tuple[int, Any]]]:
    """``--policy [NAME=]PATH`` each: your trained policy (a training run's folder or a ``.safetensors``
    checkpoint, as ``ibvs_gym.load_policy`` loads it) as a learned algorithm of one seed, called NAME (default: the
    folder's or file's name), for the parts that evaluate PointServo-v0's learned policies.

    Raises:
        ValueError: naming --policy: a name already taken (``taken``: the baselines' and shipped
            algorithms'), twice given, or a policy trained on another env than PointServo-v0.
        FileNotFoundError: naming the path.
    """
    from ibvs_gym.rl.shipped import load_shipped  # what ibvs_gym.load_policy calls (the package's top imports this)

    out: dict[str, list[tuple[int, Any]]] = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep:
            name, path = Path(spec).name.removesuffix(".safetensors"), spec
        if not name or not path:
            raise ValueError(f"--policy: {spec!r} is not [NAME=]PATH")
        if name in taken or name in out:
            raise ValueError(f"--policy: the name {name!r} is taken (give another: --policy NAME=PATH)")
        policy = load_shipped(path)
        env_id = getattr(policy, "env_id", None)
        if env_id not in ("ibvs_gym/PointServo-v0", "ibvs_gym/PointServoGoal-v0"):  # a goal policy reads it too
            raise ValueError(f"--policy: {path} was trained on {env_id}; the benchmark's parts evaluate PointServo-v0")
        out[name] = [(0, policy)]
    return out


def write_summary(
    stage: Path, reports: dict[str, str], laps: dict[str, float], meta: dict[str, Any], kept: list[str]
) -> None:
    """The run's ``summary.md`` and ``summary.json`` at the top of its folder, the verdicts first: the goal
    check's result in brief (the env part) and where the assumptions break (the assumptions part), then
    each part's report and time; ``kept``: the parts of earlier runs the folder keeps (named, not summed)."""
    ran = [p for p in ALL_PARTS if p in laps]
    lines = [
        "# The benchmark's result",
        "",
        f"commit {meta['commit']}, `{' '.join(meta['argv'])}`; parts {', '.join(ran)}"
        + (f" (the folder also keeps {', '.join(kept)} from earlier runs: `.ibvs-gym-results.json`)" if kept else "")
        + ".",
        "",
    ]
    titles = {
        "summary": "The result in brief",
        "assumptions_summary": "Where the assumptions break",
        "features_summary": "Learned against the best tuned law on the other features",
        "contact_summary": "Learned against the tuned vision-impedance law",
    }
    for name, title in titles.items():
        if name in reports:
            body = "\n".join(line for line in reports[name].splitlines() if not line.startswith("# ")).strip()
            lines += [f"## {title}", "", body, ""]
    lines += ["## The parts", ""]
    lines += [f"- `{p}/report.md`: {laps[p]:.1f} s" for p in ran if (stage / p / "report.md").exists()]
    write_text(stage / "summary.md", "\n".join(lines).rstrip() + "\n")
    goal = stage / "env" / "goal.json"
    record = {
        "commit": meta["commit"],
        "argv": meta["argv"],
        "parts": {p: round(laps[p], 1) for p in ran},
        "kept_from_earlier_runs": kept,
        "goal": json.loads(goal.read_text()) if goal.exists() else None,
        "assumptions_goal": json.loads((stage / "assumptions" / "goal.json").read_text())
        if (stage / "assumptions" / "goal.json").exists()
        else None,
    }
    write_text(stage / "summary.json", json.dumps(record, indent=1) + "\n")


def mark_quick(stage: Path) -> None:
    """Put QUICK_NOTE under the first heading of every markdown file a --quick run wrote in ``stage``."""
    for page in sorted(stage.rglob("*.md")):
        head, sep, rest = page.read_text().partition("\n")
        if head.startswith("# "):
            write_text(page, f"{head}\n\n{QUICK_NOTE}\n{rest}")
        else:
            write_text(page, f"{QUICK_NOTE}\n\n{head}{sep}{rest}")


#: Every part, in the order they run.
ALL_PARTS = ("analytic", "env", "robustness", "assumptions", "arm", "features", "contact")
#: The default suite (``make benchmark``): the learned-vs-analytic question on PointServo-v0, with the
#: analytic laws' reference runs and the robustness curves. The MuJoCo arm and the other features' envs
#: are in the full suite (``make benchmark-full``, ``--parts all``).
DEFAULT_PARTS = ("analytic", "env", "robustness")


#: What --quick sets (later arguments win, so these override the command line's).
QUICK = (
    "--episodes",
    "30",
    "--goal-episodes",
    "30",
    "--tiers",
    "nominal,large_rotation_noisy,flip_noisy",
    "--robust-episodes",
    "10",
    "--arm-episodes",
    "5",
    "--feature-tiers",
    "nominal",
    "--assumption-tiers",
    "relief_noisy,tracking_noisy",
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="The ibvs-gym benchmark")
    parser.add_argument(
        "--parts",
        default=",".join(DEFAULT_PARTS),
        help=f"comma-separated, of {', '.join(ALL_PARTS)}, or 'all' (default, the default suite: "
        f"{','.join(DEFAULT_PARTS)})",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="run the jobs as Ray tasks on this cluster (HOST:PORT of a `ray start --head`, or auto; local: a Ray "
        "instance started here with --workers CPUs); the tables are those of a local run",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes that run the jobs side by side (default: one per usable core; 1: in this process)",
    )
    parser.add_argument("--episodes", type=int, default=200, help="episodes per tier / random starts (200)")
    parser.add_argument("--seed", type=int, default=0, help="seed offset of the episodes (default 0)")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder (default results/)")
    parser.add_argument(
        "--checkpoints",
        type=Path,
        default=Path("checkpoints/PointServo-v0"),
        help="the shipped learned policies (default checkpoints/PointServo-v0)",
    )
    parser.add_argument(
        "--no-learned",
        action="store_true",
        help="leave out the shipped learned policies (the analytic ones only, and yours of --policy)",
    )
    parser.add_argument(
        "--policy",
        action="append",
        default=[],
        metavar="[NAME=]PATH",
        help="also your own PointServo-v0 policy (a training run's folder or a .safetensors checkpoint), as a "
        "learned algorithm of one seed in the env, robustness, assumptions and arm parts (repeatable)",
    )
    parser.add_argument(
        "--untuned",
        action="store_true",
        help="the env part also shows every baseline at its registry gain (on with --parts all; the default suite "
        "shows the tuned baselines, which the goal check compares with)",
    )
    parser.add_argument(
        "--goal-episodes", type=int, default=500, help="episodes on the goal check's tiers, at least --episodes (500)"
    )
    parser.add_argument("--robust-episodes", type=int, default=100, help="episodes per robustness level (100)")
    parser.add_argument("--arm-episodes", type=int, default=100, help="episodes per row of the arm part (100)")
    parser.add_argument(
        "--feature-tiers",
        default=None,
        help=f"comma-separated tiers of the features part (default: {','.join(FEATURE_TIERS)})",
    )
    parser.add_argument("--tiers", default=None, help="comma-separated tiers of the env part (default all)")
    parser.add_argument(
        "--assumption-tiers",
        default=None,
        help=f"comma-separated tiers of the assumptions part (default: {','.join(ASSUMPTION_TIERS)})",
    )
    parser.add_argument(
        "--readme",
        type=Path,
        default=None,
        help="also replace the generated tables between the markers of this README and the docs pages beside it",
    )
    quick = f"a smoke run: {' '.join(QUICK)}, and each learned policy's first seed"
    parser.add_argument("--quick", action="store_true", help=quick)
    args = parser.parse_args(argv)
    if args.quick:
        if args.readme is not None:
            parser.error("--quick with --readme: a smoke run's tables never go into the README")
        args = parser.parse_args([*(argv if argv is not None else sys.argv[1:]), *QUICK])
    parts = list(ALL_PARTS) if args.parts.strip() == "all" else [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = set(parts) - set(ALL_PARTS)
    if unknown or not parts:
        parser.error(f"--parts: unknown {sorted(unknown)}; choose from {', '.join(ALL_PARTS)}, or all")
    untuned = args.untuned or args.parts.strip() == "all"  # the full suite's env table has both rows
    workers = len(os.sched_getaffinity(0)) if args.workers is None else args.workers
    if workers < 1:
        parser.error("--workers must be >= 1")
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.goal_episodes < 1:
        parser.error("--goal-episodes must be >= 1")
    if args.robust_episodes < 1:
        parser.error("--robust-episodes must be >= 1")
    if args.arm_episodes < 1:
        parser.error("--arm-episodes must be >= 1")
    tiers = None if args.tiers is None else [t for t in args.tiers.split(",") if t]
    broken = None if args.assumption_tiers is None else [t for t in args.assumption_tiers.split(",") if t]
    if broken is not None and (not broken or set(broken) - set(ASSUMPTION_TIERS)):
        parser.error(f"--assumption-tiers: choose from {', '.join(ASSUMPTION_TIERS)}")
    if tiers is not None and (not tiers or set(tiers) - set(TIERS)):
        parser.error(f"--tiers: choose from {', '.join(TIERS)}")
    learns = {"env", "robustness", "arm", "assumptions"} & set(parts)
    if learns and not args.no_learned and not (args.checkpoints / "manifest.json").is_file():
        parser.error(f"--checkpoints: {args.checkpoints} has no manifest.json (shipped policies); or --no-learned")
    try:
        mine = own_policies(args.policy, set(policy_names()))
    except (ValueError, FileNotFoundError, ModuleNotFoundError) as exc:
        parser.error(str(exc))
    t0 = time.perf_counter()
    if not args.no_learned or mine:
        import torch

        # one thread: the learned policies' batches are small and this machine has 2 cores (torch's
        # default of one thread per core loses to the other work on them)
        torch.set_num_threads(1)
    reports: dict[str, str] = {}
    laps: dict[str, float] = {}
    parallel = workers > 1 or args.address is not None

    # Every part writes into a staging folder beside --out, which replaces the parts that ran when all of
    # them are done (the other parts of an earlier run are kept); a kill or a failed write leaves --out
    # as it was. --out is refused before any computation if it holds a file the benchmark did not write.
    meta = {"commit": git_commit(), "argv": sys.argv if argv is None else ["agents/benchmark.py", *argv]}
    # one colour per policy in every plot, the same in every run; the learned ones dashed
    colour_order(policy_names(), learned=[*learned_names(), *mine])
    with contextlib.ExitStack() as stack:
        try:
            stage = stack.enter_context(results_folder(args.out, parts, meta))
        except ResultsFolderError as exc:
            parser.error(str(exc))
        runner = stack.enter_context(Runner(workers, args.address))
        ckpt = None if args.no_learned else args.checkpoints
        learned = {**load_learned(ckpt, 1 if args.quick else None), **mine} if learns else {}

        def env() -> None:
            reports["tuning"] = tuning_report()
            write_text(stage / "env" / "tuning.md", reports["tuning"])
            reports["env"], goal_results = env_part(
                args.episodes, args.seed, stage, learned, tiers, args.goal_episodes, runner, untuned
            )
            reports["summary"] = summary_report(goal_results, git_commit())
            write_text(stage / "env" / "summary.md", reports["summary"])
            if ckpt is not None:
                reports["learning"] = learning_part(ckpt, stage)

        def arm() -> None:
            arm_ckpt = None if args.no_learned else ARM_CHECKPOINTS
            reports["arm"] = arm_part(args.arm_episodes, args.seed, stage, learned, arm_ckpt, runner)

        def features() -> None:
            feature_tiers = None if args.feature_tiers is None else [t for t in args.feature_tiers.split(",") if t]
            reports["features"] = features_part(
                args.episodes, args.seed, stage, feature_tiers, runner, not args.no_learned, 1 if args.quick else None
            )
            versus = features_versus(reports["features"])
            if versus:
                reports["features_summary"] = versus

        def contact() -> None:
            where = None if args.no_learned else CONTACT_CHECKPOINTS
            reports["contact"] = contact_part(args.episodes, args.seed, stage, where, runner)
            versus = contact_versus(reports["contact"])
            if versus:
                reports["contact_summary"] = versus

        def analytic() -> None:
            reports["analytic"] = analytic_part(args.episodes, args.seed, stage, runner)

        def assumptions() -> None:
            # the shipped policies zero-shot and those trained on the assumption tiers (their own folder)
            own = None if ckpt is None else Path(ckpt) / "assumptions"
            extra = load_learned(own, 1 if args.quick else None) if own is not None and own.exists() else {}
            trained = {**trained_tiers(ckpt), **trained_tiers(own)}
            trained.update({name: set(seeds[0][1].tiers) for name, seeds in mine.items()})
            # zero-shot here: the shipped algorithms trained on the separating tiers, the strongest shipped ones
            # off nominal; those trained on nominal alone stay in the env, robustness and arm parts
            zero_shot = {a: seeds for a, seeds in learned.items() if trained.get(a, set()) & set(SEPARATING_TIERS)}
            zero_shot.update(mine)  # and yours
            reports["assumptions"], reports["assumptions_summary"] = assumptions_part(
                args.episodes,
                args.seed,
                stage,
                {**zero_shot, **extra},
                broken,
                runner,
                args.robust_episodes,
                trained,
                args.goal_episodes,
            )

        def robustness() -> None:
            reports["robustness"] = robustness_part(args.robust_episodes, args.seed, stage, learned, runner)

        # the biggest parts first: their jobs go to the workers first
        bodies = {"arm": arm, "features": features, "contact": contact, "env": env, "assumptions": assumptions,
                  "analytic": analytic, "robustness": robustness}  # fmt: skip

        def timed(part: str) -> None:
            began = time.perf_counter()
            with runner.priority(list(bodies).index(part)):  # the biggest parts' jobs first
                bodies[part]()
            laps[part] = time.perf_counter() - began

        chosen = [p for p in bodies if p in parts]
        if not parallel:
            for part in sorted(chosen, key=ALL_PARTS.index):
                timed(part)
        else:
            # the parts side by side too, one thread each: while one aggregates, plots and writes in this
            # process, the workers run the others' jobs (the plots take report.PLOT_LOCK: pyplot is one state)
            with ThreadPoolExecutor(len(chosen)) as threads:
                for future in [threads.submit(timed, part) for part in chosen]:
                    future.result()
        kept = sorted(read_results_manifest(args.out).keys() - {*parts, TOP})
        write_summary(stage, reports, laps, meta, kept)
        if args.quick:
            mark_quick(stage)
    if args.readme is not None:
        update_readme(args.readme, reports)
        update_plots(args.readme, args.out, parts)
    times = ", ".join(f"{p} {laps[p]:.1f} s" for p in ALL_PARTS if p in laps)
    where = f"Ray at {args.address}" if args.address else f"{workers} worker{'s' * (workers > 1)}"
    side = "; the parts side by side, each timed from its start to its end" if parallel and len(laps) > 1 else ""
    print(f"wrote {args.out}/ in {time.perf_counter() - t0:.1f} s on {where} ({times}{side})", file=sys.stderr)
    return 0
