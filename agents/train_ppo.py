"""Train PPO (residual PPO, DAgger, or SAC for a config with a sac section) on an ibvs-gym env: a thin CLI
over ``ibvs_gym.rl.train``.

Examples:
    .venv/bin/python agents/train_ppo.py --env ibvs_gym/PointServo-v0 --config configs/ppo.yaml --seed 0
    .venv/bin/python agents/train_ppo.py --env ibvs_gym/PointServo-v0 --config configs/residual_ppo.yaml --seed 0
    .venv/bin/python agents/train_ppo.py --resume runs/PointServo-v0__ppo__0__20261213-020000
    .venv/bin/python agents/train_ppo.py ... --ship my_policies/ppo_seed0  (writes .safetensors and .json)
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from ibvs_gym.rl.config import TrainConfig, load_config
from ibvs_gym.rl.train import Interrupted, train


def override(cfg: TrainConfig, args: argparse.Namespace) -> TrainConfig:
    """The config with the command line's overrides, checked as the YAML is (ValueError naming the key)."""
    top = {k: getattr(args, k) for k in ("total_timesteps", "eval_every", "eval_episodes", "checkpoint_every")}
    top = {k: v for k, v in top.items() if v is not None}
    if args.n_envs is None:
        return replace(cfg, **top)
    if cfg.sac is not None:
        return replace(cfg, **top, sac=replace(cfg.sac, n_envs=args.n_envs))
    return replace(cfg, **top, ppo=replace(cfg.ppo, n_envs=args.n_envs))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="ibvs_gym/PointServo-v0", help="env id (a key of the config file)")
    parser.add_argument("--config", type=Path, default=Path("configs/ppo.yaml"), help="YAML keyed by env id")
    parser.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    parser.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders go (default runs/)")
    parser.add_argument("--resume", type=Path, default=None, help="continue this run folder from its last checkpoint")
    parser.add_argument("--total-timesteps", type=int, default=None, help="override the config's budget")
    parser.add_argument(
        "--ship", type=Path, default=None, help="also write the final policy as PATH.safetensors and PATH.json"
    )
    parser.add_argument("--eval-every", type=int, default=None, help="override the config's eval_every (steps)")
    parser.add_argument("--eval-episodes", type=int, default=None, help="override the config's eval_episodes")
    parser.add_argument("--checkpoint-every", type=int, default=None, help="override the config's checkpoint_every")
    parser.add_argument("--n-envs", type=int, default=None, help="override the config's n_envs (ppo's or sac's)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard logs")
    args = parser.parse_args(argv)
    if args.resume is not None:
        from ibvs_gym.rl.train import load_run_config

        cfg, seed = load_run_config(args.resume)
    else:
        cfg, seed = load_config(args.config, args.env), args.seed
    try:
        cfg = override(cfg, args)
    except ValueError as exc:  # the config's own checks, naming the setting
        parser.error(str(exc))
    command = sys.argv if argv is None else ["agents/train_ppo.py", *argv]
    try:
        run = train(
            cfg,
            seed,
            args.runs_dir,
            resume=args.resume,
            progress_bar=not args.no_progress,
            tensorboard=not args.no_tensorboard,
            argv=command,
        )
    except Interrupted as stop:
        where = (
            f"a checkpoint is in {stop.run}"
            if stop.checkpointed
            else f"stopped during the imitation, so {stop.run} holds no checkpoint (a resume starts it from step 0)"
        )
        print(
            f"\ninterrupted; {where}\nresume with: {sys.executable} agents/train_ppo.py --resume {stop.run}",
            file=sys.stderr,
        )
        return 130
    except KeyboardInterrupt:  # before training began: nothing to resume from
        print("\ninterrupted before training started; no checkpoint was written", file=sys.stderr)
        return 130
    print(f"run folder: {run}")
    print((run / "learning_curve.csv").read_text())
    if args.ship is not None:
        from ibvs_gym.rl.policy_io import save_policy
        from ibvs_gym.rl.train import load_run

        model, _ = load_run(run)
        weights, description = (
            args.ship.with_name(args.ship.name + ".safetensors"),
            args.ship.with_name(args.ship.name + ".json"),
        )
        save_policy(model.policy, weights, description)
        print(f"shipped the policy to {weights} and {description}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
