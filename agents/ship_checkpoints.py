"""Copy the final policies of finished runs into checkpoints/<env>/ with a manifest (weights only).

Each policy is written as NAME.safetensors (its tensors) and NAME.json (its description), the format
``ibvs_gym.rl.policy_io`` loads without unpickling anything.

Usage: .venv/bin/python agents/ship_checkpoints.py --results runs/sweep/results.json [more.json ...]
       [--dest checkpoints/PointServo-v0]  (the manifest lists exactly the runs given; with --append,
       also the entries it had that these runs do not replace)
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from ibvs_gym._io import write_text
from ibvs_gym.rl.policy_io import save_policy
from ibvs_gym.rl.shipped import ALGOS, check_clean_commit, read_manifest
from ibvs_gym.rl.train import load_run

#: The training command, as the README's commands run it (the venv's interpreter).
TRAIN = ".venv/bin/python agents/train_ppo.py"


def _wall_s(run: Path) -> float:
    """The training wall time of a run, s: the last row of its learning curve."""
    rows = (run / "learning_curve.csv").read_text().strip().splitlines()[1:]
    return float(rows[-1].split(",")[1]) if rows else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--results", type=Path, nargs="+", required=True, help="the JSON files written by agents/sweep.py --out"
    )
    parser.add_argument("--dest", type=Path, default=Path("checkpoints/PointServo-v0"))
    parser.add_argument(
        "--append",
        action="store_true",
        help="keep the entries of --dest's manifest that these runs do not replace (same weights name)",
    )
    args = parser.parse_args(argv)
    kept = read_manifest(args.dest) if args.append and (args.dest / "manifest.json").exists() else []
    entries = []
    results = [r for path in args.results for r in json.loads(path.read_text())]
    # every run from a clean commit before anything is written
    commits = [
        check_clean_commit((Path(r["run"]) / "git_commit.txt").read_text().strip(), f"{r['run']}/git_commit.txt")
        for r in results
    ]
    for r, commit in zip(results, commits, strict=True):
        run = Path(r["run"])
        model, cfg = load_run(run)
        expected = {
            ("ppo", "error_gain"): "ErrorGainPolicy",
            ("ppo", "mlp"): "ActorCriticPolicy",
            ("ppo", "set"): "SetGainPolicy",
            ("ppo", "pixels"): "PixelPointPolicy",
            ("ppo", "contact"): "ActorCriticPolicy",
            ("recurrent_ppo", "mlp"): "RecurrentActorCriticPolicy",
            ("recurrent_ppo", "error_gain"): "ErrorGainRecurrentPolicy",
            ("sac", "error_gain"): "ErrorGainSACPolicy",
            ("sac", "mlp"): "SACPolicy",
        }[(cfg.algo, cfg.hyper.policy)]
        if type(model.policy).__name__ != expected:
            raise SystemExit(f"{run}: the policy is a {type(model.policy).__name__}, the config says {expected}")
        algo = Path(r["config"]).stem  # configs/<algo>.yaml
        if algo not in ALGOS:
            raise SystemExit(f"{r['config']}: the config's name must be one of {sorted(ALGOS)}")
        name = f"{algo}_seed{r['seed']}"
        save_policy(model.policy, args.dest / f"{name}.safetensors", args.dest / f"{name}.json")
        shutil.copyfile(run / "learning_curve.csv", args.dest / f"{name}_learning_curve.csv")
        entries.append(
            {
                "weights": f"{name}.safetensors",
                "description": f"{name}.json",
                "algo": algo,
                "seed": int(r["seed"]),
                "config": r["config"],
                "env_id": cfg.env_id,
                "env_kwargs": cfg.env_kwargs,
                "tiers": cfg.tiers,
                "policy": cfg.hyper.policy,
                "policy_class": type(model.policy).__name__,
                "residual": cfg.residual,
                "residual_scale": cfg.residual_scale,
                "residual_base": cfg.residual_base,
                "residual_gain": cfg.residual_gain,
                "validation_tier": cfg.validation_tier,
                "timesteps": int(model.num_timesteps),
                "validation_success": r["success"],
                "command": f"{TRAIN} --env {cfg.env_id} --config {r['config']} --seed {r['seed']}",
                "commit": commit,
                "wall_s": _wall_s(run),
                "learning_curve": f"{name}_learning_curve.csv",
            }
        )
    names = {e["weights"] for e in entries}
    kept = [e for e in kept if e["weights"] not in names]
    write_text(args.dest / "manifest.json", json.dumps({"checkpoints": kept + entries}, indent=1) + "\n")
    print(f"shipped {len(entries)} policies to {args.dest}" + (f" beside {len(kept)} kept" if kept else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
