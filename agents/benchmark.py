"""The ibvs-gym benchmark's command line (``make benchmark``): ``ibvs_gym.benchmark.cli``.

Usage: ``.venv/bin/python agents/benchmark.py [--parts analytic,env,robustness,arm,features] [--episodes 200]
[--seed 0] [--quick] [--out results/] [--readme README.md]``; ``--help`` lists every option, and
``ibvs_gym.benchmark`` says what each part measures.
"""

from ibvs_gym.benchmark.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
