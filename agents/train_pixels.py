"""Train PPO with SB3's CnnPolicy on ArmServoPixels-v0 and score it on the nominal tier.

The config (``configs/pixels/ppo_cnn.yaml``, YAML, every key checked) gives the budget and the PPO
settings; the policy is written as tensors plus a JSON description (``ibvs_gym.rl.policy_io``, loaded
without unpickling) under ``--out``, with ``NAME_result.json`` (the repository keeps only the result:
the weights are over its 5 MB bound for tracked files): the validation success (Wilson interval),
median steps and final error on ``eval_episodes`` nominal episodes, next to tuned IBVS from the rendered
features on the same seeds. Environments: SB3's DummyVecEnv of single envs (one process: on two cores
a SubprocVecEnv is slower).

Usage: .venv/bin/python agents/train_pixels.py [--config configs/pixels/ppo_cnn.yaml] [--seed 0]
       [--out checkpoints/ArmServoPixels-v0] [--total-timesteps N]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

KEYS = {
    "env_id": str,
    "env_kwargs": dict,
    "total_timesteps": int,
    "n_envs": int,
    "n_steps": int,
    "batch_size": int,
    "n_epochs": int,
    "learning_rate": float,
    "gamma": float,
    "gae_lambda": float,
    "clip_range": float,
    "ent_coef": float,
    "log_std_init": float,
    "eval_episodes": int,
}
#: Validation seeds (as ibvs_gym.rl.train's): apart from training (< 10**6) and the benchmark (10**6 + i).
VALIDATION_SEED = 2 * 10**6


def load(path: Path) -> dict[str, Any]:
    import yaml

    cfg = yaml.safe_load(path.read_text())
    if not isinstance(cfg, dict) or set(cfg) != set(KEYS):
        raise SystemExit(f"{path}: needs exactly the keys {sorted(KEYS)}")
    for key, kind in KEYS.items():
        ok = isinstance(cfg[key], kind) or (kind is float and isinstance(cfg[key], int))
        if not ok or isinstance(cfg[key], bool):
            raise SystemExit(f"{path}: {key} must be a {kind.__name__}, got {cfg[key]!r}")
    return cfg


def episodes(env: Any, act: Any, n: int) -> list[tuple[bool, int, float]]:
    """(success, steps, final pixel error) of n episodes seeded VALIDATION_SEED + i."""
    out = []
    for i in range(n):
        obs, info = env.reset(seed=VALIDATION_SEED + i)
        steps = 0
        for _ in range(250):
            obs, _, term, trunc, info = env.step(act(obs))
            steps += 1
            if term or trunc:
                break
        out.append((bool(info["is_success"]), steps, float(info["pixel_error"])))
    return out


def summary(rows: list[tuple[bool, int, float]]) -> dict[str, float | None]:
    from ibvs_gym.evaluation import wilson

    ok = [r for r in rows if r[0]]
    lo, hi = wilson(len(ok), len(rows))
    return {
        "success": len(ok) / len(rows),
        "wilson_low": lo,
        "wilson_high": hi,
        "median_steps_success": float(np.median([r[1] for r in ok])) if ok else None,
        "median_final_error_px": float(np.median([r[2] for r in rows])),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=Path("configs/pixels/ppo_cnn.yaml"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("checkpoints/ArmServoPixels-v0"))
    parser.add_argument("--total-timesteps", type=int, default=None)
    args = parser.parse_args(argv)
    cfg = load(args.config)
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    import ibvs_gym
    from ibvs_gym import baselines
    from ibvs_gym._io import git_commit, write_text
    from ibvs_gym.rl.policy_io import save_policy

    torch.set_num_threads(1)
    total = cfg["total_timesteps"] if args.total_timesteps is None else args.total_timesteps
    venv = make_vec_env(
        cfg["env_id"], n_envs=cfg["n_envs"], seed=args.seed, vec_env_cls=DummyVecEnv, env_kwargs=cfg["env_kwargs"]
    )
    model = PPO(
        "CnnPolicy",
        venv,
        n_steps=cfg["n_steps"],
        batch_size=cfg["batch_size"],
        n_epochs=cfg["n_epochs"],
        learning_rate=cfg["learning_rate"],
        gamma=cfg["gamma"],
        gae_lambda=cfg["gae_lambda"],
        clip_range=cfg["clip_range"],
        ent_coef=cfg["ent_coef"],
        seed=args.seed,
        device="cpu",
        verbose=0,
        policy_kwargs={"log_std_init": cfg["log_std_init"]},
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, progress_bar=False)
    wall = time.perf_counter() - t0
    name = f"ppo_pixels_seed{args.seed}"
    args.out.mkdir(parents=True, exist_ok=True)
    save_policy(model.policy, args.out / f"{name}.safetensors", args.out / f"{name}.json")
    env = gym.make(cfg["env_id"], **cfg["env_kwargs"])
    cnn = summary(episodes(env, lambda o: model.policy.predict(o, deterministic=True)[0], cfg["eval_episodes"]))
    rendered = gym.make("ibvs_gym/ArmServo-v0", features="rendered")
    ibvs = baselines.tuned_policy("IBVS current", rendered, "nominal", "ibvs_gym/ArmServo-v0")
    ref = summary(episodes(rendered, lambda o: ibvs.predict(o, deterministic=True)[0], cfg["eval_episodes"]))
    result = {
        "policy": name,
        "config": str(args.config),
        "seed": args.seed,
        "timesteps": int(model.num_timesteps),
        "wall_s": round(wall, 1),
        "commit": git_commit(),
        "package": ibvs_gym.__version__,
        "command": "agents/train_pixels.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "validation_tier": "nominal",
        "episodes": cfg["eval_episodes"],
        "cnn_ppo": cnn,
        "ibvs_current_rendered_tuned": ref,
    }
    write_text(args.out / f"{name}_result.json", json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
