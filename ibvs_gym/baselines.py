"""The one registry of named analytic baselines: each controller with its options and its gain.

The benchmark's analytic part (``sim.run_servo`` on published cases) builds ``controller(name)``s
from it, its env part and the residual PPO build ``policy(name, env)``s, so a name means the same
controller everywhere. A new baseline is one entry here.

Gains: ``gain`` is lambda (1/s) in the envs (dt = 0.04 s, twist limits 1 m/s and 90 deg/s per unit
action). The analytic part replays ViSP's tutorial-ibvs-4pts, whose iteration counts it compares
with ViSP's, at the tutorial's own lambda = ``VISP_TUTORIAL_GAIN`` for the constant-gain entries.
These registry gains are defaults; ``tuned_gain(name, tier)`` gives the gain tuned per tier on seeds
of their own (``ibvs_gym.tuning``, ``agents/tune_baselines.py``), which the benchmark compares with.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers import (
    IBVS,
    PBVS,
    AdaptiveGain,
    BoundaryIBVS,
    ConstrainedIBVS,
    HybridVS,
    ObservedDepthIBVS,
    PartitionedIBVS,
    SecondOrderIBVS,
    TrackingIBVS,
)
from ibvs_gym.controllers.gains import Gain, gain_from_json
from ibvs_gym.policies import (
    BoundaryIBVSPolicy,
    ConstrainedIBVSPolicy,
    HybridVSPolicy,
    IBVSPolicy,
    ObservedDepthIBVSPolicy,
    PartitionedIBVSPolicy,
    PBVSPolicy,
    SecondOrderIBVSPolicy,
    TrackingIBVSPolicy,
    accel_limits_of,
    env_config,
    env_spaces,
    eye_to_hand_of,
)
from ibvs_gym.sim.kinematic import VISP_MAX_ANGULAR, VISP_MAX_LINEAR

#: The kinds of baseline: each one's controller and policy class.
KINDS = ("ibvs", "pbvs", "partitioned", "qp", "tracking", "observed", "hybrid", "boundary", "second_order")
Controller = (
    IBVS
    | PBVS
    | PartitionedIBVS
    | ConstrainedIBVS
    | TrackingIBVS
    | ObservedDepthIBVS
    | HybridVS
    | BoundaryIBVS
    | SecondOrderIBVS
)
Policy = (
    IBVSPolicy
    | PBVSPolicy
    | PartitionedIBVSPolicy
    | ConstrainedIBVSPolicy
    | TrackingIBVSPolicy
    | ObservedDepthIBVSPolicy
    | HybridVSPolicy
    | BoundaryIBVSPolicy
    | SecondOrderIBVSPolicy
)
#: The analytic part's image, and its twist limits for the QP controller (ViSP's simulator's).
ANALYTIC_CAMERA = PinholeCamera(fx=800, fy=800, cx=320, cy=240, width=640, height=480)
ANALYTIC_LIMITS = {"max_linear": VISP_MAX_LINEAR, "max_angular": VISP_MAX_ANGULAR}

#: ViSP tutorial-ibvs-4pts's lambda, used by the analytic part for the constant-gain baselines.
VISP_TUTORIAL_GAIN = 0.5


@dataclass(frozen=True)
class Baseline:
    """A named analytic controller.

    Args:
        kind: "ibvs" (``controllers.IBVS``), "pbvs" (``controllers.PBVS``), "partitioned"
            (``controllers.PartitionedIBVS``), "qp" (``controllers.ConstrainedIBVS``), "tracking"
            (``controllers.TrackingIBVS``, stateful), "observed" (``controllers.ObservedDepthIBVS``,
            stateful), "hybrid" (``controllers.HybridVS``, 2 1/2 D), "boundary" (``controllers.BoundaryIBVS``)
            or "second_order" (``controllers.SecondOrderIBVS``, stateful; its gain is Kp).
        gain: lambda in the envs, a float (1/s) or an AdaptiveGain.
        options: the controller's other arguments (interaction, damping, continuous_start, translation).
        in_env: whether the env benchmark evaluates it.
    """

    kind: str
    gain: Gain
    options: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    in_env: bool = True

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind not in ("ibvs", "pbvs") and not isinstance(self.gain, float):
            raise ValueError(f"gain: a {self.kind} baseline takes a constant gain")
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    def controller(self, object_points: np.ndarray | None = None, gain: Gain | None = None) -> Controller:
        """The controller (PBVS needs the target's ``object_points``), at ``gain`` or the entry's; the laws
        that need an image or twist limits get the analytic part's (``ANALYTIC_CAMERA``, ``ANALYTIC_LIMITS``)."""
        g = self.gain if gain is None else gain
        if self.kind == "ibvs":
            return IBVS(gain=g, **self.options)
        if self.kind == "pbvs":
            if object_points is None:
                raise ValueError("object_points: PBVS needs the target's geometry")
            return PBVS(object_points, g, **self.options)
        assert isinstance(g, float)
        return _CONTROLLERS[self.kind](g, dict(self.options))

    def policy(self, env: Any, gain: Gain | None = None) -> Policy:
        """The controller as an SB3-style policy of ``env`` (a single or vector env): its spaces, twist
        limits, dt and, for PBVS, the target's geometry."""
        g = self.gain if gain is None else gain
        cfg = env_config(env)
        obs_space, act_space = env_spaces(env)
        lim = {"max_linear": cfg.max_linear, "max_angular": cfg.max_angular}
        if self.kind == "ibvs":
            opts = dict(self.options)
            interaction = opts.pop("interaction", "current")
            return IBVSPolicy(obs_space, act_space, interaction, g, dt=cfg.dt, eye_to_hand=eye_to_hand_of(cfg), **lim,
                              **opts)  # fmt: skip
        if eye_to_hand_of(cfg) is not None:
            raise ValueError(f"env: eye-to-hand (EyeToHand-v0) takes the IBVS baselines only, not {self.kind}")
        if self.kind == "pbvs":
            return PBVSPolicy(obs_space, act_space, cfg.object_points, g, **lim, **self.options)
        assert isinstance(g, float)
        return _POLICIES[self.kind]((obs_space, act_space), cfg, g, {**lim, **self.options})


#: How each kind beyond IBVS and PBVS is built at a constant gain: the analytic part's controller (with
#: the image, or the twist limits that a law integrating its own output must share with the simulator),
#: and the policy of an env's (spaces, config).
_CONTROLLERS: dict[str, Callable[[float, dict[str, Any]], Controller]] = {
    "partitioned": lambda g, o: PartitionedIBVS(g, **o),
    "qp": lambda g, o: ConstrainedIBVS(ANALYTIC_CAMERA, g, **ANALYTIC_LIMITS, **o),
    "tracking": lambda g, o: TrackingIBVS(g, **ANALYTIC_LIMITS, **o),
    "observed": lambda g, o: ObservedDepthIBVS(g, **ANALYTIC_LIMITS, **o),
    "hybrid": lambda g, o: HybridVS(g, **o),
    "boundary": lambda g, o: BoundaryIBVS(ANALYTIC_CAMERA, g, **o),
    "second_order": lambda g, o: SecondOrderIBVS(g, **ANALYTIC_LIMITS, **o),
}
_POLICIES: dict[str, Callable[[tuple[Any, Any], Any, float, dict[str, Any]], Policy]] = {
    "partitioned": lambda sp, cfg, g, o: PartitionedIBVSPolicy(*sp, g, **o),
    "qp": lambda sp, cfg, g, o: ConstrainedIBVSPolicy(*sp, cfg.camera, g, dt=cfg.dt, **o),
    "tracking": lambda sp, cfg, g, o: TrackingIBVSPolicy(*sp, g, dt=cfg.dt, **o),
    "observed": lambda sp, cfg, g, o: ObservedDepthIBVSPolicy(*sp, g, dt=cfg.dt, **o),
    "hybrid": lambda sp, cfg, g, o: HybridVSPolicy(*sp, g, **o),
    "boundary": lambda sp, cfg, g, o: BoundaryIBVSPolicy(*sp, cfg.camera, g, **o),
    "second_order": lambda sp, cfg, g, o: SecondOrderIBVSPolicy(*sp, g, dt=cfg.dt, **{**accel_limits_of(cfg), **o}),
}
assert set(_CONTROLLERS) == set(_POLICIES) == set(KINDS) - {"ibvs", "pbvs"}


def _entry(kind: str, gain: Gain = 1.0, in_env: bool = True, **options: Any) -> Baseline:
    return Baseline(kind, gain, MappingProxyType(options), in_env)


BASELINES: MappingProxyType[str, Baseline] = MappingProxyType(
    {
        "IBVS current": _entry("ibvs", interaction="current"),
        "IBVS desired": _entry("ibvs", interaction="desired"),
        "IBVS mean": _entry("ibvs", interaction="mean"),
        "IBVS mpj": _entry("ibvs", interaction="mpj"),
        "IBVS current adaptive": _entry("ibvs", AdaptiveGain(4.0, 0.4, 30.0), interaction="current"),
        "IBVS current continuous": _entry("ibvs", in_env=False, interaction="current", continuous_start=4.0),
        "IBVS current DLS": _entry("ibvs", in_env=False, interaction="current", damping=0.05),
        "IBVS partitioned": _entry("partitioned"),
        "IBVS QP": _entry("qp", margin_px=10.0),
        "IBVS tracking Kalman": _entry("tracking", estimator="kalman"),
        "IBVS tracking integral": _entry("tracking", estimator="integral"),
        "IBVS observed depth": _entry("observed", window=6),
        "2.5D hybrid": _entry("hybrid"),
        "IBVS mean boundary": _entry("boundary", interaction="mean", margin_px=40.0, potential_gain=0.1),
        "IBVS second order": _entry("second_order", 4.0),
        "PBVS camera": _entry("pbvs", translation="camera"),
        "PBVS object": _entry("pbvs", in_env=False, translation="object"),
    }
)


def get(name: str) -> Baseline:
    """The registered baseline ``name``."""
    if not isinstance(name, str) or name not in BASELINES:
        raise ValueError(f"baseline must be one of {sorted(BASELINES)}, got {name!r}")
    return BASELINES[name]


def get_ibvs(name: object, what: str = "baseline") -> Baseline:
    """The registered IBVS baseline ``name`` (for what needs an IBVS law, e.g. the residual's base).

    Raises:
        ValueError: naming ``what`` if ``name`` is not a registered IBVS baseline.
    """
    if not isinstance(name, str) or name not in BASELINES or BASELINES[name].kind != "ibvs":
        ibvs = sorted(n for n, b in BASELINES.items() if b.kind == "ibvs")
        raise ValueError(f"{what} must be a registered IBVS baseline (one of {ibvs}), got {name!r}")
    return BASELINES[name]


def controller(name: str, object_points: np.ndarray | None = None, gain: Gain | None = None) -> Controller:
    """``get(name).controller(object_points, gain)``."""
    return get(name).controller(object_points, gain)


def policy(name: str, env: Any, gain: Gain | None = None) -> Policy:
    """``get(name).policy(env, gain)``."""
    return get(name).policy(env, gain)


#: The tuned gains (``agents/tune_baselines.py`` writes it; package data, read as JSON).
TUNED_PATH = Path(__file__).resolve().parent / "data" / "tuned_baselines.json"


def tuned_path(env_id: str | None = None) -> Path:
    """The tuned-gains table of an env: PointServo's ``TUNED_PATH`` (None), or ``tuned_baselines_<name>.json``
    for another registered env (``agents/tune_baselines.py --env``), e.g. the arm's."""
    if env_id is None or env_id == "ibvs_gym/PointServo-v0":
        return TUNED_PATH
    if not isinstance(env_id, str) or not env_id.startswith("ibvs_gym/") or "/" in env_id[len("ibvs_gym/") :]:
        raise ValueError(f"env_id must be a registered ibvs_gym env id, got {env_id!r}")
    return TUNED_PATH.with_name(f"tuned_baselines_{env_id[len('ibvs_gym/') :]}.json")


@lru_cache(maxsize=4)
def _tuned_table(path: Path = TUNED_PATH) -> dict[str, Any]:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no tuned gains (run agents/tune_baselines.py)")
    table = json.loads(path.read_text())
    if not isinstance(table, dict) or not isinstance(table.get("tiers"), dict):
        raise ValueError(f"{path}: not a tuned-baselines table")
    return table


def tuned_gain(name: str, tier: str, env_id: str | None = None) -> Gain:
    """The gain chosen for baseline ``name`` on ``tier`` of ``env_id`` (default PointServo) by the tuning
    (``ibvs_gym.tuning``)."""
    get(name)
    tiers = _tuned_table(tuned_path(env_id))["tiers"]
    if not isinstance(tier, str) or tier not in tiers or name not in tiers[tier]:
        raise ValueError(f"tier: no tuned gain of {name!r} for tier {tier!r} (tuned tiers: {sorted(tiers)})")
    return gain_from_json(tiers[tier][name]["gain"])


def tuned_score(name: str, tier: str, env_id: str | None = None) -> dict[str, Any]:
    """What the tuning measured for baseline ``name`` at its chosen gain on ``tier``'s tuning episodes:
    {"gain", "success", "steps_mean"}. A comparison picks its best baseline by this, on episodes of its
    own, never by the test episodes it then reports (a maximum over many laws on the test episodes is
    biased upwards)."""
    get(name)
    tiers = _tuned_table(tuned_path(env_id))["tiers"]
    if not isinstance(tier, str) or tier not in tiers or name not in tiers[tier]:
        raise ValueError(f"tier: no tuned gain of {name!r} for tier {tier!r} (tuned tiers: {sorted(tiers)})")
    row = tiers[tier][name]
    return {"gain": row["gain"], "success": float(row["success"]), "steps_mean": float(row["steps_mean"])}


def tuned_policy(name: str, env: Any, tier: str, env_id: str | None = None) -> Policy:
    """``policy(name, env)`` at the gain tuned for ``tier`` of ``env_id`` (default PointServo)."""
    return policy(name, env, tuned_gain(name, tier, env_id))
