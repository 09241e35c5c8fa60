"""The ibvs-gym benchmark's command line (``make benchmark``): ``ibvs_gym.benchmark.cli``.

Usage: ``.venv/bin/python agents/benchmark.py [--parts analytic,env,robustness,arm,features] [--episodes 200]
[--seed 0] [--quick] [--out results/] [--readme README.md]``; ``--help`` lists every option, and
``ibvs_gym.benchmark`` says what each part measures.
"""

import argparse

from ibvs_gym.benchmark.runner import start_forkserver


def early_start() -> None:
    """The worker processes' server starts before this process imports the benchmark (the two import side by
    side), unless the jobs run here (``--workers 1``) or on Ray (``--address``)."""
    early = argparse.ArgumentParser(add_help=False)
    early.add_argument("--workers", type=int, default=None)
    early.add_argument("--address", default=None)
    try:
        known, _ = early.parse_known_args()
    except SystemExit:  # a malformed --workers: the CLI's own parser says so
        return
    if known.address is None and (known.workers is None or known.workers > 1):
        start_forkserver()


if __name__ == "__main__":
    early_start()
    from ibvs_gym.benchmark.cli import main

    raise SystemExit(main())
