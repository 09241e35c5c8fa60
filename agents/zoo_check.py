"""Train PPO with rl-zoo3 from the project's config (``ibvs_gym.rl.zoo``) and score it as train_ppo's runs are.

Runs the README's rl-zoo3 command (with ``-f LOG_FOLDER``), then evaluates the zoo's final model on the
config's validation episodes (the learning curve's: same tier, count and seeds) and prints its success
next to the shipped PPO of the same seed, trained by agents/train_ppo.py on the same config and budget.

Usage: .venv/bin/python agents/zoo_check.py --seed 0   (1 M steps: about 6 min on 2 cores)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

from ibvs_gym.evaluation import evaluate, wilson
from ibvs_gym.rl.config import load_config
from ibvs_gym.rl.shipped import SHIPPED, read_manifest
from ibvs_gym.rl.train import VALIDATION_SEED
from ibvs_gym.rl.zoo import CONFIG, load_zoo_policy


def zoo_command(env_id: str, seed: int, log_folder: Path, timesteps: int | None) -> list[str]:
    cmd = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        "--algo",
        "ppo",
        "--env",
        env_id,
        "--gym-packages",
        "ibvs_gym",
        "-conf",
        "ibvs_gym.rl.zoo",
        "--seed",
        str(seed),
        "--num-threads",
        "1",
        "--device",
        "cpu",
        "-f",
        str(log_folder),
    ]
    return cmd + (["-n", str(timesteps)] if timesteps is not None else [])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="ibvs_gym/PointServo-v0")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--log-folder", type=Path, default=Path("runs/zoo"), help="rl-zoo3's -f (default runs/zoo)")
    parser.add_argument("--timesteps", type=int, default=None, help="override the config's budget (rl-zoo3's -n)")
    args = parser.parse_args(argv)
    cfg = load_config(CONFIG, args.env)
    final = f"ppo/*/{args.env.replace('/', '-')}.zip"  # the zoo's last model (best_model.zip is its EvalCallback's)
    before = set(args.log_folder.glob(final))
    t0 = time.perf_counter()
    subprocess.run(zoo_command(args.env, args.seed, args.log_folder, args.timesteps), check=True)
    wall = time.perf_counter() - t0
    new = sorted(set(args.log_folder.glob(final)) - before)
    if len(new) != 1:
        raise SystemExit(f"expected one new model zip under {args.log_folder}/ppo, found {new}")
    recs = evaluate(
        load_zoo_policy(new[0], cfg),
        "zoo",
        cfg.validation_tier,
        cfg.eval_episodes,
        VALIDATION_SEED,
        env_kwargs=cfg.env_kwargs,
    )
    with zipfile.ZipFile(new[0]) as z:  # SB3's "data" is JSON (its pickled entries are left as text)
        steps = json.loads(z.read("data"))["num_timesteps"]
    k = sum(r.success for r in recs)
    lo, hi = wilson(k, len(recs))
    err = float(np.median([r.final_pixel_error for r in recs]))
    print(
        f"rl-zoo3 PPO seed {args.seed}: {steps} steps in {wall:.0f} s; "
        f"validation success {k}/{len(recs)} = {k / len(recs):.1%} (Wilson 95 % {lo:.1%}-{hi:.1%}), "
        f"median final error {err:.2f} px; model {new[0]}"
    )
    shipped = [e for e in read_manifest(SHIPPED) if e["algo"] == "ppo" and e["seed"] == args.seed]
    for e in shipped:
        print(
            f"agents/train_ppo.py PPO seed {args.seed} (shipped): validation success {e['validation_success']:.1%}, "
            f"{e['timesteps']} steps in {e['wall_s']:.0f} s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
