"""Training checkpoints without pickle: tensors (safetensors) plus a JSON state, and restart points.

A checkpoint at step N is ``step_N.safetensors`` (the policy's and Adam's tensors) and ``step_N.json``
(the policy's description, Adam's hyperparameters, the step and update counts, the reward
normalization statistics and the learning curve up to N with its cumulative wall time); then
``last.json`` names it. Each file is written atomically and ``last.json`` last, so a kill at any moment
leaves the previous complete checkpoint named. Nothing here unpickles: the tensors are safetensors, the
rest JSON, and every name ``last.json`` gives is resolved inside the checkpoints folder.

Restart points make resumed runs equal uninterrupted ones: a checkpoint is taken between two PPO
rollouts, after which the run reseeds every generator with ``seed + N`` and resets its envs, exactly
what a resumed run does before its first rollout. An interrupted run resumed from step N therefore
computes bitwise what the uninterrupted run computes after step N (``tests/test_rl.py`` kills runs
with SIGKILL to check it).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from ibvs_gym._io import resolve_inside, write_atomic, write_text
from ibvs_gym.rl.policy_io import describe

FORMAT = "ibvs-gym-checkpoint/1"
#: a test hook: seconds to sleep between the tensors and last.json of a checkpoint (kill tests)
DELAY_ENV = "IBVS_GYM_CHECKPOINT_DELAY"


def _rms(rms: Any) -> dict[str, Any]:
    return {"mean": np.asarray(rms.mean, np.float64).tolist(), "var": np.asarray(rms.var, np.float64).tolist(),
            "count": float(rms.count)}  # fmt: skip


def _set_rms(rms: Any, d: dict[str, Any]) -> None:
    shape = np.shape(rms.mean)
    rms.mean = np.asarray(d["mean"], np.float64).reshape(shape)
    rms.var = np.asarray(d["var"], np.float64).reshape(shape)
    rms.count = float(d["count"])


def save_checkpoint(folder: Path, model: PPO, curve: list[dict[str, Any]], wall_s: float) -> Path:
    """Write the checkpoint of ``model`` at its step (see the module docstring); returns its JSON path."""
    folder.mkdir(parents=True, exist_ok=True)
    step = int(model.num_timesteps)
    env = model.get_env()
    if not isinstance(env, VecNormalize):
        raise TypeError("save_checkpoint: the model's env must be a VecNormalize")
    optim = model.policy.optimizer.state_dict()
    tensors = {f"policy.{k}": v.detach().cpu().contiguous() for k, v in model.policy.state_dict().items()}
    for idx, st in optim["state"].items():
        for key, value in st.items():
            tensors[f"adam.{idx}.{key}"] = value.detach().cpu().contiguous()
    groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in optim["param_groups"]]
    state = {
        "format": FORMAT,
        "step": step,
        "n_updates": int(model._n_updates),
        "policy": describe(model.policy),
        "adam_param_groups": groups,
        "adam_state_keys": {str(i): sorted(st) for i, st in optim["state"].items()},
        "ret_rms": _rms(env.ret_rms),
        "obs_rms": None if not env.norm_obs else _rms(env.obs_rms),
        "curve": curve,
        "wall_s": float(wall_s),
    }
    weights, meta = folder / f"step_{step}.safetensors", folder / f"step_{step}.json"
    write_atomic(weights, lambda tmp: save_file(tensors, tmp, metadata={"format": FORMAT}))
    write_text(meta, json.dumps(state, indent=0, allow_nan=False))
    delay = float(os.environ.get(DELAY_ENV, "0") or 0)
    if delay > 0:
        time.sleep(delay)
    write_text(folder / "last.json", json.dumps({"step": step, "weights": weights.name, "state": meta.name}))
    return meta


def latest(folder: Path) -> tuple[Path, Path] | None:
    """(weights, state) of the checkpoint ``last.json`` names, both inside ``folder``; None if none."""
    last = folder / "last.json"
    if not last.exists():
        return None
    try:
        d = json.loads(last.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{last}: not JSON ({exc})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{last}: expected an object")
    return resolve_inside(folder, d.get("weights"), f"{last}: weights"), resolve_inside(
        folder, d.get("state"), f"{last}: state"
    )


def read_checkpoint(weights: Path, state_path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The tensors and the JSON state of a checkpoint (no unpickling)."""
    try:
        state = json.loads(state_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{state_path}: not JSON ({exc})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"{state_path}: not an {FORMAT} checkpoint")
    try:
        tensors = load_file(str(weights), device="cpu")
    except Exception as exc:  # safetensors' own error types for a malformed file
        raise ValueError(f"{weights}: not a safetensors file ({exc})") from None
    return tensors, state


def restore(model: PPO, tensors: dict[str, torch.Tensor], state: dict[str, Any]) -> None:
    """Load a checkpoint into a freshly built ``model`` of the same configuration (strict shapes)."""
    policy = {k[len("policy.") :]: v for k, v in tensors.items() if k.startswith("policy.")}
    expected = model.policy.state_dict()
    if set(policy) != set(expected) or any(policy[k].shape != expected[k].shape for k in expected):
        raise ValueError("checkpoint: its policy tensors do not match the configuration's network")
    model.policy.load_state_dict(policy, strict=True)
    optim_state: dict[int, dict[str, torch.Tensor]] = {}
    for idx, keys in state["adam_state_keys"].items():
        optim_state[int(idx)] = {key: tensors[f"adam.{idx}.{key}"] for key in keys}
    groups = [dict(g, betas=tuple(g["betas"])) if "betas" in g else dict(g) for g in state["adam_param_groups"]]
    model.policy.optimizer.load_state_dict({"state": optim_state, "param_groups": groups})
    model.num_timesteps = int(state["step"])
    model._n_updates = int(state["n_updates"])
    env = model.get_env()
    assert isinstance(env, VecNormalize)
    _set_rms(env.ret_rms, state["ret_rms"])
    if state.get("obs_rms") is not None:
        _set_rms(env.obs_rms, state["obs_rms"])


def restart_point(model: PPO, seed: int) -> None:
    """Reseed every generator with ``seed + step`` and reset the envs, as a resumed run starts."""
    model.set_random_seed(seed + int(model.num_timesteps))
    model._last_obs = model.env.reset()  # type: ignore[union-attr, assignment]
    model._last_episode_starts = np.ones((model.env.num_envs,), dtype=bool)  # type: ignore[union-attr]
