"""The shipped checkpoints: policy weights (no optimizer) with a manifest of how each was made.

``checkpoints/<env>/manifest.json`` lists, for each file, the algorithm, the seed, the config, the exact
training command, the commit it was trained at and its validation success. ``load_policies`` turns
them into SB3 predictors for the benchmark (residual ones wrapped with IBVS underneath).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from stable_baselines3.common.policies import ActorCriticPolicy

from ibvs_gym.rl.features import ErrorGainPolicy
from ibvs_gym.rl.residual import ResidualPolicy

ALGOS = {
    "ppo": "PPO",
    "residual_ppo": "Residual PPO",
    "ppo_mixed": "PPO mixed tiers",
    "residual_ppo_mixed": "Residual PPO mixed tiers",
}


def read_manifest(folder: Path) -> list[dict[str, Any]]:
    path = Path(folder) / "manifest.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no shipped checkpoints (see agents/ship_checkpoints.py)")
    return json.loads(path.read_text())["checkpoints"]


def load_policy(folder: Path, entry: dict[str, Any]) -> Any:
    """An SB3 predictor for one manifest entry."""
    # BasePolicy.load rebuilds the class it is called on: it must be the one that was saved
    cls = ErrorGainPolicy if entry.get("policy", "error_gain") == "error_gain" else ActorCriticPolicy
    policy = cls.load(str(Path(folder) / entry["file"]), device="cpu")
    if type(policy) is not cls:
        raise ValueError(f"{entry['file']}: expected a {cls.__name__}, got {type(policy).__name__}")
    if entry["residual"]:
        return ResidualPolicy(policy, entry["residual_scale"], entry.get("env_kwargs") or {})
    return policy


def load_policies(folder: Path) -> dict[str, list[tuple[int, Any]]]:
    """{"PPO": [(seed, predictor), ...], "Residual PPO": [...]} from a checkpoints folder."""
    out: dict[str, list[tuple[int, Any]]] = {}
    for entry in read_manifest(folder):
        out.setdefault(ALGOS[entry["algo"]], []).append((int(entry["seed"]), load_policy(folder, entry)))
    return out
