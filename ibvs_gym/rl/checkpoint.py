"""Training checkpoints without pickle: tensors (safetensors) plus a JSON state, and restart points.

A checkpoint at step N is ``step_N.safetensors`` (the policy's and Adam's tensors) and ``step_N.json``
(the policy's description, Adam's hyperparameters, the step and update counts, the reward
normalization statistics and the learning curve up to N with its cumulative wall time); then
``last.json`` names it. A SAC model's checkpoint holds its three optimizers (the actor's, the
critics', the entropy coefficient's), the entropy coefficient and the filled part of its replay buffer
too (``"algo": "sac"`` in its state). Each file is written atomically and ``last.json`` last, so a kill at any moment
leaves the previous complete checkpoint named. Nothing here unpickles: the tensors are safetensors, the
rest JSON, and every name ``last.json`` gives is resolved inside the checkpoints folder.

Restart points make resumed runs equal uninterrupted ones: a checkpoint is taken between two PPO
rollouts, after which the run reseeds every generator with ``restart_seed(seed, N)`` (a seed inside the
training band) and resets its envs, exactly
what a resumed run does before its first rollout. An interrupted run resumed from step N therefore
computes bitwise what the uninterrupted run computes after step N (``tests/test_rl.py`` kills runs
with SIGKILL to check it).
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import VecNormalize

from ibvs_gym._io import resolve_inside, write_atomic, write_text
from ibvs_gym.rl.policy_io import aliases, check_description, check_finite, describe

FORMAT = "ibvs-gym-checkpoint/1"
#: a test hook: seconds to sleep between the tensors and last.json of a checkpoint (kill tests)
DELAY_ENV = "IBVS_GYM_CHECKPOINT_DELAY"


def _rms(rms: Any) -> dict[str, Any]:
    return {
        "mean": np.asarray(rms.mean, np.float64).tolist(),
        "var": np.asarray(rms.var, np.float64).tolist(),
        "count": float(rms.count),
    }


def _set_rms(rms: Any, d: dict[str, Any]) -> None:
    shape = np.shape(rms.mean)
    rms.mean = np.asarray(d["mean"], np.float64).reshape(shape)
    rms.var = np.asarray(d["var"], np.float64).reshape(shape)
    rms.count = float(d["count"])


def _optimizers(model: PPO | SAC) -> dict[str, torch.optim.Optimizer]:
    """The optimizers a checkpoint holds, by the prefix of their tensors and state keys: PPO's one Adam
    ("adam"); SAC's actor's ("adam"), its critics' and its entropy coefficient's."""
    if isinstance(model, SAC):
        out = {"adam": model.actor.optimizer, "critic_adam": model.critic.optimizer}
        if model.ent_coef_optimizer is not None:
            out["ent_adam"] = model.ent_coef_optimizer
        return out
    return {"adam": model.policy.optimizer}


#: A SAC checkpoint's extra optimizers (``_optimizers``) and the replay buffer's arrays it holds: SB3's
#: ReplayBuffer's (the observations a dict of arrays in a DictReplayBuffer), and HerReplayBuffer's episode
#: bookkeeping (``ep_start`` and ``ep_length`` per transition, ``_current_ep_start`` per row; its info dicts
#: are empty, ``copy_info_dict`` being off).
SAC_OPTIMIZERS = ("critic_adam", "ent_adam")
BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
HER_ARRAYS = ("ep_start", "ep_length")


def _buffer_arrays(buffer: Any) -> dict[str, np.ndarray]:
    """{name: array (buffer_size, n_envs, ...)} of a replay buffer, a dict's arrays as ``name.key``."""
    out = {}
    for name in BUFFER_ARRAYS + (HER_ARRAYS if hasattr(buffer, "ep_length") else ()):
        value = getattr(buffer, name)
        if isinstance(value, dict):
            out.update({f"{name}.{key}": v for key, v in value.items()})
        else:
            out[name] = value
    return out


def save_checkpoint(folder: Path, model: PPO | SAC, curve: list[dict[str, Any]], wall_s: float) -> Path:
    """Write the checkpoint of ``model`` at its step (see the module docstring); returns its JSON path."""
    folder.mkdir(parents=True, exist_ok=True)
    step = int(model.num_timesteps)
    env = model.get_env()
    if not isinstance(env, VecNormalize):
        raise TypeError("save_checkpoint: the model's env must be a VecNormalize")
    full = model.policy.state_dict()
    shared = aliases(full)  # a shared extractor's tensor once (the pixel policy's): safetensors refuses aliases
    tensors = {f"policy.{k}": v.detach().cpu().contiguous() for k, v in full.items() if k not in shared}
    state: dict[str, Any] = {"format": FORMAT, "step": step, "n_updates": int(model._n_updates)}
    for prefix, optimizer in _optimizers(model).items():
        optim = optimizer.state_dict()
        for idx, st in optim["state"].items():
            for key, value in st.items():
                tensors[f"{prefix}.{idx}.{key}"] = value.detach().cpu().contiguous()
        groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in optim["param_groups"]]
        state[f"{prefix}_param_groups"] = groups
        state[f"{prefix}_state_keys"] = {str(i): sorted(st) for i, st in optim["state"].items()}
    if isinstance(model, SAC):
        buffer = model.replay_buffer
        assert buffer is not None
        filled = buffer.buffer_size if buffer.full else buffer.pos
        for name, array in _buffer_arrays(buffer).items():
            tensors[f"buffer.{name}"] = torch.from_numpy(np.ascontiguousarray(array[:filled]))
        if hasattr(buffer, "_current_ep_start"):
            tensors["her._current_ep_start"] = torch.from_numpy(buffer._current_ep_start.copy())
        if model.log_ent_coef is not None:
            tensors["sac.log_ent_coef"] = model.log_ent_coef.detach().cpu().contiguous()
        state["algo"] = "sac"
        state["buffer"] = {"pos": int(buffer.pos), "full": bool(buffer.full)}
    state.update(
        {
            "policy": describe(model.policy),
            "ret_rms": _rms(env.ret_rms),
            "obs_rms": None if not env.norm_obs else _rms(env.obs_rms),
            "curve": curve,
            "wall_s": float(wall_s),
        }
    )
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


#: The most steps a checkpoint may claim (a run of 10**12 steps would take this machine 1000 years).
MAX_STEP = 10**12
#: The learning curve's columns (``train.EvalAgainstIBVS.HEADER``).
CURVE_KEYS = ("timesteps", "wall_s", "success", "median_pixel_error", "ibvs_success")


def _count(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_STEP:
        raise ValueError(f"{where} must be an integer in [0, {MAX_STEP}], got {value!r:.80}")
    return value


def _numbers(value: Any, where: str, low: float = -math.inf, low_open: bool = False) -> np.ndarray:
    ok = isinstance(value, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    a = np.asarray(value if ok else [], dtype=np.float64)
    below = (a <= low) if low_open else (a < low)
    if not ok or not np.isfinite(a).all() or below.any():
        bound = f" and {'>' if low_open else '>='} {low:g}" if math.isfinite(low) else ""
        raise ValueError(f"{where} must be a list of finite numbers{bound}, got {value!r:.80}")
    return a


def _check_rms(d: Any, where: str) -> None:
    if not isinstance(d, dict) or set(d) != {"mean", "var", "count"}:
        raise ValueError(f"{where} must be {{mean, var, count}}, got {d!r:.80}")
    mean = _numbers(d["mean"] if isinstance(d["mean"], list) else [d["mean"]], f"{where}['mean']")
    var = _numbers(d["var"] if isinstance(d["var"], list) else [d["var"]], f"{where}['var']", 0.0)
    if mean.shape != var.shape:
        raise ValueError(f"{where}: mean and var have different sizes")
    _numbers([d["count"]], f"{where}['count']", 0.0, low_open=True)


def check_state(state: Any, tensors: dict[str, torch.Tensor], where: object) -> dict[str, Any]:
    """A checkpoint's JSON state checked field by field against what ``restore`` and a resumed run use
    (counts, the reward-normalisation statistics, the curve rows, Adam's groups and the tensors they name,
    finite policy tensors), so a crafted or damaged state fails here with the field's name instead of deep
    inside a resumed run (a variance of -1 made it NaN; a step of 10**30 failed in seeding).

    Raises:
        ValueError: naming the field.
    """
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"{where}: not an {FORMAT} checkpoint")
    for key in ("step", "n_updates"):
        _count(state.get(key), f"{where}: {key}")
    _numbers([state.get("wall_s")], f"{where}: wall_s", 0.0)
    _check_rms(state.get("ret_rms"), f"{where}: ret_rms")
    if state.get("obs_rms") is not None:
        _check_rms(state["obs_rms"], f"{where}: obs_rms")
    curve = state.get("curve")
    if not isinstance(curve, list):
        raise ValueError(f"{where}: curve must be a list of rows, got {curve!r:.80}")
    for i, row in enumerate(curve):
        if not isinstance(row, dict) or set(row) != set(CURVE_KEYS):
            raise ValueError(f"{where}: curve[{i}] must be an object with {list(CURVE_KEYS)}, got {row!r:.80}")
        _count(row["timesteps"], f"{where}: curve[{i}]['timesteps']")
        _numbers([row[k] for k in CURVE_KEYS[1:]], f"{where}: curve[{i}]")
    algo = state.get("algo", "ppo")
    if algo not in ("ppo", "sac"):
        raise ValueError(f"{where}: algo must be 'ppo' or 'sac', got {algo!r:.80}")
    prefixes = ("adam", *(k for k in SAC_OPTIMIZERS if algo == "sac" and f"{k}_state_keys" in state))
    for prefix in prefixes:
        groups, keys = state.get(f"{prefix}_param_groups"), state.get(f"{prefix}_state_keys")
        if not isinstance(groups, list) or not all(isinstance(g, dict) for g in groups):
            raise ValueError(f"{where}: {prefix}_param_groups must be a list of objects")
        if not isinstance(keys, dict) or not all(isinstance(v, list) for v in keys.values()):
            raise ValueError(f"{where}: {prefix}_state_keys must map parameter indices to lists of names")
        for idx, names in keys.items():
            for name in names:
                if f"{prefix}.{idx}.{name}" not in tensors:
                    raise ValueError(f"{where}: {prefix}_state_keys[{idx!r}] names {name!r}, which the tensors lack")
    if algo == "sac":
        buffer = state.get("buffer")
        if not isinstance(buffer, dict) or set(buffer) != {"pos", "full"} or not isinstance(buffer["full"], bool):
            raise ValueError(f"{where}: buffer must be {{pos, full}}, got {buffer!r:.80}")
        _count(buffer["pos"], f"{where}: buffer['pos']")
        names = [k for k in tensors if k.startswith("buffer.")]
        bases = {k.removeprefix("buffer.").split(".")[0] for k in names}
        if not set(BUFFER_ARRAYS) <= bases or len({len(tensors[k]) for k in names}) != 1:
            raise ValueError(f"{where}: the replay buffer's tensors {list(BUFFER_ARRAYS)} must all be there, as long")
        if "critic_adam_state_keys" not in state:
            raise ValueError(f"{where}: a SAC checkpoint needs critic_adam_param_groups and critic_adam_state_keys")
        check_finite({k: v for k, v in tensors.items() if k.startswith(("buffer.", "sac."))}, where)
        if any(k.startswith("buffer.ep_length") for k in tensors) and "her._current_ep_start" not in tensors:
            raise ValueError(f"{where}: a HER buffer's checkpoint needs her._current_ep_start")
    check_description(state.get("policy"))
    check_finite({k: v for k, v in tensors.items() if k.startswith("policy.")}, where)
    return state


def read_checkpoint(weights: Path, state_path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The tensors and the JSON state of a checkpoint (no unpickling), checked (``check_state``)."""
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
    return tensors, check_state(state, tensors, state_path)


def _load_optimizer(
    optimizer: torch.optim.Optimizer, prefix: str, tensors: dict[str, torch.Tensor], state: dict[str, Any]
) -> None:
    optim_state: dict[int, dict[str, torch.Tensor]] = {}
    for idx, keys in state[f"{prefix}_state_keys"].items():
        optim_state[int(idx)] = {key: tensors[f"{prefix}.{idx}.{key}"] for key in keys}
    groups = [dict(g, betas=tuple(g["betas"])) if "betas" in g else dict(g) for g in state[f"{prefix}_param_groups"]]
    optimizer.load_state_dict({"state": optim_state, "param_groups": groups})


def restore(model: PPO | SAC, tensors: dict[str, torch.Tensor], state: dict[str, Any]) -> None:
    """Load a checkpoint into a freshly built ``model`` of the same configuration (strict shapes)."""
    sac = isinstance(model, SAC)
    algo, wanted = state.get("algo", "ppo"), "sac" if sac else "ppo"
    if algo != wanted:
        raise ValueError(f"checkpoint: of a {algo} run, the configuration trains {wanted}")
    policy = {k[len("policy.") :]: v for k, v in tensors.items() if k.startswith("policy.")}
    full = model.policy.state_dict()
    shared = aliases(full)  # saved once, under their first key
    expected = {k: v for k, v in full.items() if k not in shared}
    if set(policy) != set(expected) or any(policy[k].shape != expected[k].shape for k in expected):
        raise ValueError("checkpoint: its policy tensors do not match the configuration's network")
    missing, unexpected = model.policy.load_state_dict(policy, strict=False)
    assert set(missing) == shared and not unexpected  # the check above leaves nothing else
    optimizers = _optimizers(model)
    if set(optimizers) != {"adam", *(k for k in SAC_OPTIMIZERS if f"{k}_state_keys" in state)}:
        raise ValueError("checkpoint: its optimizers do not match the configuration's (a tuned or a fixed entropy)")
    for prefix, optimizer in optimizers.items():
        _load_optimizer(optimizer, prefix, tensors, state)
    if sac:
        buffer = model.replay_buffer
        assert buffer is not None
        arrays = _buffer_arrays(buffer)
        if {f"buffer.{k}" for k in arrays} != {k for k in tensors if k.startswith("buffer.")}:
            raise ValueError("checkpoint: its replay buffer's arrays are not the configuration's (HER or not)")
        for name, array in arrays.items():
            stored = tensors[f"buffer.{name}"].numpy()
            if len(stored) > len(array) or stored.shape[1:] != array.shape[1:] or stored.dtype != array.dtype:
                raise ValueError(f"checkpoint: the replay buffer's {name} do not fit the configuration's buffer")
            array[: len(stored)] = stored
        if hasattr(buffer, "_current_ep_start"):
            buffer._current_ep_start[:] = tensors["her._current_ep_start"].numpy()
        buffer.pos, buffer.full = int(state["buffer"]["pos"]), bool(state["buffer"]["full"])
        if model.log_ent_coef is not None:
            model.log_ent_coef.data.copy_(tensors["sac.log_ent_coef"])
    model.num_timesteps = int(state["step"])
    model._n_updates = int(state["n_updates"])
    env = model.get_env()
    assert isinstance(env, VecNormalize)
    _set_rms(env.ret_rms, state["ret_rms"])
    if state.get("obs_rms") is not None:
        _set_rms(env.obs_rms, state["obs_rms"])


#: Training draws its episodes from reset seeds below this (the benchmark's test episodes start there,
#: validation at 2 * 10**6, tuning at 4 * 10**6): restart seeds stay in [0, TRAIN_SEED_BAND - n_envs).
TRAIN_SEED_BAND = 10**6


def restart_seed(seed: int, step: int, n_envs: int) -> int:
    """The seed of a run's restart point at ``step``: drawn from ``SeedSequence((seed, step))`` into the
    training band, so that sub-env i's reset seed (the result + i) stays below TRAIN_SEED_BAND at any
    step (``seed + step`` reached the test band after 10**6 steps, the validation band after 2 * 10**6).
    The same for an uninterrupted and a resumed run, which is all a restart point needs."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(step, bool) or not isinstance(step, int | np.integer) or step < 0:
        raise ValueError(f"step must be a non-negative integer, got {step!r}")
    if not 0 < n_envs < TRAIN_SEED_BAND // 2:
        raise ValueError(f"n_envs must be in [1, {TRAIN_SEED_BAND // 2}), got {n_envs!r}")
    state = np.random.SeedSequence([int(seed), int(step)]).generate_state(1, np.uint64)[0]
    return int(state % np.uint64(TRAIN_SEED_BAND - n_envs))


def restart_point(model: PPO | SAC, seed: int) -> None:
    """Reseed every generator with ``restart_seed(seed, step)`` and reset the envs, as a resumed run
    starts."""
    model.set_random_seed(restart_seed(seed, int(model.num_timesteps), model.env.num_envs))  # type: ignore[union-attr]
    model._last_obs = model.env.reset()  # type: ignore[union-attr, assignment]
    model._last_episode_starts = np.ones((model.env.num_envs,), dtype=bool)  # type: ignore[union-attr]
    if model._vec_normalize_env is not None:  # what SAC stores in its buffer (SB3's _setup_learn does the same)
        model._last_original_obs = model._vec_normalize_env.get_original_obs()
    buffer = getattr(model, "replay_buffer", None)
    if buffer is not None and hasattr(buffer, "truncate_last_trajectory"):
        # HER's episodes end where the envs were reset: their hindsight goals come from their own episode
        # (its last transition then bootstraps, as a time limit's); SB3 warns that it truncates, as it should
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            buffer.truncate_last_trajectory()
    # RecurrentPPO's LSTM states need no reset: the episode starts above zero them at the next step, in the
    # uninterrupted run as in the resumed one (tests/test_recurrent.py compares the two bitwise)
