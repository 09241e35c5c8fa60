"""The benchmark's Runner: jobs run side by side in worker processes give the records of the serial run,
field for field (every job is seeded and deterministic), in the order of the jobs; bad input is refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from ibvs_gym.baselines import BASELINES, tuned_policy
from ibvs_gym.benchmark.common import EVAL_SEED_BASE, load_learned, zero_policy
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.evaluation import evaluate_job

ROOT = Path(__file__).resolve().parents[1]


def _fail(x: int) -> int:
    if x == 2:
        raise ValueError("job 2 fails")
    return x * x


@pytest.fixture
def one_torch_thread():
    """The benchmark's setting (cli.main), which the workers take: a network's sums depend on the threads."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_workers_give_the_serial_records_in_order(one_torch_thread):
    template = PointServoVectorEnv(1)
    learned = load_learned(ROOT / "checkpoints" / "PointServo-v0", 1)
    policies = {
        "IBVS current (tuned)": tuned_policy("IBVS current", template, "noisy"),
        "IBVS tracking Kalman": BASELINES["IBVS tracking Kalman"].policy(template),  # stateful
        "zero action": zero_policy(template),
        "PPO seed 0": learned["PPO"][0][1],
    }
    runs = [("noisy", None), ("tracking", None)]
    jobs = [(p, label, runs, [3, 2], EVAL_SEED_BASE, getattr(p, "stateless", True)) for label, p in policies.items()]
    labels = list(policies)
    with Runner(1) as serial:
        here = serial.map(evaluate_job, jobs, "serial", labels)
    with Runner(2) as parallel:
        there = parallel.map(evaluate_job, jobs, "parallel", labels)
        again = parallel.map(evaluate_job, jobs[::-1], "reused pool", labels[::-1])  # the pool serves a 2nd part

    def shown(batches):  # every field of every record, NaN included (repr: nan == nan is False)
        return [[[repr(r.as_dict()) for r in recs] for recs in b] for b in batches]

    assert shown(here) == shown(there)
    assert shown(again[::-1]) == shown(here)
    assert len(here) == 4 and all(len(b) == 2 and len(b[0]) == 3 and len(b[1]) == 2 for b in here)
    assert {r.policy for b in here for recs in b for r in recs} == set(labels)


def test_a_failing_job_raises_here_and_bad_arguments_are_refused():
    with Runner(2) as runner, pytest.raises(ValueError, match="job 2 fails"):
        runner.map(_fail, [(1,), (2,), (3,)], "fails", ["1", "2", "3"])
    with Runner(1) as runner:
        assert runner.map(_fail, [(3,), (4,)], "ok", ["3", "4"]) == [9, 16]
        with pytest.raises(ValueError, match=r"^labels: one per job"):
            runner.map(_fail, [(3,)], "x", [])
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match=r"^workers must be an integer >= 1"):
            Runner(bad)  # type: ignore[arg-type]


def _started(pause: float) -> float:
    """When the job started (the clock of this machine), after which it takes ``pause`` s."""
    import time

    began = time.time()
    time.sleep(pause)
    return began


def test_a_lower_ranks_jobs_go_to_the_workers_before_a_higher_ranks_waiting_ones():
    """Two parts side by side, as the CLI runs them: the rank-1 part's 8 jobs are queued first, the rank-0
    part's 2 jobs a moment later, and still start before the rank-1 jobs that were waiting (at most one per
    worker and one more were already handed to the pool); in one rank, first come first served."""
    import threading

    with Runner(2) as runner:
        runner.map(int, [(0,)] * 2, "warm", ["0"] * 2)  # the workers up
        late: list[float] = []

        def part():
            with runner.priority(1):
                late.extend(runner.map(_started, [(0.3,)] * 8, "late", [str(i) for i in range(8)]))

        thread = threading.Thread(target=part)
        thread.start()
        import time

        time.sleep(0.15)
        with runner.priority(0):
            first = runner.map(_started, [(0.01,)] * 2, "first", ["a", "b"])
        thread.join()
    assert all(late[i] < late[i + 2] for i in range(6))  # one rank: in order (two at a time)
    assert max(first) < late[4]  # ahead of the rank-1 jobs that were still waiting
