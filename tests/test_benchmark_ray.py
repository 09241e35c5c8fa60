"""The benchmark's jobs on a real Ray cluster of two nodes on this machine (``ray start --head`` and a second
``ray start --address``, as on two machines): the jobs run on both nodes and give the local run's records,
and ``agents/benchmark.py --address`` writes the local run's tables. Slow: starting the cluster takes
about 20 s. It stops every Ray process of this machine at the end (``ray stop``)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ibvs_gym.baselines import tuned_policy
from ibvs_gym.benchmark.common import EVAL_SEED_BASE, load_learned, zero_policy
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.evaluation import evaluate_job

ROOT = Path(__file__).resolve().parents[1]
RAY = str(Path(sys.executable).with_name("ray"))

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    address = f"127.0.0.1:{port}"
    head = [RAY, "start", "--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false"]

    def start(cmd: list[str]) -> None:
        """Run a ``ray start``; on failure raise with what Ray printed (``check=True`` alone hides it)."""
        done = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if done.returncode:
            raise RuntimeError(
                f"{' '.join(cmd[1:])} failed ({done.returncode}):\n{done.stdout[-3000:]}{done.stderr[-3000:]}"
            )

    start(head)
    try:
        start([RAY, "start", f"--address={address}", "--num-cpus=1"])
        for _ in range(60):  # the second node registers with the head
            status = subprocess.run([RAY, "status", f"--address={address}"], env=env, capture_output=True, text=True)
            if "2.0 CPU" in status.stdout:
                break
            time.sleep(1)
        else:
            raise RuntimeError(f"the second node did not join: {status.stdout}{status.stderr}")
        yield address
    finally:
        subprocess.run([RAY, "stop", "--force"], env=env, capture_output=True)


def test_jobs_run_on_both_nodes_and_give_the_local_records(cluster):
    import torch

    torch.set_num_threads(1)  # the benchmark's setting, which the tasks take too
    template = PointServoVectorEnv(1)
    learned = load_learned(ROOT / "checkpoints" / "PointServo-v0", 1)
    policies = {
        "IBVS current (tuned)": tuned_policy("IBVS current", template, "noisy"),
        "PPO seed 0": learned["PPO"][0][1],
        "zero action": zero_policy(template),
    }
    jobs = [(p, label, [("noisy", None), ("nominal", None)], 3, EVAL_SEED_BASE, True) for label, p in policies.items()]
    with Runner(1) as here:
        local = here.map(evaluate_job, jobs, "local", list(policies))

    def _node(seconds: float) -> str:  # nested: Ray sends it by value (the nodes cannot import a test module)
        """Which node ran this job (each job holds its CPU for a while, so both nodes get some)."""
        import ray

        time.sleep(seconds)
        return str(ray.get_runtime_context().get_node_id())

    with Runner(1, address=cluster) as ray_runner:
        nodes = ray_runner.map(_node, [(2.0,)] * 4, "nodes", ["a", "b", "c", "d"])
        remote = ray_runner.map(evaluate_job, jobs, "ray", list(policies))
    assert len(set(nodes)) == 2

    def shown(batches):
        return [[[repr(r.as_dict()) for r in recs] for recs in b] for b in batches]

    assert shown(remote) == shown(local)


def test_the_command_line_on_the_cluster_writes_the_local_tables(cluster, tmp_path):
    cmd = [sys.executable, str(ROOT / "agents" / "benchmark.py"), "--parts", "analytic", "--episodes", "4"]
    subprocess.run([*cmd, "--workers", "1", "--out", str(tmp_path / "local")], check=True, capture_output=True)
    run = subprocess.run(
        [*cmd, "--address", cluster, "--out", str(tmp_path / "ray")], check=True, capture_output=True, text=True
    )
    assert f"on Ray at {cluster}" in run.stderr
    local, remote = (json.loads((tmp_path / k / "analytic" / "runs.json").read_text()) for k in ("local", "ray"))
    assert remote["published"] == local["published"] and remote["random"] == local["random"]
    assert len(local["random"]) == 4 * len({r["controller"] for r in local["random"]})
