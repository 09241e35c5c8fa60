"""Policies as tensors plus a JSON description: saved and loaded without unpickling anything.

A saved policy is two files: ``NAME.safetensors`` (the ``state_dict``, in the safetensors format,
which holds tensors and nothing else) and ``NAME.json`` (what the policy is: its class, spaces,
network architecture and feature extractor, as plain JSON). ``load_policy_files`` rebuilds the
network from the description, with classes looked up in fixed tables (never imported by name from the
file), and loads the weights with a strict key and shape check. SB3's own ``.zip`` format stores
cloudpickled objects that run code when loaded; ``load_sb3_zip`` opens one only with
``trust_pickle=True``.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy

from ibvs_gym._io import write_atomic, write_text
from ibvs_gym.rl.description import (
    ACTIVATIONS,
    EXTRACTORS,
    FORMAT,
    MAX_ABS_WEIGHT,
    POLICY_CLASSES,
    check_description,
    describe,
    is_sac,
    parameter_count,
    unspace,
)


class InferenceOnly:
    """The ``optimizer`` of a loaded policy: it acts, it does not train. Building torch's Adam here
    would import torch._dynamo (3-4 s, once per process) for nothing; stepping this one fails loudly
    instead of leaving the weights unchanged."""

    def __init__(self, params: Any, **kwargs: Any) -> None:
        del params, kwargs

    def step(self, *args: Any, **kwargs: Any) -> None:
        raise RuntimeError("a loaded policy is for inference; build a PPO model (ibvs_gym.rl.train) to train")

    zero_grad = step

    def state_dict(self) -> dict[str, Any]:
        return self.step()  # type: ignore[func-returns-value]


def build(description: dict[str, Any]) -> BasePolicy:
    """A policy with fresh weights from a description (every key checked first; classes from the tables)."""
    d = check_description(description)
    arch, kwargs = d["net_arch"], d["features_extractor_kwargs"]
    cls = POLICY_CLASSES[d["class"]]
    # what one kind of policy takes that the others do not: SAC's critics, the others' orthogonal init and
    # a recurrent one's LSTM
    own: dict[str, Any] = (
        {"n_critics": int(d["n_critics"])}
        if is_sac(cls)
        else {
            "ortho_init": bool(d["ortho_init"]),
            **{k: int(d[k]) for k in ("lstm_hidden_size", "n_lstm_layers") if k in d},
        }
    )
    with torch.device("cpu"):
        return cls(
            unspace(d["observation_space"], "observation_space"),
            unspace(d["action_space"], "action_space"),
            lambda _: 0.0,
            net_arch=arch,
            activation_fn=ACTIVATIONS[d["activation_fn"]],
            log_std_init=float(d["log_std_init"]),
            normalize_images=bool(d["normalize_images"]),
            share_features_extractor=bool(d["share_features_extractor"]),
            features_extractor_class=EXTRACTORS[d["features_extractor"]],
            features_extractor_kwargs=dict(kwargs),
            optimizer_class=InferenceOnly,
            **own,
        )


def aliases(state: dict[str, torch.Tensor]) -> set[str]:
    """The keys of a state dict that name a tensor an earlier key already names: a shared feature
    extractor (SB3's CnnPolicy) lists its weights as features_extractor.*, pi_features_extractor.* and
    vf_features_extractor.*, one tensor under three keys."""
    seen: set[tuple[int, tuple[int, ...]]] = set()
    out = set()
    for k, v in state.items():
        key = (v.data_ptr(), tuple(v.shape))
        if key in seen:
            out.add(k)
        seen.add(key)
    return out


def save_policy(policy: BasePolicy, weights: Path, description: Path) -> None:
    """Write the weights (safetensors) and the description (JSON), each atomically. A tensor named by
    several keys is written once, under its first (the rebuilt policy shares it again)."""
    desc = describe(policy)
    full = policy.state_dict()
    shared = aliases(full)
    state = {k: v.detach().cpu().contiguous() for k, v in full.items() if k not in shared}
    write_atomic(Path(weights), lambda tmp: save_file(state, tmp, metadata={"format": FORMAT}))
    write_text(Path(description), json.dumps(desc, indent=1, allow_nan=False) + "\n")


def safetensors_header(path: Path) -> dict[str, tuple[str, tuple[int, ...]]]:
    """{name: (dtype, shape)} of a safetensors file, read from its header alone (no tensor is loaded).

    Raises:
        ValueError: the file is not a safetensors file.
    """
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            return {k: (str(f.get_slice(k).get_dtype()), tuple(f.get_slice(k).get_shape())) for k in f.keys()}
    except Exception as exc:  # safetensors raises its own error types for a malformed file
        raise ValueError(f"{path}: not a safetensors file ({exc})") from None


def check_finite(tensors: dict[str, torch.Tensor], where: object) -> None:
    """Refuse a non-finite or absurdly large (> MAX_ABS_WEIGHT) floating-point tensor, naming it."""
    for k, v in tensors.items():
        if v.is_floating_point() and v.numel():
            if not torch.isfinite(v).all():
                raise ValueError(f"{where}: tensor {k!r} holds NaN or infinite values")
            if float(v.abs().max()) > MAX_ABS_WEIGHT:
                raise ValueError(f"{where}: tensor {k!r} holds values beyond +-{MAX_ABS_WEIGHT:g}")


def load_policy_files(weights: Path, description: Path) -> BasePolicy:
    """The policy saved by ``save_policy``: the description checked, then its parameter count against the
    weights file's header (before anything is allocated: the file must hold every parameter), then the
    network built and the weights loaded strictly (names, shapes, dtypes, finite values).

    Raises:
        ValueError: naming the field or the tensor that does not fit.
    """
    try:
        desc = json.loads(Path(description).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{description}: not JSON ({exc})") from None
    check_description(desc)
    header = safetensors_header(Path(weights))
    stored = sum(math.prod(shape) for _, shape in header.values())
    wanted = parameter_count(desc)
    if stored != wanted:
        raise ValueError(
            f"{weights}: holds {stored:,} parameters where the network of {description} (its net_arch, "
            f"observation_space, action_space and features_extractor) has {wanted:,}"
        )
    return policy_from_tensors(desc, load_file(str(weights), device="cpu"), weights)


def policy_from_tensors(desc: dict[str, Any], state: dict[str, torch.Tensor], weights: object) -> BasePolicy:
    """The network of a checked description ``desc`` with the tensors ``state`` loaded strictly (names,
    shapes, dtypes, finite values), in inference mode; ``weights`` names their file in errors.

    Raises:
        ValueError: naming the tensor that does not fit.
    """
    policy = build(desc)
    full = policy.state_dict()
    shared = aliases(full)  # loaded through the key they alias
    expected = {k: v for k, v in full.items() if k not in shared}
    if set(state) != set(expected):
        raise ValueError(f"{weights}: tensors {sorted(set(state) ^ set(expected))} do not match the description")
    for k, v in state.items():
        if v.shape != expected[k].shape or v.dtype != expected[k].dtype:
            raise ValueError(
                f"{weights}: tensor {k!r} is {v.dtype} of shape {tuple(v.shape)}, expected {expected[k].dtype} of "
                f"shape {tuple(expected[k].shape)}"
            )
    check_finite(state, weights)
    missing, unexpected = policy.load_state_dict(state, strict=False)
    assert set(missing) == shared and not unexpected  # the checks above leave nothing else
    policy.set_training_mode(False)
    return policy


def load_sb3_zip(path: Path, policy_class: str = "ErrorGainPolicy", *, trust_pickle: bool = False) -> ActorCriticPolicy:
    """An SB3 policy ``.zip`` (``policy.save``) of ``policy_class`` (a key of POLICY_CLASSES): it
    unpickles code, so only with ``trust_pickle=True``.

    Raises:
        ValueError: without ``trust_pickle=True``; nothing is read from the file then.
    """
    if not trust_pickle:
        raise ValueError(
            f"{path}: an SB3 .zip holds pickled objects that can run code when loaded; pass trust_pickle=True "
            "only for a file you made or trust, or convert it once with agents/convert_policy.py"
        )
    if policy_class not in POLICY_CLASSES:
        raise ValueError(f"policy_class must be one of {sorted(POLICY_CLASSES)}, got {policy_class!r}")
    warnings.warn(f"{path}: unpickling an SB3 zip (trust_pickle=True)", stacklevel=2)
    cls = POLICY_CLASSES[policy_class]
    policy = cls.load(str(path), device="cpu")  # BasePolicy.load rebuilds the class it is called on
    if type(policy) is not cls:
        raise ValueError(f"{path}: expected a {cls.__name__}, got {type(policy).__name__}")
    return policy


__all__ = [
    "FORMAT",
    "POLICY_CLASSES",
    "InferenceOnly",
    "build",
    "check_description",
    "check_finite",
    "describe",
    "load_policy_files",
    "load_sb3_zip",
    "parameter_count",
    "policy_from_tensors",
    "save_policy",
]
