"""(config x seed) training-and-evaluation jobs, in local processes or on a Ray cluster.

Local processes use ``concurrent.futures.ProcessPoolExecutor`` (spawned, one torch thread each);
with an address, each job is a Ray task (``ray.init(address=...)``; ``"local"`` starts a local Ray
instance). No scheduler of our own: both do the queueing.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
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
    run = train(cfg, job.seed, Path(job.runs_dir), progress_bar=False, tensorboard=False)
    model, cfg = load_run(run)
    recs = evaluate(predictor(model, cfg), "final", cfg.validation_tier, job.eval_episodes, VALIDATION_SEED,
                    env_kwargs=cfg.env_kwargs)  # fmt: skip
    return {
        "config": job.config,
        "seed": job.seed,
        "run": str(run),
        "success": float(np.mean([r.success for r in recs])),
        "timesteps": int(model.num_timesteps),
    }


def sweep(jobs: list[Job], address: str | None = None, workers: int = 2) -> list[dict[str, Any]]:
    """Run the jobs; results in the jobs' order."""
    if address is None:
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            return list(pool.map(run_job, jobs))
    import ray

    ray.init(address=None if address == "local" else address, num_cpus=workers if address == "local" else None,
             include_dashboard=False, ignore_reinit_error=True)  # fmt: skip
    task = ray.remote(num_cpus=1)(run_job)
    try:
        return list(ray.get([task.remote(j) for j in jobs]))
    finally:
        if address == "local":
            ray.shutdown()
