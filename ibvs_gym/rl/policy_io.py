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

import numpy as np
import torch
from gymnasium import spaces
from safetensors.torch import load_file, save_file
from stable_baselines3.common.policies import ActorCriticCnnPolicy, ActorCriticPolicy
from stable_baselines3.common.torch_layers import FlattenExtractor, NatureCNN
from torch import nn

from ibvs_gym._io import write_atomic, write_text
from ibvs_gym.rl.features import ErrorGainPolicy, FeatureErrorExtractor

FORMAT = "ibvs-gym-policy/1"
POLICY_CLASSES: dict[str, type[ActorCriticPolicy]] = {
    "ErrorGainPolicy": ErrorGainPolicy,
    "ActorCriticPolicy": ActorCriticPolicy,
    "ActorCriticCnnPolicy": ActorCriticCnnPolicy,  # SB3's CnnPolicy, for ArmServoPixels-v0
}
EXTRACTORS: dict[str, type] = {"FeatureErrorExtractor": FeatureErrorExtractor, "FlattenExtractor": FlattenExtractor,
                               "NatureCNN": NatureCNN}  # fmt: skip
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "Tanh": nn.Tanh, "ReLU": nn.ReLU, "ELU": nn.ELU, "LeakyReLU": nn.LeakyReLU, "GELU": nn.GELU, "SiLU": nn.SiLU,
}  # fmt: skip
_KEYS = {
    "format", "class", "observation_space", "action_space", "net_arch", "activation_fn", "log_std_init",
    "ortho_init", "normalize_images", "share_features_extractor", "features_extractor",
    "features_extractor_kwargs",
}  # fmt: skip


def _name_of(table: dict[str, Any], cls: type, what: str) -> str:
    for name, value in table.items():
        if cls is value:
            return name
    raise ValueError(f"{what}: {cls.__name__} cannot be saved (known: {sorted(table)})")


def _box(space: Any, what: str) -> dict[str, Any]:
    if not isinstance(space, spaces.Box) or space.dtype not in (np.float32, np.uint8):
        raise ValueError(f"{what}: only float32 and uint8 (image) Box spaces are saved, got {space}")
    if space.dtype == np.uint8:  # an image: the bounds are 0 and 255 everywhere
        if not ((space.low == 0).all() and (space.high == 255).all()):
            raise ValueError(f"{what}: a uint8 space is saved as an image, Box(0, 255), got {space}")
        return {"shape": list(space.shape), "dtype": "uint8"}
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise ValueError(f"{what}: the bounds must be finite to be saved")
    return {"shape": list(space.shape), "low": low.reshape(-1).tolist(), "high": high.reshape(-1).tolist()}


def _unbox(d: Any, what: str) -> spaces.Box:
    if isinstance(d, dict) and set(d) == {"shape", "dtype"} and d["dtype"] == "uint8":
        shape = tuple(int(k) for k in d["shape"])
        if len(shape) != 3 or not all(0 < k <= 4096 for k in shape):
            raise ValueError(f"{what}: an image space has 3 dimensions, got {shape}")
        return spaces.Box(0, 255, shape, np.uint8)
    if not isinstance(d, dict) or set(d) != {"shape", "low", "high"}:
        raise ValueError(f"{what}: expected {{shape, low, high}} or {{shape, dtype: uint8}}, got {d!r:.80}")
    shape = tuple(int(k) for k in d["shape"])
    low = np.asarray(d["low"], dtype=np.float64)
    high = np.asarray(d["high"], dtype=np.float64)
    if low.size != math.prod(shape) or high.size != low.size or not (np.isfinite(low).all() and (low <= high).all()):
        raise ValueError(f"{what}: bounds do not match the shape {shape} or are not ordered")
    return spaces.Box(low.reshape(shape).astype(np.float32), high.reshape(shape).astype(np.float32), dtype=np.float32)


def describe(policy: ActorCriticPolicy) -> dict[str, Any]:
    """The JSON description of an SB3 actor-critic policy (see the module docstring)."""
    p = policy._get_constructor_parameters()
    if p.get("use_sde"):
        raise ValueError("policy: gSDE policies are not supported by the tensor format")
    kwargs = dict(p.get("features_extractor_kwargs") or {})
    for k, v in kwargs.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"features_extractor_kwargs[{k!r}]: only finite numbers are saved, got {v!r}")
    return {
        "format": FORMAT,
        "class": _name_of(POLICY_CLASSES, type(policy), "policy"),
        "observation_space": _box(p["observation_space"], "observation_space"),
        "action_space": _box(p["action_space"], "action_space"),
        "net_arch": p["net_arch"],
        "activation_fn": _name_of(ACTIVATIONS, p["activation_fn"], "activation_fn"),
        "log_std_init": float(p["log_std_init"]),
        "ortho_init": bool(p["ortho_init"]),
        "normalize_images": bool(p["normalize_images"]),
        "share_features_extractor": bool(getattr(policy, "share_features_extractor", True)),
        "features_extractor": _name_of(EXTRACTORS, p["features_extractor_class"], "features_extractor_class"),
        "features_extractor_kwargs": kwargs,
    }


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


def build(description: dict[str, Any]) -> ActorCriticPolicy:
    """A policy with fresh weights from a description (every key checked; classes from the tables)."""
    d = description
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ValueError(f"description: not an {FORMAT} description")
    unknown, missing = set(d) - _KEYS, _KEYS - set(d)
    if unknown or missing:
        raise ValueError(f"description: unknown keys {sorted(unknown)}, missing keys {sorted(missing)}")
    for key, table in (("class", POLICY_CLASSES), ("activation_fn", ACTIVATIONS), ("features_extractor", EXTRACTORS)):
        if d[key] not in table:
            raise ValueError(f"description[{key!r}] must be one of {sorted(table)}, got {d[key]!r:.80}")
    arch = d["net_arch"]
    layers = (
        arch
        if isinstance(arch, list)
        else [*arch.get("pi", []), *arch.get("vf", [])]
        if isinstance(arch, dict)
        else None
    )
    if layers is None or not all(isinstance(k, int) and not isinstance(k, bool) and 0 < k <= 4096 for k in layers):
        raise ValueError(f"description['net_arch'] must be a list (or pi/vf dict) of layer sizes, got {arch!r:.80}")
    kwargs = d["features_extractor_kwargs"]
    if not isinstance(kwargs, dict) or not all(isinstance(v, int | float) for v in kwargs.values()):
        raise ValueError("description['features_extractor_kwargs'] must map names to numbers")
    cls = POLICY_CLASSES[d["class"]]
    with torch.device("cpu"):
        policy = cls(
            _unbox(d["observation_space"], "observation_space"), _unbox(d["action_space"], "action_space"),
            lambda _: 0.0, net_arch=arch, activation_fn=ACTIVATIONS[d["activation_fn"]],
            log_std_init=float(d["log_std_init"]), ortho_init=bool(d["ortho_init"]),
            normalize_images=bool(d["normalize_images"]), share_features_extractor=bool(d["share_features_extractor"]),
            features_extractor_class=EXTRACTORS[d["features_extractor"]], features_extractor_kwargs=dict(kwargs),
            optimizer_class=InferenceOnly,
        )  # fmt: skip
    return policy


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


def save_policy(policy: ActorCriticPolicy, weights: Path, description: Path) -> None:
    """Write the weights (safetensors) and the description (JSON), each atomically. A tensor named by
    several keys is written once, under its first (the rebuilt policy shares it again)."""
    desc = describe(policy)
    full = policy.state_dict()
    shared = aliases(full)
    state = {k: v.detach().cpu().contiguous() for k, v in full.items() if k not in shared}
    write_atomic(Path(weights), lambda tmp: save_file(state, tmp, metadata={"format": FORMAT}))
    write_text(Path(description), json.dumps(desc, indent=1, allow_nan=False) + "\n")


def load_policy_files(weights: Path, description: Path) -> ActorCriticPolicy:
    """The policy saved by ``save_policy``: rebuilt from the description, weights loaded strictly."""
    try:
        desc = json.loads(Path(description).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{description}: not JSON ({exc})") from None
    policy = build(desc)
    try:
        state = load_file(str(weights), device="cpu")
    except Exception as exc:  # safetensors raises its own error types for a malformed file
        raise ValueError(f"{weights}: not a safetensors file ({exc})") from None
    full = policy.state_dict()
    shared = aliases(full)  # loaded through the key they alias
    expected = {k: v for k, v in full.items() if k not in shared}
    if set(state) != set(expected):
        raise ValueError(f"{weights}: tensors {sorted(set(state) ^ set(expected))} do not match the description")
    for k, v in state.items():
        if v.shape != expected[k].shape or v.dtype != expected[k].dtype:
            raise ValueError(f"{weights}: tensor {k!r} has shape {tuple(v.shape)}, expected {tuple(expected[k].shape)}")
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
