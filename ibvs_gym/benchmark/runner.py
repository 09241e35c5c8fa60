"""Where the benchmark's jobs run: one after the other in this process, side by side in worker processes, or
as Ray tasks on a cluster.

A part hands its independent jobs (a module-level function and its arguments: one ``evaluate_batch`` call
of a policy on its tiers, one controller's servo runs) to ``Runner.map`` and gets their results back in
order. Every job is deterministic given its arguments (seeded episodes) and torch's thread count (a
network's sums depend on it): the workers take one thread, as ``cli.main`` sets for its own process, so
the tables do not depend on where or in which order the jobs ran; ``tests/test_benchmark_runner.py``
checks the parallel run against the serial one, record for record.

Worker processes are started by ``forkserver`` (fresh interpreters, no inherited threads, GL contexts or
torch state), once per run, and reused by every part. With a Ray address (``agents/benchmark.py --address
HOST:PORT``, a cluster started with ``ray start``; ``"local"`` starts one in this process), every job is a
Ray task of one CPU on whichever node has one; the nodes need this checkout's environment (the same
``.venv``). The jobs' arguments travel by pickle between this run's own processes; nothing is read from a
file that way.
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import itertools
import multiprocessing
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Any

from ibvs_gym._ray import connect

#: What the forkserver imports once, before it forks every worker from itself.
PRELOAD = ["ibvs_gym.benchmark.common", "torch"]


def start_forkserver() -> None:
    """Start the workers' forkserver now, without waiting for it: it imports ``PRELOAD`` (about 5 s) while the
    caller imports the rest of the benchmark, instead of after it (``agents/benchmark.py`` calls this first;
    ``Runner`` then finds the server running, or starts it itself)."""
    from multiprocessing import forkserver

    multiprocessing.get_context("forkserver").set_forkserver_preload(PRELOAD)
    forkserver.ensure_running()


def _init_worker() -> None:
    """Each worker as the main process is set up: one torch thread (the batches are small, and the cores
    are the workers'). Headless MuJoCo needs nothing here: ``ibvs_gym.arm.scene`` sets it at import."""
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency; a worker without it runs analytic jobs
        return
    torch.set_num_threads(1)


def _job(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    """A Ray task: the worker set up as the pool's are, then the job."""
    _init_worker()
    return fn(*args)


class Runner:
    """Runs jobs here (``workers=1``), in ``workers`` processes side by side, or as Ray tasks (``address``).

    Args:
        workers: how many processes run jobs at once (1: in this process, no pool); with ``address="local"``
            the CPUs of the Ray instance it starts.
        address: a Ray cluster's address (``HOST:PORT`` of its head, or ``"auto"``), ``"local"`` (a Ray
            instance in this process), or None (no Ray).
    """

    def __init__(self, workers: int = 1, address: str | None = None) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        if address is not None and (not isinstance(address, str) or not address.strip()):
            raise ValueError(f"address must be a Ray address (HOST:PORT, auto or local) or None, got {address!r}")
        self.workers = workers
        self.address = address
        self._pool: ProcessPoolExecutor | None = None
        self._ray = False
        self._lock = threading.Lock()
        # the jobs waiting for a worker, lowest (rank, order) first, and how many the pool holds
        self._waiting: list[tuple[int, int, Callable[..., Any], tuple[Any, ...], Future[Any]]] = []
        self._order = itertools.count()
        self._held = 0
        self._dispatch = threading.RLock()  # a done callback may run in the thread that submits
        self._local = threading.local()

    def __enter__(self) -> Runner:
        """Start the workers now, so that they import while this process prepares the first part's jobs."""
        if self.address is None and self.workers > 1:
            self._start_pool()
        return self

    def _start_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            context = multiprocessing.get_context("forkserver")
            # the server imports these once and forks every worker from itself, ready
            context.set_forkserver_preload(PRELOAD)
            self._pool = ProcessPoolExecutor(self.workers, mp_context=context, initializer=_init_worker)
            for _ in range(self.workers):  # a process pool starts its workers lazily: start them
                self._pool.submit(int)
        return self._pool

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextlib.contextmanager
    def priority(self, rank: int) -> Iterator[None]:
        """Within it, this thread's ``map`` calls hand their jobs to the workers before those of a higher rank
        (the parts side by side: the one whose report takes longest to write goes first, so that its writing
        overlaps the others' jobs); jobs of one rank go in the order they came."""
        before = getattr(self._local, "rank", 0)
        self._local.rank = int(rank)
        try:
            yield
        finally:
            self._local.rank = before

    def close(self) -> None:
        """Stop the worker processes, or leave the Ray cluster (a no-op without them)."""
        if self._pool is not None:
            with self._dispatch:
                for *_, waiting in self._waiting:
                    waiting.cancel()
                self._waiting.clear()
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._ray:
            import ray

            ray.shutdown()
            self._ray = False

    def map(
        self, fn: Callable[..., Any], jobs: Sequence[tuple[Any, ...]], desc: str, labels: Sequence[str]
    ) -> list[Any]:
        """``[fn(*args) for args in jobs]``, computed here or in the workers; a progress bar on stderr
        (``desc``, and each job's label as it runs or ends). An error in a job is raised here."""
        from tqdm import tqdm

        if len(labels) != len(jobs):
            raise ValueError(f"labels: one per job ({len(jobs)}), got {len(labels)}")
        bar = tqdm(total=len(jobs), desc=desc, file=sys.stderr)
        try:
            if self.address is not None:
                return self._ray_map(fn, jobs, labels, bar)
            if self.workers == 1:
                out = []
                for args, label in zip(jobs, labels, strict=True):
                    bar.set_postfix_str(label)
                    out.append(fn(*args))
                    bar.update()
                return out
            futures: dict[Future[Any], str] = {
                self._queue(fn, args): label for args, label in zip(jobs, labels, strict=True)
            }
            for future in as_completed(futures):
                future.result()  # a job's error, at once
                bar.set_postfix_str(futures[future])
                bar.update()
            return [f.result() for f in futures]
        finally:
            bar.close()

    def _queue(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> Future[Any]:
        """A future of ``fn(*args)``, which the pool gets when a worker is about to be free, lowest rank first.

        Why not ``pool.submit`` at once: the pool runs what it holds first come, first served, so the parts'
        jobs would run in the order their threads happened to call ``map``."""
        mine: Future[Any] = Future()
        with self._dispatch:
            heapq.heappush(self._waiting, (getattr(self._local, "rank", 0), next(self._order), fn, args, mine))
            self._feed()
        return mine

    def _feed(self) -> None:
        """Hand waiting jobs to the pool while it holds fewer than one per worker and one more (the next job's
        arguments travel while the workers run)."""
        pool = self._start_pool()
        with self._dispatch:
            while self._waiting and self._held < self.workers + 1:
                _, _, fn, args, mine = heapq.heappop(self._waiting)
                if not mine.set_running_or_notify_cancel():
                    continue
                self._held += 1
                pool.submit(fn, *args).add_done_callback(functools.partial(self._done, mine))

    def _done(self, mine: Future[Any], real: Future[Any]) -> None:
        with self._dispatch:
            self._held -= 1
            if self._pool is not None:
                self._feed()
        if real.cancelled():
            mine.set_exception(RuntimeError("the job was cancelled: the runner was closed"))
        elif real.exception() is not None:
            mine.set_exception(real.exception())  # type: ignore[arg-type]
        else:
            mine.set_result(real.result())

    def _connect_ray(self) -> None:
        if not self._ray:
            connect(self.address, self.workers, log_to_driver=False)
            self._ray = True

    def _ray_map(
        self, fn: Callable[..., Any], jobs: Sequence[tuple[Any, ...]], labels: Sequence[str], bar: Any
    ) -> list[Any]:
        import ray

        with self._lock:  # the parts may call from threads of their own
            self._connect_ray()
        task = ray.remote(num_cpus=1)(_job)
        refs = [task.remote(fn, args) for args in jobs]
        where = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            bar.set_postfix_str(labels[where[ready[0]]])
            bar.update()
        return list(ray.get(refs))
