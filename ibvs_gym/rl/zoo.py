"""rl-zoo3 hyperparameters generated from the project's own training config, and the zoo's model read back.

rl-zoo3 reads its hyperparameters from a YAML file, whose ``policy_kwargs`` is a string evaluated
where no project class is in scope, or from a Python module's ``hyperparams`` dict, whose
``policy_kwargs`` may hold classes. PPO on PointServo needs ``ErrorGainPolicy`` and its feature
extractor (``ibvs_gym.rl.features``: a plain MLP stays below 1 % success at 1 M steps), so this module
is the zoo's config::

    .venv/bin/python -m rl_zoo3.train --algo ppo --env ibvs_gym/PointServo-v0 --gym-packages ibvs_gym \\
        -conf ibvs_gym.rl.zoo --seed 0

Its ``hyperparams`` are made from ``configs/ppo.yaml`` when first read (``zoo_hyperparams``), with the
same policy constructor arguments as ``ibvs_gym.rl.models.build_model``, so the two cannot drift. What
differs is the env: the zoo steps a DummyVecEnv of ``n_envs`` single envs (each in a Monitor), the
project the natively batched one (the same episodes; a DummyVecEnv step of 512 envs costs about 23 ms,
about 45 s a million steps). The zoo saves an SB3 ``.zip``; ``load_zoo_policy`` reads only its weights
(``policy.pth``, ``torch.load(weights_only=True)``) into a policy built from the config, unpickling
nothing.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
import yaml
from stable_baselines3.common.policies import ActorCriticPolicy

from ibvs_gym._io import shipped_path
from ibvs_gym.rl.config import TrainConfig, load_config
from ibvs_gym.rl.models import policy_class, policy_kwargs
from ibvs_gym.rl.policy_io import InferenceOnly, check_finite

#: The config the zoo module serves (the wheel's copy, or the checkout's configs/ppo.yaml).
CONFIG = shipped_path("configs", "ppo.yaml")


def zoo_hyperparams(cfg: TrainConfig) -> dict[str, Any]:
    """One env id's entry of rl-zoo3's hyperparameter dict for PPO, equal to ``cfg``.

    Raises:
        ValueError: for what the zoo's single-env DummyVecEnv cannot express (a tier mixture, residual PPO,
            imitation, SAC).
    """
    if cfg.tiers:
        raise ValueError("cfg.tiers: rl-zoo3 builds one env id's envs, not a mixture of tiers")
    if cfg.residual:
        raise ValueError("cfg.residual: residual PPO wraps the vector env (ibvs_gym.rl.train), not in rl-zoo3")
    if cfg.imitation is not None:
        raise ValueError("cfg.imitation: DAgger steps the training env itself (ibvs_gym.rl.train), not in rl-zoo3")
    if cfg.algo != "ppo":
        raise ValueError(f"cfg: this converts PPO configs, not {cfg.algo}; train it with agents/train_ppo.py")
    p = cfg.ppo
    out: dict[str, Any] = {
        "n_envs": p.n_envs,
        "n_timesteps": float(cfg.total_timesteps),
        "policy": _dotted(policy_class(cfg)),
        "policy_kwargs": policy_kwargs(cfg),
        "n_steps": p.n_steps,
        "batch_size": p.batch_size,
        "n_epochs": p.n_epochs,
        # the zoo's "lin_X" is X * progress_remaining, as ibvs_gym.rl.models.learning_rate
        "learning_rate": f"lin_{p.learning_rate!r}" if p.learning_rate_schedule == "linear" else p.learning_rate,
        "gamma": p.gamma,
        "gae_lambda": p.gae_lambda,
        "clip_range": p.clip_range,
        "ent_coef": p.ent_coef,
        "vf_coef": p.vf_coef,
        "max_grad_norm": p.max_grad_norm,
        # the zoo adds gamma; VecNormalize's clip_reward default is ibvs_gym.rl.train's 10.0
        "normalize": {"norm_obs": False, "norm_reward": True} if p.normalize_reward else False,
    }
    if p.frames > 1:  # the zoo's VecFrameStack (after its VecNormalize of the reward alone: the same inputs)
        out["frame_stack"] = p.frames
    if cfg.env_kwargs:
        out["env_kwargs"] = dict(cfg.env_kwargs)
    return out


def _dotted(cls: type | str) -> str:
    # the zoo imports a policy named with a dot (rl_zoo3.utils.get_class_by_name); a class it rejects
    return cls if isinstance(cls, str) else f"{cls.__module__}.{cls.__qualname__}"


def hyperparams_from(path: str | Path) -> dict[str, dict[str, Any]]:
    """rl-zoo3's ``hyperparams`` for every env id of a project config file."""
    doc = yaml.safe_load(Path(path).read_text()) or {}
    return {env_id: zoo_hyperparams(load_config(path, env_id)) for env_id in doc}


def __getattr__(name: str) -> Any:
    # built when rl-zoo3 reads it, so importing this module needs no config file
    if name == "hyperparams":
        if not CONFIG.is_file():
            raise FileNotFoundError(f"{CONFIG}: the zoo config is made from the project's configs/ppo.yaml")
        return hyperparams_from(CONFIG)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load_zoo_policy(path: str | Path, cfg: TrainConfig) -> ActorCriticPolicy:
    """The policy of an rl-zoo3 (SB3 ``model.save``) zip trained with ``zoo_hyperparams(cfg)``: the network
    built from ``cfg``, the weights read from ``policy.pth`` as tensors only and loaded strictly.

    ``policy.pth``'s declared size is checked against the network's tensors before it is inflated: a
    small zip can declare gigabytes (a 306 KB one inflated to 299 MiB before ``weights_only`` refused it).

    Raises:
        ValueError: if the file is not an SB3 zip, its policy.pth is larger than the config's network
            can account for, or its tensors do not match the network (names, shapes, finite values).
    """
    env = gym.make(cfg.env_id, **cfg.env_kwargs)
    cls = policy_class(cfg)
    if isinstance(cls, str):
        cls = ActorCriticPolicy  # SB3's "MlpPolicy" alias
    with torch.device("cpu"):
        policy = cls(
            env.observation_space, env.action_space, lambda _: 0.0, **policy_kwargs(cfg), optimizer_class=InferenceOnly
        )
    env.close()
    expected = policy.state_dict()
    # torch.save's zip: the tensors' bytes plus a pickle of their names and a few records per tensor
    budget = 2 * sum(v.numel() * v.element_size() for v in expected.values()) + (1 << 20)
    try:
        with zipfile.ZipFile(path) as z:
            size = z.getinfo("policy.pth").file_size
            if size > budget:
                raise ValueError(
                    f"path: {path}'s policy.pth declares {size:,} bytes, more than the {budget:,} the config's "
                    "network can account for; not read"
                )
            raw = z.read("policy.pth")
    except (zipfile.BadZipFile, KeyError) as exc:
        raise ValueError(f"path: {path} is not an SB3 model zip with a policy.pth ({exc})") from None
    state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    if (
        not isinstance(state, dict)
        or set(state) != set(expected)
        or any(not isinstance(state[k], torch.Tensor) or state[k].shape != expected[k].shape for k in state)
    ):
        raise ValueError(f"path: the tensors of {path} do not match the network of the config")
    check_finite(state, path)
    policy.load_state_dict(state, strict=True)
    policy.set_training_mode(False)
    return policy
