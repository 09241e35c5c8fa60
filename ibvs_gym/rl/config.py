"""Training configurations: YAML keyed by env id, loaded with ``yaml.safe_load`` into dataclasses that
reject unknown keys (rl-zoo3's layout, CleanRL's explicitness). Floats are written like ``5.0e-4``."""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

#: The policies' forms: the error-gain mean, SB3's free mean, the set policy over correspondences (rl.sets), the
#: pixel policy's learned front end under IBVS (rl.pixels), an MLP on ImpedanceServo's re-expressed observation
#: (rl.contact).
POLICIES = ("error_gain", "mlp", "set", "pixels", "contact")
#: The contact task: it trains the "contact" policy, and only it, with PPO, its own tiers and its own law under a
#: residual (``rl.residual.CONTACT_BASE``).
CONTACT_ENV = "ibvs_gym/ImpedanceServo-v0"
#: The env whose observation is a set of correspondences: it trains the "set" policy, and only it.
SET_ENV = "ibvs_gym/KeypointServo-v0"
#: The env whose observation is an image pair: it trains the "pixels" policy, and only it.
PIXEL_ENV = "ibvs_gym/KeypointServoImages-v0"
#: The most frames a policy may stack (a description's bound too: ``ibvs_gym.rl.policy_io``).
MAX_FRAMES = 64


def _check_positive_ints(obj: object, names: tuple[str, ...], prefix: str = "") -> None:
    """Each of ``obj``'s fields ``names`` an integer >= 1 (not a bool), or a ValueError naming it."""
    for name in names:
        v = getattr(obj, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{prefix}{name} must be an integer >= 1, got {v!r}")


def _check_gain(g: object, name: str) -> None:
    """A law's gain in a config: a number in (0, 1000) or None (the registry's), or a ValueError naming it."""
    if g is not None and not (isinstance(g, int | float) and not isinstance(g, bool) and 0 < g < 1e3):
        raise ValueError(f"{name} must be a number in (0, 1000) or null, got {g!r}")


def _check_shared(obj: Any, prefix: str, positive: tuple[str, ...], fractions: tuple[str, ...]) -> None:
    """The checks the ppo and sac sections share: ``positive`` fields finite and > 0, ``fractions`` in (0, 1],
    the frames, the policy's form and the learning-rate schedule; a ValueError naming the field."""
    for name in positive:
        v = getattr(obj, name)
        if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{prefix}{name} must be a finite number > 0, got {v!r}")
    for name in fractions:
        v = getattr(obj, name)
        if isinstance(v, bool) or not (isinstance(v, int | float) and 0 < v <= 1):
            raise ValueError(f"{prefix}{name} must be in (0, 1], got {v!r}")
    frames = obj.frames
    if isinstance(frames, bool) or not isinstance(frames, int) or not 1 <= frames <= MAX_FRAMES:
        raise ValueError(f"{prefix}frames must be an integer in [1, {MAX_FRAMES}], got {frames!r}")
    if obj.policy not in POLICIES:
        raise ValueError(f"{prefix}policy must be one of {POLICIES}, got {obj.policy!r}")
    schedule = obj.learning_rate_schedule
    if schedule not in ("constant", "linear"):
        raise ValueError(f"{prefix}learning_rate_schedule must be 'constant' or 'linear', got {schedule!r}")


@dataclass(frozen=True)
class PPOHyperparams:
    """stable-baselines3 PPO's hyperparameters, and the policy network's."""

    n_envs: int = 512
    n_steps: int = 32
    batch_size: int = 4096
    n_epochs: int = 10
    learning_rate: float = 5.0e-4
    #: "constant", or "linear": decays to 0 at total_timesteps (SB3's progress_remaining)
    learning_rate_schedule: str = "linear"
    gamma: float = 0.98
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (256, 256)
    log_std_init: float = -1.0
    #: the feature error s - s* enters the network as sign(e) log(1 + |e| * error_scale) (see features.py)
    error_scale: float = 800.0
    normalize_reward: bool = True
    #: "error_gain": mean action f(obs) - f(obs at e = 0) (ErrorGainPolicy, no steady-state offset);
    #: "mlp": SB3's free mean; "set": KeypointServo-v0's, a learned gain on each correspondence's error
    #: (SetGainPolicy, ``ibvs_gym.rl.sets``); "pixels": KeypointServoImages-v0's, IBVS on the points a CNN finds
    #: in the two images (PixelPointPolicy, ``ibvs_gym.rl.pixels``)
    policy: str = "error_gain"
    #: the policy sees the last ``frames`` observations, oldest first (SB3's VecFrameStack; zeros before
    #: the episode's first): memory for a moving target, a delayed plant or a hidden point
    frames: int = 1
    #: > 0: memory over the whole episode, an LSTM of this many units before the actor's and the critic's
    #: MLPs (sb3-contrib's RecurrentPPO, ``ibvs_gym.rl.recurrent``); 0: none
    lstm_hidden_size: int = 0
    n_lstm_layers: int = 1

    def __post_init__(self) -> None:
        _check_positive_ints(self, ("n_envs", "n_steps", "batch_size", "n_epochs", "n_lstm_layers"), "ppo.")
        h = self.lstm_hidden_size
        if isinstance(h, bool) or not isinstance(h, int) or not 0 <= h <= 4096:
            raise ValueError(f"ppo.lstm_hidden_size must be an integer in [0, 4096] (0: no LSTM), got {h!r}")
        if self.n_lstm_layers > 4:
            raise ValueError(f"ppo.n_lstm_layers must be at most 4, got {self.n_lstm_layers!r}")
        if h and self.frames != 1:
            raise ValueError("ppo.frames must be 1 with an LSTM (ppo.lstm_hidden_size > 0): the LSTM holds the memory")
        if h and self.policy not in ("mlp", "error_gain"):
            raise ValueError(
                f"ppo.policy must be 'mlp' or 'error_gain' with an LSTM (rl.recurrent), got {self.policy!r}"
            )
        positive = ("learning_rate", "clip_range", "vf_coef", "max_grad_norm", "error_scale")
        _check_shared(self, "ppo.", positive, ("gamma", "gae_lambda"))
        if (self.n_envs * self.n_steps) % self.batch_size:
            raise ValueError(
                f"ppo.batch_size ({self.batch_size}) must divide n_envs * n_steps ({self.n_envs * self.n_steps})"
            )


@dataclass(frozen=True)
class SACHyperparams:
    """stable-baselines3 SAC's hyperparameters, and the policy network's (``ibvs_gym.rl.sac``). A config
    with a ``sac:`` section trains SAC instead of PPO; the fields shared with ``ppo:`` mean the same."""

    n_envs: int = 64
    #: transitions the replay buffer holds (a multiple of n_envs: SB3 keeps buffer_size // n_envs per row)
    buffer_size: int = 262_144
    #: transitions collected with uniform random actions before the first update
    learning_starts: int = 16_384
    batch_size: int = 1024
    learning_rate: float = 3.0e-4
    learning_rate_schedule: str = "constant"
    gamma: float = 0.98
    #: the target critics' Polyak rate
    tau: float = 0.005
    #: vector steps (n_envs transitions each) between two trainings, and the gradient steps of one training
    train_freq: int = 1
    gradient_steps: int = 8
    #: the entropy coefficient is tuned (SB3's "auto", to the target entropy -6), starting from this value
    ent_coef_init: float = 0.1
    net_arch: tuple[int, ...] = (256, 256)
    log_std_init: float = -3.0
    error_scale: float = 800.0
    normalize_reward: bool = True
    #: "error_gain": the actor's mean f(obs) - f(obs at e = 0) (ErrorGainSACPolicy); "mlp": SB3's SACPolicy
    policy: str = "error_gain"
    frames: int = 1
    #: hindsight experience replay (SB3's HerReplayBuffer, the "future" strategy) with this many relabelled
    #: goals per transition: the run trains on PointServoGoal-v0's goals and sparse reward
    #: (``ibvs_gym.rl.goal``); 0: none
    her_goals: int = 0

    def __post_init__(self) -> None:
        _check_positive_ints(
            self, ("n_envs", "buffer_size", "learning_starts", "batch_size", "train_freq", "gradient_steps"), "sac."
        )
        k = self.her_goals
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= 64:
            raise ValueError(f"sac.her_goals must be an integer in [0, 64] (0: no HER), got {k!r}")
        if k and (self.frames != 1 or self.normalize_reward):
            raise ValueError(
                "sac.her_goals: HER relabels single observations with PointServoGoal-v0's sparse reward; "
                "give frames 1 and normalize_reward false"
            )
        _check_shared(self, "sac.", ("learning_rate", "ent_coef_init", "error_scale"), ("gamma", "tau"))
        arch = self.net_arch
        sizes_ok = all(isinstance(k, int) and not isinstance(k, bool) and 0 < k <= 4096 for k in arch)
        if not (isinstance(arch, tuple) and arch and sizes_ok):
            raise ValueError(f"sac.net_arch must be a list of layer sizes in [1, 4096], got {arch!r}")
        if self.buffer_size % self.n_envs:
            raise ValueError(f"sac.buffer_size ({self.buffer_size}) must be a multiple of sac.n_envs ({self.n_envs})")
        if not (isinstance(self.log_std_init, int | float) and -20 <= self.log_std_init <= 2):
            raise ValueError(f"sac.log_std_init must be a number in [-20, 2], got {self.log_std_init!r}")


@dataclass(frozen=True)
class ImitationConfig:
    """Imitation of an analytic law before (or instead of) PPO: DAgger on the training env
    (``ibvs_gym.rl.imitation``). Its env-steps count in the run's ``total_timesteps``, as PPO's do."""

    #: the teacher: a registered baseline whose law acts on the training env (``ibvs_gym.baselines``: a point
    #: law on PointServo, a keypoint law on KeypointServo), at ``teacher_gain`` (the gain tuned for the tier it
    #: trains on; null: its registry gain)
    teacher: str = "IBVS current"
    teacher_gain: float | None = None
    #: env-steps collected over all rounds (whole vector steps: rounded up to a multiple of n_envs a round)
    timesteps: int = 500_000
    #: DAgger's rounds: in round k a sub-env follows the teacher at a step with probability
    #: beta_decay ** k, the learner otherwise (round 0: behaviour cloning); every visited observation is
    #: labelled with the teacher's action, and the network is fitted on all of them after each round
    rounds: int = 4
    beta_decay: float = 0.5
    #: passes over the aggregated data after each round, minibatch size and Adam's rate
    epochs: int = 2
    batch_size: int = 4096
    learning_rate: float = 1.0e-3
    #: with an LSTM (``ppo.lstm_hidden_size`` > 0): the steps of each chunk the recurrent network is fitted on
    #: by truncated backpropagation through time (``rl.imitation.fit_sequences``), from the state the network
    #: reaches there over the row's whole history
    sequence_length: int = 32

    def __post_init__(self) -> None:
        from ibvs_gym import baselines

        if self.teacher not in baselines.BASELINES:  # a law of the training env (TrainConfig checks which)
            raise ValueError(f"imitation.teacher must be a registered baseline, got {self.teacher!r}")
        _check_gain(self.teacher_gain, "imitation.teacher_gain")
        _check_positive_ints(self, ("timesteps", "rounds", "epochs", "batch_size", "sequence_length"), "imitation.")
        if self.sequence_length > 1024:
            raise ValueError(f"imitation.sequence_length must be at most 1024, got {self.sequence_length!r}")
        b = self.beta_decay
        if isinstance(b, bool) or not (isinstance(b, int | float) and 0 <= b <= 1):
            raise ValueError(f"imitation.beta_decay must be a number in [0, 1], got {b!r}")
        lr = self.learning_rate
        if isinstance(lr, bool) or not (isinstance(lr, int | float) and math.isfinite(lr) and lr > 0):
            raise ValueError(f"imitation.learning_rate must be a finite number > 0, got {lr!r}")


@dataclass(frozen=True)
class TrainConfig:
    """One training job: the env, the budget, evaluation and checkpoints, PPO's hyperparameters."""

    env_id: str
    total_timesteps: int = 1_000_000
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    #: train on a mixture of tiers: {tier: share of n_envs}; empty: the env_kwargs' tier alone
    tiers: dict[str, float] = field(default_factory=dict)
    #: residual PPO: the action is a baseline's (``residual_base``, any registered point law, stateful ones
    #: too, at ``residual_gain``; by default IBVS current at its registry gain 1) plus residual_scale * the agent's
    residual: bool = False
    residual_scale: float = 0.3
    residual_base: str = "IBVS current"
    residual_gain: float | None = None
    #: the tier of the validation episodes (learning_curve.csv)
    validation_tier: str = "nominal"
    eval_every: int = 200_000
    eval_episodes: int = 500
    checkpoint_every: int = 200_000
    ppo: PPOHyperparams = field(default_factory=PPOHyperparams)
    #: imitation of an analytic law first (its env-steps part of total_timesteps; PPO trains the rest)
    imitation: ImitationConfig | None = None
    #: SAC's hyperparameters: the run trains SAC instead of PPO (the ppo section is then unused)
    sac: SACHyperparams | None = None

    @property
    def algo(self) -> str:
        """The learning algorithm: "sac" with a sac section, "recurrent_ppo" with an LSTM, else "ppo"."""
        if self.sac is not None:
            return "sac"
        return "recurrent_ppo" if self.ppo.lstm_hidden_size else "ppo"

    @property
    def hyper(self) -> PPOHyperparams | SACHyperparams:
        """The hyperparameters of the algorithm trained (n_envs, frames, gamma, the network's)."""
        return self.ppo if self.sac is None else self.sac

    def __post_init__(self) -> None:
        _check_positive_ints(self, ("total_timesteps", "eval_every", "eval_episodes", "checkpoint_every"))
        if not (math.isfinite(self.residual_scale) and self.residual_scale > 0):
            raise ValueError(f"residual_scale must be finite and > 0, got {self.residual_scale!r}")
        from ibvs_gym import baselines
        from ibvs_gym.envs.scenarios import get_tier

        if self.env_id == CONTACT_ENV:
            self._check_contact()
            return
        if self.sac is None and self.ppo.policy == "contact":
            raise ValueError(f"env_id {self.env_id!r}: ppo.policy 'contact' reads {CONTACT_ENV}'s observation only")
        baselines.get_point(self.residual_base, "residual_base")
        _check_gain(self.residual_gain, "residual_gain")
        get_tier(self.validation_tier)
        if self.tiers:
            for name, share in self.tiers.items():
                get_tier(name)
                if not (isinstance(share, int | float) and share > 0):
                    raise ValueError(f"tiers: the share of {name!r} must be > 0, got {share!r}")
            if "tier" in self.env_kwargs:
                raise ValueError("env_kwargs: give either a 'tier' or a 'tiers' mixture, not both")
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(f"env_kwargs must be a mapping, got {type(self.env_kwargs).__name__}")
        from ibvs_gym.rl.goal import GOAL_ENV

        her = self.sac is not None and self.sac.her_goals > 0
        if her != (self.env_id == GOAL_ENV):
            raise ValueError(
                f"env_id {self.env_id!r}: sac.her_goals > 0 trains on {GOAL_ENV}, and {GOAL_ENV} needs it "
                "(its sparse reward is learnt with hindsight goals)"
            )
        if her and self.residual:
            raise ValueError("residual with sac.her_goals: the residual acts on flat observations, not goals")
        if self.sac is not None and self.sac.policy == "set":
            raise ValueError("sac.policy 'set': the set policy over correspondences trains with PPO (ppo.policy)")
        sets = self.sac is None and self.ppo.policy == "set"
        if sets != (self.env_id == SET_ENV):
            raise ValueError(
                f"env_id {self.env_id!r}: ppo.policy 'set' (SetGainPolicy over correspondences) trains on {SET_ENV}, "
                f"and {SET_ENV} needs it (the other policies read PointServo's observation)"
            )
        if sets and (self.residual or self.ppo.frames != 1 or self.ppo.lstm_hidden_size):
            raise ValueError("ppo.policy 'set': no residual, frames 1 and no LSTM (it reads one observation)")
        if self.sac is not None and self.sac.policy == "pixels":
            raise ValueError("sac.policy 'pixels': the pixel policy trains with PPO (ppo.policy)")
        pixels = self.sac is None and self.ppo.policy == "pixels"
        if pixels != (self.env_id == PIXEL_ENV):
            raise ValueError(
                f"env_id {self.env_id!r}: ppo.policy 'pixels' (PixelPointPolicy on image pairs) trains on {PIXEL_ENV}, "
                f"and {PIXEL_ENV} needs it"
            )
        if pixels and (self.residual or self.ppo.frames != 1 or self.ppo.lstm_hidden_size or self.imitation is None):
            raise ValueError(
                "ppo.policy 'pixels': no residual, frames 1, no LSTM, and an imitation section (its front end learns "
                "from the privileged teacher's labels)"
            )
        if self.imitation is not None:
            envs = baselines.get(self.imitation.teacher).law.envs
            # the pixel policy's teacher is privileged: a point law on the true points (PointServo's observation)
            if pixels and "ibvs_gym/PointServo-v0" not in envs:
                raise ValueError(
                    f"imitation.teacher: {self.imitation.teacher!r} is no point law; the pixel policy's teacher reads "
                    "PointServo-v0's observation of the true points"
                )
            if not pixels and self.env_id not in envs:
                raise ValueError(
                    f"imitation.teacher: {self.imitation.teacher!r} does not act on {self.env_id}'s observation "
                    f"(its law's envs: {list(envs)})"
                )
            if self.imitation.timesteps > self.total_timesteps:
                raise ValueError(
                    f"imitation.timesteps ({self.imitation.timesteps}) must be at most total_timesteps "
                    f"({self.total_timesteps}): the budget counts both"
                )
            if self.residual:
                raise ValueError("imitation with residual: the network imitates a law, it is not a residual on one")
            if self.sac is not None:
                raise ValueError(
                    "imitation with sac: the imitation fits PPO's actor-critic (feed-forward or recurrent); "
                    "give one or the other"
                )

    def _check_contact(self) -> None:
        """ImpedanceServo-v0's config: PPO with the contact policy, one observation, its own tiers, and under a
        residual its law (``rl.residual.CONTACT_BASE``, at the parameters tuned on its noisy tier)."""
        from ibvs_gym.envs.impedance_task import TIERS
        from ibvs_gym.rl.residual import CONTACT_BASE

        if self.sac is not None or self.imitation is not None or self.ppo.lstm_hidden_size or self.ppo.frames != 1:
            raise ValueError(f"env_id {CONTACT_ENV!r}: PPO on one observation (no sac, imitation, LSTM or frames)")
        if self.ppo.policy != "contact":
            raise ValueError(f"env_id {CONTACT_ENV!r}: ppo.policy must be 'contact', got {self.ppo.policy!r}")
        if self.residual and (self.residual_base != CONTACT_BASE or self.residual_gain is not None):
            raise ValueError(f"residual_base: {CONTACT_ENV}'s residual is on {CONTACT_BASE!r} (residual_gain null)")
        if not isinstance(self.env_kwargs, dict) or ("tier" in self.env_kwargs and self.tiers):
            raise ValueError("env_kwargs: a mapping, with either a 'tier' or a 'tiers' mixture, not both")
        for name in (self.validation_tier, *self.tiers, self.env_kwargs.get("tier", "nominal")):
            if name not in TIERS:
                raise ValueError(f"tier {name!r}: {CONTACT_ENV}'s tiers are {tuple(TIERS)}")
        for name, share in self.tiers.items():
            if not (isinstance(share, int | float) and share > 0):
                raise ValueError(f"tiers: the share of {name!r} must be > 0, got {share!r}")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if self.sac is None:  # a PPO config as it always was
            d.pop("sac")
            d["ppo"]["net_arch"] = list(self.ppo.net_arch)
        else:  # the ppo section is unused
            d.pop("ppo")
            d["sac"]["net_arch"] = list(self.sac.net_arch)
        return d


_FLOAT_LITERAL = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+$")


def _build(cls: type, data: dict[str, Any], where: str) -> Any:
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(data).__name__}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; allowed: {sorted(known)}")
    data = dict(data)
    for name, value in data.items():
        # PyYAML follows YAML 1.1, which reads 3e-4 (no dot) as a string; rl-zoo3 users write it so
        if "float" in str(known[name].type) and isinstance(value, str) and _FLOAT_LITERAL.match(value.strip()):
            data[name] = float(value)
    return cls(**data)


def config_from_dict(env_id: str, data: dict[str, Any], where: str = "config") -> TrainConfig:
    """A TrainConfig from a mapping (one env id's entry of the YAML file)."""
    data = dict(data or {})
    if data.get("sac") is not None and data.get("ppo") is not None:
        raise ValueError(f"{where}: give a ppo or a sac section, not both (the section names the algorithm)")
    ppo = dict(data.pop("ppo", {}) or {})
    if "net_arch" in ppo:
        ppo["net_arch"] = tuple(ppo["net_arch"])
    if data.get("imitation") is not None:
        data["imitation"] = _build(ImitationConfig, data["imitation"], f"{where}: imitation")
    if data.get("sac") is not None:
        sac = data["sac"]
        if isinstance(sac, dict) and isinstance(sac.get("net_arch"), list):
            sac = {**sac, "net_arch": tuple(sac["net_arch"])}
        data["sac"] = _build(SACHyperparams, sac, f"{where}: sac")
    return _build(TrainConfig, {**data, "env_id": env_id, "ppo": _build(PPOHyperparams, ppo, f"{where}: ppo")}, where)


def load_config(path: str | Path, env_id: str) -> TrainConfig:
    """The entry for ``env_id`` of a YAML file keyed by env id.

    Raises:
        ValueError: if the env id is missing, a key is unknown, or a value is out of range.
    """
    text = Path(path).read_text()
    doc = yaml.safe_load(text) or {}
    if env_id not in doc:
        raise ValueError(f"{path}: no entry for env id {env_id!r}; it has {sorted(doc)}")
    return config_from_dict(env_id, doc[env_id], where=f"{path}: {env_id}")


def dump_config(cfg: TrainConfig) -> str:
    """The resolved config as YAML, keyed by its env id (loadable by load_config)."""
    d = cfg.to_dict()
    env_id = d.pop("env_id")
    return yaml.safe_dump({env_id: d}, sort_keys=False)
