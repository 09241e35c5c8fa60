"""What a saved policy is, as plain JSON: its class, spaces, network and feature extractor
(``ibvs_gym.rl.policy_io`` saves and loads the tensors beside it).

``describe`` writes the description of an SB3 policy (actor-critic, recurrent or SAC), ``check_description``
checks every key and value of one against fixed tables and bounds before anything is built, and
``parameter_count`` computes the size of the network it describes from its sizes alone, so that a weights
file can be checked against it before a tensor is allocated. Classes are looked up in these tables, never
imported by name from a file.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.policies import ActorCriticCnnPolicy, ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor, NatureCNN
from stable_baselines3.sac.policies import SACPolicy
from torch import nn

from ibvs_gym.envs.impedance_task import OBS_DIM
from ibvs_gym.rl.config import MAX_FRAMES  # a description stacks at most what a config may
from ibvs_gym.rl.contact import CONTACT_FEATURES, ContactErrorExtractor
from ibvs_gym.rl.features import ErrorGainPolicy, FeatureErrorExtractor
from ibvs_gym.rl.goal import GoalErrorExtractor
from ibvs_gym.rl.pixels import CHANNELS, ImagePointsExtractor, PixelPointPolicy, pixel_parameter_count
from ibvs_gym.rl.recurrent import ErrorGainRecurrentPolicy
from ibvs_gym.rl.sac import ErrorGainSACPolicy
from ibvs_gym.rl.sets import CorrespondenceExtractor, SetGainPolicy, set_parameter_count, set_size

FORMAT = "ibvs-gym-policy/1"
POLICY_CLASSES: dict[str, type[BasePolicy]] = {
    "ErrorGainPolicy": ErrorGainPolicy,
    "ActorCriticPolicy": ActorCriticPolicy,
    "ActorCriticCnnPolicy": ActorCriticCnnPolicy,  # SB3's CnnPolicy, for ArmServoPixels-v0
    # sb3-contrib's RecurrentPPO policy: an LSTM before the actor's and one before the critic's MLP
    "RecurrentActorCriticPolicy": RecurrentActorCriticPolicy,
    # its error-gain form: the MLPs see the features beside the LSTM's output, a second head acts at e = 0
    "ErrorGainRecurrentPolicy": ErrorGainRecurrentPolicy,
    # SAC's (actor, twin critics and their targets), on vector observations
    "ErrorGainSACPolicy": ErrorGainSACPolicy,
    "SACPolicy": SACPolicy,
    # the permutation-invariant policy over KeypointServo-v0's correspondences (rl.sets)
    "SetGainPolicy": SetGainPolicy,
    "PixelPointPolicy": PixelPointPolicy,
}
#: The most critics a SAC description may have (SB3's default: 2).
MAX_CRITICS = 10
EXTRACTORS: dict[str, type] = {
    "FeatureErrorExtractor": FeatureErrorExtractor,
    "GoalErrorExtractor": GoalErrorExtractor,  # PointServoGoal-v0's Dict observations (SAC + HER)
    "CorrespondenceExtractor": CorrespondenceExtractor,  # KeypointServo-v0's correspondences (SetGainPolicy)
    "ImagePointsExtractor": ImagePointsExtractor,  # KeypointServoImages-v0's image pairs (PixelPointPolicy)
    "ContactErrorExtractor": ContactErrorExtractor,  # ImpedanceServo-v0's observation (an MLP over it)
    "FlattenExtractor": FlattenExtractor,
    "NatureCNN": NatureCNN,
}
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "Tanh": nn.Tanh,
    "ReLU": nn.ReLU,
    "ELU": nn.ELU,
    "LeakyReLU": nn.LeakyReLU,
    "GELU": nn.GELU,
    "SiLU": nn.SiLU,
}
#: Bounds of a description, checked before anything is built: a 200-byte edit of the JSON must not
#: make the loader allocate gigabytes (400 layers of 4096 units are 27 GB of parameters; an image space
#: of 4096^3 is 69 GB of bounds). The shipped networks: 2 layers of 256, 34 to 90 inputs, 84 x 112 images.
MAX_LAYERS = 16
MAX_WIDTH = 4096
MAX_VECTOR_DIM = 65_536
MAX_IMAGE_SIDE = 1024
MAX_IMAGE_CHANNELS = 4
MAX_PARAMETERS = 50_000_000  # 200 MB of float32
#: A pixel front end's bounds: the target's points, a convolution's channels.
MAX_POINTS = 64
MAX_CHANNELS = 512
#: Larger weights than any trained policy's: a forward pass through a few of them overflows float32.
MAX_ABS_WEIGHT = 1e6
#: The keyword arguments each feature extractor takes from a description, with their checks.
EXTRACTOR_KWARGS: dict[str, dict[str, str]] = {
    "FeatureErrorExtractor": {"error_scale": "positive", "frames": "frames"},
    "GoalErrorExtractor": {"error_scale": "positive"},
    "CorrespondenceExtractor": {"error_scale": "positive"},
    "ImagePointsExtractor": {
        "n_points": "points",
        "channels": "channels",
        "hidden": "width",
        "gain": "positive",
        "max_linear": "positive",
        "max_angular": "positive",
        "focal": "positive",
    },
    "ContactErrorExtractor": {"error_scale": "positive"},
    "FlattenExtractor": {},
    "NatureCNN": {"features_dim": "width"},
}
_KEYS = {
    "format",
    "class",
    "observation_space",
    "action_space",
    "net_arch",
    "activation_fn",
    "log_std_init",
    "ortho_init",
    "normalize_images",
    "share_features_extractor",
    "features_extractor",
    "features_extractor_kwargs",
}
#: A SAC policy's description: no orthogonal initialisation (SB3's SAC has none), its number of critics.
_SAC_KEYS = (_KEYS - {"ortho_init"}) | {"n_critics"}
#: A recurrent policy's: its LSTMs' size and layers (one LSTM for the actor, one for the critic).
_RECURRENT_KEYS = _KEYS | {"lstm_hidden_size", "n_lstm_layers"}
MAX_LSTM_LAYERS = 4


def is_sac(cls: type) -> bool:
    """Whether a policy class is SB3's SAC policy (or ours derived from it)."""
    return issubclass(cls, SACPolicy)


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


def _shape(d: dict[str, Any], what: str) -> tuple[int, ...]:
    shape = d["shape"]
    if not isinstance(shape, list) or not all(isinstance(k, int) and not isinstance(k, bool) for k in shape):
        raise ValueError(f"description[{what!r}]['shape'] must be a list of integers, got {shape!r:.80}")
    return tuple(shape)


def _image_shape(d: Any, what: str) -> tuple[int, ...] | None:
    """The shape of an image space description (bounded), or None for a vector space."""
    if not (isinstance(d, dict) and set(d) == {"shape", "dtype"} and d["dtype"] == "uint8"):
        return None
    shape = _shape(d, what)
    sides = sorted(shape)
    if len(shape) != 3 or sides[0] < 1 or sides[0] > MAX_IMAGE_CHANNELS or sides[2] > MAX_IMAGE_SIDE:
        raise ValueError(
            f"description[{what!r}]['shape']: an image space has 3 dimensions, 1 to {MAX_IMAGE_CHANNELS} channels "
            f"and sides up to {MAX_IMAGE_SIDE}, got {shape}"
        )
    return shape


def _vector_bounds(d: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    """The (low, high) of a checked vector space description (at most MAX_VECTOR_DIM numbers each)."""
    if not isinstance(d, dict) or set(d) != {"shape", "low", "high"}:
        raise ValueError(f"{what}: expected {{shape, low, high}} or {{shape, dtype: uint8}}, got {d!r:.80}")
    shape = _shape(d, what)
    if len(shape) != 1 or not 0 < shape[0] <= MAX_VECTOR_DIM:
        raise ValueError(f"description[{what!r}]['shape'] must be (n,) with 0 < n <= {MAX_VECTOR_DIM}, got {shape}")
    bounds = [d["low"], d["high"]]
    if not all(isinstance(b, list) and len(b) == shape[0] for b in bounds) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for b in bounds for v in b
    ):
        raise ValueError(f"description[{what!r}]: low and high must be {shape[0]} numbers each")
    low, high = np.asarray(d["low"], dtype=np.float64), np.asarray(d["high"], dtype=np.float64)
    if not (np.isfinite(low).all() and np.isfinite(high).all() and (low <= high).all()):
        raise ValueError(f"description[{what!r}]: the bounds must be finite and ordered")
    return low, high


#: The keys of a goal env's Dict observation space, the only Dict space a description holds.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


def _space(space: Any, what: str) -> dict[str, Any]:
    """A Box's description, or a goal env's Dict space as {"dict": {key: its Box's description}}."""
    if isinstance(space, spaces.Dict):
        if set(space.spaces) != set(GOAL_KEYS):
            raise ValueError(f"{what}: only a goal env's Dict space {GOAL_KEYS} is saved, got {list(space.spaces)}")
        return {"dict": {k: _box(space.spaces[k], f"{what}[{k!r}]") for k in GOAL_KEYS}}
    return _box(space, what)


def _is_dict(d: Any) -> bool:
    return isinstance(d, dict) and set(d) == {"dict"}


def _observation_box(d: dict[str, Any]) -> Any:
    """The flat observation's description inside a (Dict or Box) observation space's."""
    return d["dict"]["observation"] if _is_dict(d) else d


def unspace(d: Any, what: str) -> spaces.Space:
    if _is_dict(d):
        return spaces.Dict({k: _unbox(d["dict"][k], f"{what}[{k!r}]") for k in GOAL_KEYS})
    return _unbox(d, what)


def _unbox(d: Any, what: str) -> spaces.Box:
    shape = _image_shape(d, what)
    if shape is not None:
        return spaces.Box(0, 255, shape, np.uint8)
    low, high = _vector_bounds(d, what)
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def describe(policy: BasePolicy) -> dict[str, Any]:
    """The JSON description of an SB3 actor-critic or SAC policy (see the module docstring)."""
    p = policy._get_constructor_parameters()
    if p.get("use_sde"):
        raise ValueError("policy: gSDE policies are not supported by the tensor format")
    kwargs = dict(p.get("features_extractor_kwargs") or {})
    for k, v in kwargs.items():
        if isinstance(v, list | tuple) and all(isinstance(c, int) and not isinstance(c, bool) for c in v):
            kwargs[k] = [int(c) for c in v]  # a list of sizes (the pixel front end's channels)
        elif isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"features_extractor_kwargs[{k!r}]: only finite numbers (or lists of sizes) are saved, "
                             f"got {v!r}")  # fmt: skip
    d = {
        "format": FORMAT,
        "class": _name_of(POLICY_CLASSES, type(policy), "policy"),
        "observation_space": _space(p["observation_space"], "observation_space"),
        "action_space": _box(p["action_space"], "action_space"),
        "net_arch": p["net_arch"],
        "activation_fn": _name_of(ACTIVATIONS, p["activation_fn"], "activation_fn"),
        "log_std_init": float(p["log_std_init"]),
        "normalize_images": bool(p["normalize_images"]),
        "share_features_extractor": bool(getattr(policy, "share_features_extractor", True)),
        "features_extractor": _name_of(EXTRACTORS, p["features_extractor_class"], "features_extractor_class"),
        "features_extractor_kwargs": kwargs,
    }
    if is_sac(type(policy)):
        d["n_critics"] = int(p["n_critics"])
    else:
        d["ortho_init"] = bool(p["ortho_init"])
    if isinstance(policy, RecurrentActorCriticPolicy):
        # sb3-contrib's constructor parameters leave the LSTM out: read from the policy itself
        if policy.shared_lstm or not policy.enable_critic_lstm or policy.lstm_kwargs:
            raise ValueError("policy: only separate actor and critic LSTMs without lstm_kwargs are saved")
        d["lstm_hidden_size"] = int(policy.lstm_actor.hidden_size)
        d["n_lstm_layers"] = int(policy.lstm_actor.num_layers)
    return d


#: The extractors each error-gain class takes: its mean needs FeatureErrorExtractor's error blocks
#: (GoalErrorExtractor's too, for the feed-forward classes).
ERROR_GAIN_EXTRACTORS: dict[str, tuple[str, ...]] = {
    "ErrorGainPolicy": ("FeatureErrorExtractor", "GoalErrorExtractor"),
    "ErrorGainSACPolicy": ("FeatureErrorExtractor", "GoalErrorExtractor"),
    "ErrorGainRecurrentPolicy": ("FeatureErrorExtractor",),
}


def check_description(description: Any) -> dict[str, Any]:
    """The description, every key and value checked against the tables and bounds (nothing built).

    Raises:
        ValueError: naming the field that is unknown, missing, of the wrong type or out of bounds.
    """
    d = description
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ValueError(f"description: not an {FORMAT} description")
    cls = d.get("class")
    if not isinstance(cls, str) or cls not in POLICY_CLASSES:
        raise ValueError(f"description['class'] must be one of {sorted(POLICY_CLASSES)}, got {cls!r:.80}")
    sac = is_sac(POLICY_CLASSES[cls])
    recurrent = issubclass(POLICY_CLASSES[cls], RecurrentActorCriticPolicy)
    keys = _SAC_KEYS if sac else _RECURRENT_KEYS if recurrent else _KEYS
    unknown, missing = set(d) - keys, keys - set(d)
    if unknown or missing:
        raise ValueError(f"description: unknown keys {sorted(unknown)}, missing keys {sorted(missing)}")
    for key, table in (("activation_fn", ACTIVATIONS), ("features_extractor", EXTRACTORS)):
        if not isinstance(d[key], str) or d[key] not in table:
            raise ValueError(f"description[{key!r}] must be one of {sorted(table)}, got {d[key]!r:.80}")
    arch = d["net_arch"]
    sides = [arch] if isinstance(arch, list) else list(arch.values()) if isinstance(arch, dict) else []
    sizes = [k for side in sides if isinstance(side, list) for k in side]
    if (
        not sides
        or (isinstance(arch, dict) and not set(arch) <= ({"pi", "qf"} if sac else {"pi", "vf"}))
        or not all(isinstance(side, list) and len(side) <= MAX_LAYERS for side in sides)
        or not all(isinstance(k, int) and not isinstance(k, bool) and 0 < k <= MAX_WIDTH for k in sizes)
    ):
        raise ValueError(
            f"description['net_arch'] must be a list (or a pi/{'qf' if sac else 'vf'} dict of lists) of at most "
            f"{MAX_LAYERS} layer sizes in [1, {MAX_WIDTH}], got {arch!r:.80}"
        )
    for key in ("normalize_images", "share_features_extractor") + (() if sac else ("ortho_init",)):
        if not isinstance(d[key], bool):
            raise ValueError(f"description[{key!r}] must be true or false, got {d[key]!r:.80}")
    if sac:
        k = d["n_critics"]
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_CRITICS:
            raise ValueError(f"description['n_critics'] must be an integer in [1, {MAX_CRITICS}], got {k!r:.80}")
        if d["features_extractor"] == "NatureCNN":
            raise ValueError("description['features_extractor']: a SAC policy is saved on vector observations only")
    if recurrent:
        size, layers = d["lstm_hidden_size"], d["n_lstm_layers"]
        if isinstance(size, bool) or not isinstance(size, int) or not 0 < size <= MAX_WIDTH:
            raise ValueError(
                f"description['lstm_hidden_size'] must be an integer in [1, {MAX_WIDTH}], got {size!r:.80}"
            )
        if isinstance(layers, bool) or not isinstance(layers, int) or not 0 < layers <= MAX_LSTM_LAYERS:
            raise ValueError(
                f"description['n_lstm_layers'] must be an integer in [1, {MAX_LSTM_LAYERS}], got {layers!r:.80}"
            )
    log_std = d["log_std_init"]
    if isinstance(log_std, bool) or not isinstance(log_std, int | float) or not -20.0 <= log_std <= 5.0:
        raise ValueError(f"description['log_std_init'] must be a number in [-20, 5], got {log_std!r:.80}")
    kwargs = d["features_extractor_kwargs"]
    allowed = EXTRACTOR_KWARGS[d["features_extractor"]]
    if not isinstance(kwargs, dict) or not set(kwargs) <= set(allowed):
        raise ValueError(
            f"description['features_extractor_kwargs'] of {d['features_extractor']} may hold {sorted(allowed)}, "
            f"got {kwargs!r:.80}"
        )
    for k, v in kwargs.items():
        number = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        if allowed[k] == "positive" and not (number and v > 0):
            raise ValueError(f"description['features_extractor_kwargs'][{k!r}] must be a finite number > 0, got {v!r}")
        if allowed[k] == "width" and not (isinstance(v, int) and not isinstance(v, bool) and 0 < v <= MAX_WIDTH):
            raise ValueError(
                f"description['features_extractor_kwargs'][{k!r}] must be an integer in [1, {MAX_WIDTH}], got {v!r}"
            )
        if allowed[k] == "points" and not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_POINTS):
            raise ValueError(
                f"description['features_extractor_kwargs'][{k!r}] must be an integer in [1, {MAX_POINTS}], got {v!r}"
            )
        if allowed[k] == "channels" and not (
            isinstance(v, list)
            and 0 < len(v) <= MAX_LAYERS
            and all(isinstance(c, int) and not isinstance(c, bool) and 0 < c <= MAX_CHANNELS for c in v)
        ):
            raise ValueError(
                f"description['features_extractor_kwargs'][{k!r}] must be a list of at most {MAX_LAYERS} channel "
                f"counts in [1, {MAX_CHANNELS}], got {v!r:.80}"
            )
        if allowed[k] == "frames":
            dim = d["observation_space"].get("shape", [0])[0] if isinstance(d["observation_space"], dict) else 0
            if not (isinstance(v, int) and not isinstance(v, bool) and 0 < v <= MAX_FRAMES and dim % v == 0):
                raise ValueError(
                    f"description['features_extractor_kwargs'][{k!r}] must be an integer in [1, {MAX_FRAMES}] that "
                    f"divides the observation's size, got {v!r}"
                )
    obs = d["observation_space"]
    if _is_dict(obs) != (d["features_extractor"] == "GoalErrorExtractor"):
        raise ValueError("description['features_extractor']: GoalErrorExtractor takes a goal env's Dict space, alone")
    if _is_dict(obs):
        if not isinstance(obs["dict"], dict) or set(obs["dict"]) != set(GOAL_KEYS):
            raise ValueError(f"description['observation_space']['dict'] must hold {GOAL_KEYS}")
        for k in GOAL_KEYS:
            _vector_bounds(obs["dict"][k], f"observation_space {k}")
        image = None
    else:
        image = _image_shape(obs, "observation_space")
        if (image is not None) != (d["features_extractor"] in ("NatureCNN", "ImagePointsExtractor")):
            raise ValueError(
                "description['features_extractor']: NatureCNN and ImagePointsExtractor take an image space, the others "
                "a vector"
            )
        if image is None:
            _vector_bounds(obs, "observation_space")
    _vector_bounds(d["action_space"], "action_space")
    if (cls == "SetGainPolicy") != (d["features_extractor"] == "CorrespondenceExtractor"):
        raise ValueError("description['features_extractor']: SetGainPolicy takes CorrespondenceExtractor, alone")
    if (cls == "PixelPointPolicy") != (d["features_extractor"] == "ImagePointsExtractor"):
        raise ValueError("description['features_extractor']: PixelPointPolicy takes ImagePointsExtractor, alone")
    takes = ERROR_GAIN_EXTRACTORS.get(cls)  # refused by name before anything is built, the three classes alike
    if takes is not None and d["features_extractor"] not in takes:
        raise ValueError(f"description['features_extractor']: {cls} takes {' or '.join(takes)}")
    if cls == "PixelPointPolicy":
        if not isinstance(arch, list) or not arch or not d["share_features_extractor"]:
            raise ValueError(
                "description: PixelPointPolicy takes a non-empty list of layer sizes (net_arch) and a shared extractor"
            )
        shape = _shape(obs, "observation_space")
        if len(shape) != 3 or shape[0] != 2:
            raise ValueError(f"description['observation_space']: PixelPointPolicy reads a (2, H, W) pair, got {shape}")
        layers = len(kwargs.get("channels", CHANNELS))
        if min(shape[1:]) < 2 ** (layers + 1):  # the pooling and each stride-2 convolution halve it
            raise ValueError(
                f"description['observation_space']: {shape} is too small for the front end's pooling and {layers} "
                f"convolutions (sides >= {2 ** (layers + 1)})"
            )
    if cls == "SetGainPolicy":
        if not isinstance(arch, list) or not arch:
            raise ValueError("description['net_arch']: SetGainPolicy takes a non-empty list of layer sizes")
        set_size(int(np.prod(_shape(obs, "observation_space"))), "description['observation_space']")
    count = parameter_count(d)
    if count > MAX_PARAMETERS:
        raise ValueError(f"description: the network has {count:,} parameters, more than {MAX_PARAMETERS:,}")
    return d


def parameter_count(d: dict[str, Any]) -> int:
    """The number of parameters (state-dict entries, a shared tensor counted once) of the network a checked
    description builds, from its sizes alone: SB3's MlpExtractor (a policy and a value MLP), the action
    and value heads, log_std, and the feature extractor (NatureCNN's three convolutions and linear layer).
    Computed, not built, so that the weights file can be checked against it before anything is allocated;
    ``tests/test_policy_io.py`` checks it equals the built network's count."""
    arch = d["net_arch"]
    pi, vf = (arch, arch) if isinstance(arch, list) else (arch.get("pi", []), arch.get("vf", []))
    obs = _observation_box(d["observation_space"])["shape"]
    if d["class"] == "SetGainPolicy":
        return set_parameter_count(set_size(math.prod(obs)), arch)
    if d["class"] == "PixelPointPolicy":
        return pixel_parameter_count(tuple(obs), d["features_extractor_kwargs"], arch)
    act = math.prod(d["action_space"]["shape"])
    kwargs = d["features_extractor_kwargs"]
    extractor = 0
    if d["features_extractor"] == "NatureCNN":
        c, h, w = obs  # channel-first, as SB3's CNN policies see images
        for k, stride in ((8, 4), (4, 2), (3, 1)):
            h, w = (h - k) // stride + 1, (w - k) // stride + 1
        if h < 1 or w < 1:
            raise ValueError(f"description['observation_space']: {obs} is too small for NatureCNN's convolutions")
        features = int(kwargs.get("features_dim", 512))
        extractor = (c * 64 + 1) * 32 + (32 * 16 + 1) * 64 + (64 * 9 + 1) * 64 + (64 * h * w + 1) * features
        extractor *= 1 if d["share_features_extractor"] else 2
    elif d["features_extractor"] in ("FeatureErrorExtractor", "GoalErrorExtractor"):
        frames = int(kwargs.get("frames", 1))
        features = frames * (11 * ((obs[0] // frames - 6) // 7) + 6)
    elif d["features_extractor"] == "ContactErrorExtractor":
        if tuple(obs) != (OBS_DIM,):
            raise ValueError(f"description['observation_space']: ContactErrorExtractor reads Box({OBS_DIM}), got {obs}")
        features = CONTACT_FEATURES
    else:
        features = math.prod(obs)

    def mlp(sizes: list[int]) -> tuple[int, int]:
        total, last = 0, features
        for k in sizes:
            total, last = total + (last + 1) * k, k
        return total, last

    if is_sac(POLICY_CLASSES[d["class"]]):
        # SB3's SAC: the actor (its MLP, mu and the state-dependent log_std), n_critics Q-networks on the
        # features and the action, and as many target copies (FeatureErrorExtractor and Flatten: no weights)
        pi, qf = (arch, arch) if isinstance(arch, list) else (arch.get("pi", []), arch.get("qf", []))
        n_pi, last_pi = mlp(pi)
        total, last = 0, features + act
        for k in qf:
            total, last = total + (last + 1) * k, k
        return n_pi + 2 * (last_pi + 1) * act + 2 * d["n_critics"] * (total + last + 1)
    lstms = 0
    if "lstm_hidden_size" in d:  # the actor's and the critic's LSTM (torch's: 4 gates, two biases), then the MLPs
        h = d["lstm_hidden_size"]
        for layer in range(d["n_lstm_layers"]):
            lstms += 2 * 4 * h * ((features if layer == 0 else h) + h + 2)
        # the MLPs after the LSTMs: on their output, or (the error-gain form) on the features beside it
        features = h + (features if d["class"] == "ErrorGainRecurrentPolicy" else 0)
    n_pi, last_pi = mlp(pi)
    n_vf, last_vf = mlp(vf)
    heads = (last_pi + 1) * act + act + (last_vf + 1)  # action_net, log_std, value_net
    if d["class"] == "ErrorGainRecurrentPolicy":
        heads += (last_pi + 1) * act  # memory_net, the action at e = 0
    return extractor + lstms + n_pi + n_vf + heads
