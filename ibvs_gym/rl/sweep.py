"""(config x seed) training-and-evaluation jobs, in local processes or on a Ray cluster.

Local processes use ``concurrent.futures.ProcessPoolExecutor`` (spawned, one torch thread each);
with an address, each job is a Ray task (``ray.init(address=...)``; ``"local"`` starts a local Ray
instance). No scheduler of our own: both do the queueing.

A finished job leaves ``result.json`` in its run folder. With ``resume=True`` a job first looks in its
runs folder for a run of the same resolved config and seed: a finished one gives its result again (not
retrained), an unfinished one (the sweep or its worker killed, Ctrl-C) resumes from its last complete
checkpoint, so a sweep killed at any moment and run again with ``--resume`` loses and duplicates nothing
(one run folder per job, the weights of an uninterrupted sweep). Local workers die with the sweep (Linux:
``PR_SET_PDEATHSIG``), so a killed sweep leaves no orphan training into its folders; a worker that dies
(SIGKILL, out of memory) ends the sweep with ``SweepBroken``, its finished results kept.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Job:
    config: str  # path of the YAML file
    env_id: str
    seed: int
    runs_dir: str
    total_timesteps: int | None = None
    eval_episodes: int = 500
    #: seconds between a running job's progress lines (on the worker's stderr, which the terminal or
    #: Ray's log forwarding shows)
    progress_every: float = 5.0
    #: reuse the runs folder's run of this config and seed: its result if finished, else resume it
    resume: bool = False


class SweepBroken(RuntimeError):
    """A local worker died (killed, out of memory): ``results`` are the jobs that finished; the others
    resume from their checkpoints when the same sweep runs again with ``resume``."""

    def __init__(self, results: list[dict[str, Any]], lost: int) -> None:
        super().__init__(
            f"a sweep worker died (killed or out of memory): {len(results)} jobs finished, {lost} lost; run the same "
            "sweep again with --resume to finish them from their last checkpoints"
        )
        self.results = results


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during ``sweep``: ``results`` are the finished jobs' and, with ``"interrupted": True``,
    those stopped at a checkpoint (their ``run`` folder resumes with ``train_ppo.py --resume``)."""

    def __init__(self, results: list[dict[str, Any]]) -> None:
        super().__init__(f"{len(results)} jobs")
        self.results = results


#: In a local worker: whether a job is running (SIGINT stops it once; an idle worker ignores SIGINT,
#: so that ProcessPoolExecutor's queue loop is never interrupted and the pool stays whole).
_busy = False
#: In a local worker: set by the sweep on Ctrl-C, so that a job already handed to the worker's queue
#: (ProcessPoolExecutor queues one more than it runs, beyond ``Future.cancel``) does not start.
_stop: Any = None


def _on_sigint(signum: int, frame: Any) -> None:
    global _busy
    if _busy:
        _busy = False  # a second Ctrl-C must not interrupt the checkpoint being written
        raise KeyboardInterrupt


def _init_worker(stop: Any) -> None:
    global _stop
    _stop = stop
    signal.signal(signal.SIGINT, _on_sigint)
    _die_with_parent()


def _die_with_parent() -> None:
    """Ask the kernel to SIGKILL this process when its parent (the sweep) dies (Linux' PR_SET_PDEATHSIG;
    elsewhere nothing): a sweep killed with SIGKILL would otherwise leave its workers training into the
    run folders that a resumed sweep then opens too."""
    import ctypes
    import sys

    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
        if os.getppid() == 1:  # the parent died before the call: do as it would have asked
            os.kill(os.getpid(), signal.SIGKILL)


def run_job(job: Job) -> dict[str, Any]:
    """Train one (config, seed) and evaluate its final policy on the validation set of its config's
    validation tier. Interrupted (Ctrl-C, ``ray.cancel``), it returns the run folder with
    ``"interrupted": True`` once the run holds a checkpoint, and ``"not_started": True`` before its
    training began (while the env and the model were being built: a run folder made by then holds no
    checkpoint, and a resume of it starts from step 0)."""
    global _busy
    if _stop is not None and _stop.is_set():
        return {"config": job.config, "seed": job.seed, "not_started": True}
    _busy = True
    try:
        return _train_and_evaluate(job)
    except KeyboardInterrupt:  # before model.learn (train turns an interrupt inside it into Interrupted)
        return {"config": job.config, "seed": job.seed, "not_started": True}
    finally:
        _busy = False


RESULT = "result.json"


def find_run(runs_dir: Path, cfg: Any, seed: int) -> Path | None:
    """The run folder in ``runs_dir`` of this resolved config and seed: a finished one (with RESULT) if
    there is one, else the one with the latest complete checkpoint (or any, if none has one); None if
    there is none."""
    import json

    from ibvs_gym.rl.checkpoint import latest
    from ibvs_gym.rl.config import dump_config

    text = dump_config(cfg)
    found = []
    for run in sorted(Path(runs_dir).glob("*__*__*")) if Path(runs_dir).is_dir() else []:
        try:
            same = (run / "config.yaml").read_text() == text and (run / "seed.txt").read_text().strip() == str(seed)
        except OSError:
            continue
        if same:
            last = latest(run / "checkpoints") if (run / "checkpoints").is_dir() else None
            step = json.loads((run / "checkpoints" / "last.json").read_text())["step"] if last else -1
            found.append(((run / RESULT).is_file(), step, run))
    return max(found)[2] if found else None


def _train_and_evaluate(job: Job) -> dict[str, Any]:
    import json
    from dataclasses import replace

    from ibvs_gym._io import write_text
    from ibvs_gym.rl.config import load_config
    from ibvs_gym.rl.train import Interrupted, load_run, predictor, train, validation

    cfg = load_config(job.config, job.env_id)
    if job.total_timesteps is not None:
        cfg = replace(cfg, total_timesteps=job.total_timesteps)
    previous = find_run(Path(job.runs_dir), cfg, job.seed) if job.resume else None
    if previous is not None and (previous / RESULT).is_file():
        return {**json.loads((previous / RESULT).read_text()), "reused": True}
    # the run's own command (what reproduces it alone), not the sweep's or a Ray worker's argv
    command = [
        ".venv/bin/python",
        "agents/train_ppo.py",
        "--env",
        job.env_id,
        "--config",
        job.config,
        "--seed",
        str(job.seed),
        "--runs-dir",
        job.runs_dir,
    ]
    if job.total_timesteps is not None:
        command += ["--total-timesteps", str(job.total_timesteps)]
    t0 = time.perf_counter()
    stopped = {"config": job.config, "seed": job.seed, "interrupted": True}
    try:
        run = train(
            cfg,
            job.seed,
            Path(job.runs_dir),
            resume=previous,
            progress_bar=False,
            progress_every=job.progress_every,
            tensorboard=True,
            argv=command,
        )
    except Interrupted as stop:
        global _busy
        _busy = False  # train took this job's SIGINT (noted during learn): a second one changes nothing
        return {**stopped, "run": str(stop.run), "checkpointed": stop.checkpointed}
    try:
        model, cfg = load_run(run)
        recs = validation(predictor(model, cfg), cfg, job.eval_episodes)
    except KeyboardInterrupt:  # trained to the end: resuming only re-evaluates
        return {**stopped, "run": str(run)}
    result = {
        "config": job.config,
        "seed": job.seed,
        "run": str(run),
        "success": float(np.mean([r.success for r in recs])),
        "timesteps": int(model.num_timesteps),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    write_text(run / RESULT, json.dumps(result, indent=1) + "\n")  # the run is finished: a resume reuses it
    return result


def summary(result: dict[str, Any]) -> str:
    """One line about a finished (or interrupted) job."""
    if result.get("interrupted"):
        during = "" if result.get("checkpointed", True) else " during the imitation (no checkpoint: from step 0)"
        return (
            f"{result['config']} seed {result['seed']}: interrupted{during}, resume with "
            f".venv/bin/python agents/train_ppo.py --resume {result['run']}"
        )
    if result.get("reused"):
        return f"{result['config']} seed {result['seed']}: finished before, reused ({result['run']})"
    return (
        f"{result['config']} seed {result['seed']}: validation success {100 * result['success']:.1f} % after "
        f"{result['timesteps']:,} steps, {result['wall_s']:.0f} s ({result['run']})"
    )


def sweep(
    jobs: list[Job], address: str | None = None, workers: int = 2, report: Callable[[str], None] = print
) -> list[dict[str, Any]]:
    """Run the jobs; ``report`` gets a line as each job starts running and as each ends (its success,
    steps, time and run folder); results in the jobs' order."""
    report(f"sweep: {len(jobs)} jobs, {workers} at a time" + ("" if address is None else f", Ray at {address}"))
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    if address is None:
        _local(jobs, workers, results, report)
    else:
        _ray(jobs, address, workers, results, report)
    return [r for r in results if r is not None]


def _interrupted(results: list[dict[str, Any] | None], report: Callable[[str], None]) -> SweepInterrupted:
    done = [r for r in results if r is not None]
    stopped = [r for r in done if r.get("interrupted")]
    for r in stopped:
        report(summary(r))
    imitating = sum(not r.get("checkpointed", True) for r in stopped)
    report(
        f"sweep interrupted: {len(done) - len(stopped)} jobs finished, "
        f"{len(stopped) - imitating} stopped at a checkpoint, "
        + (f"{imitating} stopped during the imitation (no checkpoint), " if imitating else "")
        + f"{len(results) - len(done)} not started"
    )
    return SweepInterrupted(done)


def _local(jobs: list[Job], workers: int, results: list[dict[str, Any] | None], report: Callable[[str], None]) -> None:
    context = mp.get_context("spawn")
    stop = context.Event()
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker, initargs=(stop,))
    futures = {pool.submit(run_job, j): i for i, j in enumerate(jobs)}
    try:
        for done, future in enumerate(cf.as_completed(futures), 1):
            try:
                results[futures[future]] = r = future.result()
            except cf.process.BrokenProcessPool:
                for f, i in futures.items():  # what finished before the worker died
                    if results[i] is None and f.done() and f.exception() is None:
                        results[i] = f.result()
                finished = [r for r in results if r is not None]
                report(
                    f"a worker died: {len(finished)} jobs finished, {len(jobs) - len(finished)} lost; resume "
                    "with the same command and --resume"
                )
                raise SweepBroken(finished, len(jobs) - len(finished)) from None
            report(f"[{done}/{len(jobs)}] {summary(r)}")
    except KeyboardInterrupt:
        report("interrupt: the running jobs are writing a checkpoint")
        stop.set()
        for f in futures:
            f.cancel()  # the queued ones
        # a terminal's Ctrl-C reaches the workers too; a SIGINT sent to this process alone must as well
        # (the executor keeps its processes in a private dict; a worker takes only the first SIGINT)
        for proc in list(getattr(pool, "_processes", {}).values()):
            os.kill(proc.pid, signal.SIGINT)
        for future, i in futures.items():
            if not future.cancelled() and not (r := future.result()).get("not_started"):
                results[i] = r
        raise _interrupted(results, report) from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _ray(
    jobs: list[Job], address: str, workers: int, results: list[dict[str, Any] | None], report: Callable[[str], None]
) -> None:
    import ray

    from ibvs_gym._ray import connect

    connect(address, workers)
    task = ray.remote(num_cpus=1)(run_job)
    pending: dict[Any, int] = {}
    try:
        pending = {task.remote(j): i for i, j in enumerate(jobs)}
        done = 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                results[pending.pop(ref)] = r = ray.get(ref)
                done += 1
                report(f"[{done}/{len(jobs)}] {summary(r)}")
    except KeyboardInterrupt:
        report("interrupt: the running jobs are writing a checkpoint")
        for ref in pending:
            ray.cancel(ref)  # a running task gets a KeyboardInterrupt, a queued one never starts
        for ref, i in pending.items():
            try:
                results[i] = ray.get(ref)
            except ray.exceptions.TaskCancelledError:
                pass
        raise _interrupted(results, report) from None
    finally:
        if address == "local":
            ray.shutdown()
