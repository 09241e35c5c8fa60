"""(config x seed) training-and-evaluation jobs, in local processes or on a Ray cluster.

Local processes use ``concurrent.futures.ProcessPoolExecutor`` (spawned, one torch thread each);
with an address, each job is a Ray task (``ray.init(address=...)``; ``"local"`` starts a local Ray
instance). No scheduler of our own: both do the queueing.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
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


def run_job(job: Job) -> dict[str, Any]:
    """Train one (config, seed) and evaluate its final policy on the validation set of its config's
    validation tier."""
    from dataclasses import replace

    from ibvs_gym.evaluation import evaluate
    from ibvs_gym.rl.config import load_config
    from ibvs_gym.rl.train import VALIDATION_SEED, load_run, predictor, train

    cfg = load_config(job.config, job.env_id)
    if job.total_timesteps is not None:
        cfg = replace(cfg, total_timesteps=job.total_timesteps)
    # the run's own command (what reproduces it alone), not the sweep's or a Ray worker's argv
    command = [".venv/bin/python", "agents/train_ppo.py", "--env", job.env_id, "--config", job.config,
               "--seed", str(job.seed), "--runs-dir", job.runs_dir]  # fmt: skip
    if job.total_timesteps is not None:
        command += ["--total-timesteps", str(job.total_timesteps)]
    t0 = time.perf_counter()
    run = train(cfg, job.seed, Path(job.runs_dir), progress_bar=False, tensorboard=True, argv=command)
    model, cfg = load_run(run)
    recs = evaluate(predictor(model, cfg), "final", cfg.validation_tier, job.eval_episodes, VALIDATION_SEED,
                    env_kwargs=cfg.env_kwargs)  # fmt: skip
    return {
        "config": job.config,
        "seed": job.seed,
        "run": str(run),
        "success": float(np.mean([r.success for r in recs])),
        "timesteps": int(model.num_timesteps),
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def summary(result: dict[str, Any]) -> str:
    """One line about a finished job."""
    return (f"{result['config']} seed {result['seed']}: validation success {100 * result['success']:.1f} % after "
            f"{result['timesteps']:,} steps, {result['wall_s']:.0f} s ({result['run']})")  # fmt: skip


def sweep(
    jobs: list[Job], address: str | None = None, workers: int = 2, report: Callable[[str], None] = print
) -> list[dict[str, Any]]:
    """Run the jobs; ``report`` gets a line as each job starts running and as each ends (its success,
    steps, time and run folder); results in the jobs' order."""
    report(f"sweep: {len(jobs)} jobs, {workers} at a time" + ("" if address is None else f", Ray at {address}"))
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    if address is None:
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(run_job, j): i for i, j in enumerate(jobs)}
            for done, future in enumerate(cf.as_completed(futures), 1):
                results[futures[future]] = r = future.result()
                report(f"[{done}/{len(jobs)}] {summary(r)}")
        return [r for r in results if r is not None]
    import ray

    ray.init(address=None if address == "local" else address, num_cpus=workers if address == "local" else None,
             include_dashboard=False, ignore_reinit_error=True)  # fmt: skip
    task = ray.remote(num_cpus=1)(run_job)
    try:
        pending = {task.remote(j): i for i, j in enumerate(jobs)}
        done = 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                results[pending.pop(ref)] = r = ray.get(ref)
                done += 1
                report(f"[{done}/{len(jobs)}] {summary(r)}")
        return [r for r in results if r is not None]
    finally:
        if address == "local":
            ray.shutdown()
