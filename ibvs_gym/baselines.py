"""The one registry of analytic laws and of the named baselines built from them.

A **law** (``Law``) says how a kind of controller is built: its analytic-part controller (``sim.run_servo``
on ViSP's published cases), its policy of an env, the grid its gain is tuned over (and the options tuned
with it), the envs whose observation it reads, whether it drives an eye-to-hand camera, and which benchmark
part evaluates it. A **baseline** (``Baseline``) is a named law at a gain with options. Tuning
(``ibvs_gym.tuning``, ``agents/tune_baselines.py``), evaluation, every benchmark part, the residual PPO's base
and the tests read these two tables and nothing else; a new law is one ``register_law`` and one ``register``
call (here, or in the user's own code: ``registered`` undoes them, for a test), plus the policy class it names.

Gains: ``gain`` is lambda (1/s) in the envs (dt = 0.04 s, twist limits 1 m/s and 90 deg/s per unit
action). The analytic part replays ViSP's tutorial-ibvs-4pts, whose iteration counts it compares
with ViSP's, at the tutorial's own lambda = ``VISP_TUTORIAL_GAIN`` for the constant-gain entries.
These registry gains are defaults; ``tuned_gain(name, tier)`` gives the gain tuned per tier on seeds
of their own, which the benchmark compares with. A baseline with no tuned entry for a tier is shown by
the benchmark as untuned, at its registry gain (``has_tuned``).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from ibvs_gym import policies as P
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
from ibvs_gym.policies import accel_limits_of, env_config, env_spaces, eye_to_hand_of
from ibvs_gym.sim.kinematic import VISP_MAX_ANGULAR, VISP_MAX_LINEAR

#: The analytic part's image, and its twist limits for the QP controller (ViSP's simulator's).
ANALYTIC_CAMERA = PinholeCamera(fx=800, fy=800, cx=320, cy=240, width=640, height=480)
ANALYTIC_LIMITS = {"max_linear": VISP_MAX_LINEAR, "max_angular": VISP_MAX_ANGULAR}

#: ViSP tutorial-ibvs-4pts's lambda, used by the analytic part for the constant-gain baselines.
VISP_TUTORIAL_GAIN = 0.5

#: The envs that observe the target's points (PointServo's observation layout): the point laws' envs.
POINT_ENVS = ("ibvs_gym/PointServo-v0", "ibvs_gym/PointTracking-v0", "ibvs_gym/ArmServo-v0")
EYE_TO_HAND_ENV = "ibvs_gym/EyeToHand-v0"
#: The benchmark parts a law's baselines can belong to: "env" (PointServo's env part, the robustness and
#: arm parts; gains tuned ahead into the ``tuned_baselines*.json`` tables) or "features" (the features part,
#: which tunes each baseline over its law's grid on tuning episodes before it evaluates it).
PARTS = ("env", "features")


@dataclass(frozen=True)
class Law:
    """One kind of analytic controller, as everything else builds and tunes it.

    Args:
        kind: the name baselines refer to.
        policy: ``policy(env, gain, options) -> policy`` of a single or native vector env of ``envs``.
        controller: ``controller(gain, options, object_points) -> controller`` for the analytic part (the
            laws that need an image or twist limits get ``ANALYTIC_CAMERA``, ``ANALYTIC_LIMITS``); None for a
            law the analytic part does not run.
        doc: one line: what the law is, and where its code lives.
        grid: the key of ``tuning.GRIDS`` its gain is tuned over ("gain" lambda, "kp", ...).
        option_grids: options tuned with the gain, {option: values} (each value's gain tuned, the best
            pair kept by the same rule).
        adaptive: whether its gain may be an ``AdaptiveGain`` (else a float).
        envs: the env ids whose observation its policy reads.
        eye_to_hand: whether it also drives the eye-to-hand camera (``EyeToHand-v0`` joins ``envs``).
        part: the benchmark part that evaluates its baselines (``PARTS``).
    """

    kind: str
    policy: Callable[[Any, Gain, dict[str, Any]], Any]
    controller: Callable[[Gain, dict[str, Any], np.ndarray | None], Any] | None = None
    doc: str = ""
    grid: str = "gain"
    option_grids: Mapping[str, Sequence[float]] = field(default_factory=lambda: MappingProxyType({}))
    adaptive: bool = False
    envs: tuple[str, ...] = POINT_ENVS
    eye_to_hand: bool = False
    part: str = "env"

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or not self.kind:
            raise ValueError(f"kind must be a non-empty string, got {self.kind!r}")
        if not callable(self.policy) or (self.controller is not None and not callable(self.controller)):
            raise TypeError(f"{self.kind}: policy (and controller, unless None) must be callable")
        if self.part not in PARTS:
            raise ValueError(f"part must be one of {PARTS}, got {self.part!r}")
        if not self.envs or not all(isinstance(e, str) and e.startswith("ibvs_gym/") for e in self.envs):
            raise ValueError(f"envs must be registered ibvs_gym env ids, got {self.envs!r}")
        envs = (*self.envs, EYE_TO_HAND_ENV) if self.eye_to_hand and EYE_TO_HAND_ENV not in self.envs else self.envs
        object.__setattr__(self, "envs", tuple(envs))
        object.__setattr__(self, "option_grids", MappingProxyType({k: tuple(v) for k, v in self.option_grids.items()}))


@dataclass(frozen=True)
class Baseline:
    """A named analytic controller: a registered law at a gain, with options.

    Args:
        kind: a registered law (``LAWS``).
        gain: lambda in the envs, a float (1/s) or, for an adaptive law, an AdaptiveGain.
        options: the controller's other arguments (interaction, damping, continuous_start, translation).
        in_env: whether the benchmark evaluates it (in its law's part, on its law's envs).
    """

    kind: str
    gain: Gain
    options: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    in_env: bool = True

    def __post_init__(self) -> None:
        if self.kind not in _LAWS:
            raise ValueError(f"kind must be one of {sorted(_LAWS)}, got {self.kind!r}")
        if not _LAWS[self.kind].adaptive and not isinstance(self.gain, float):
            raise ValueError(f"gain: a {self.kind} baseline takes a constant gain")
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    @property
    def law(self) -> Law:
        """Its law's record."""
        return _LAWS[self.kind]

    def controller(self, object_points: np.ndarray | None = None, gain: Gain | None = None) -> Any:
        """The controller (PBVS needs the target's ``object_points``), at ``gain`` or the entry's; the laws
        that need an image or twist limits get the analytic part's (``ANALYTIC_CAMERA``, ``ANALYTIC_LIMITS``)."""
        if self.law.controller is None:
            raise ValueError(f"kind: the {self.kind} law has no analytic-part controller (its envs: {self.law.envs})")
        return self.law.controller(self.gain if gain is None else gain, dict(self.options), object_points)

    def policy(self, env: Any, gain: Gain | None = None, **options: Any) -> Any:
        """The controller as an SB3-style policy of ``env`` (a single or vector env): its spaces, twist
        limits, dt and, for PBVS, the target's geometry; at ``gain`` or the entry's, ``options`` over the
        entry's (a tuning of ``Law.option_grids``)."""
        if not self.law.eye_to_hand and eye_to_hand_of(env_config(env)) is not None:
            raise ValueError(f"env: eye-to-hand (EyeToHand-v0) takes the IBVS baselines only, not {self.kind}")
        return self.law.policy(env, self.gain if gain is None else gain, {**self.options, **options})


_LAWS: dict[str, Law] = {}
_BASELINES: dict[str, Baseline] = {}
#: The registered laws by kind, and the named baselines in registration order (read-only views).
LAWS: Mapping[str, Law] = MappingProxyType(_LAWS)
BASELINES: Mapping[str, Baseline] = MappingProxyType(_BASELINES)


def register_law(law: Law) -> Law:
    """Add ``law`` to ``LAWS`` (ValueError if its kind is taken)."""
    if not isinstance(law, Law):
        raise TypeError(f"law must be a Law, got {type(law).__name__}")
    if law.kind in _LAWS:
        raise ValueError(f"kind: a law {law.kind!r} is already registered")
    _LAWS[law.kind] = law
    return law


def register(name: str, kind: str, gain: Gain = 1.0, in_env: bool = True, **options: Any) -> Baseline:
    """Add the baseline ``name`` (law ``kind`` at ``gain``, with ``options``) to ``BASELINES``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    if name in _BASELINES:
        raise ValueError(f"name: a baseline {name!r} is already registered")
    _BASELINES[name] = b = Baseline(kind, gain, MappingProxyType(options), in_env)
    return b


@contextlib.contextmanager
def registered() -> Iterator[None]:
    """Whatever is registered inside the block is unregistered at its end (for tests and notebooks)."""
    laws, names = dict(_LAWS), dict(_BASELINES)
    try:
        yield
    finally:
        _LAWS.clear(), _LAWS.update(laws)
        _BASELINES.clear(), _BASELINES.update(names)


def benchmarked(env_id: str = "ibvs_gym/PointServo-v0", part: str = "env") -> list[str]:
    """The baselines the benchmark evaluates on ``env_id`` in ``part``, in registration order."""
    return [n for n, b in _BASELINES.items() if b.in_env and b.law.part == part and env_id in b.law.envs]


def _point_policy(make: Callable[..., Any]) -> Callable[[Any, Gain, dict[str, Any]], Any]:
    """A point law's policy factory from ``make(obs_space, act_space, cfg, gain, options)``, the options
    holding the env's twist limits (``max_linear``, ``max_angular``) besides the baseline's."""

    def build(env: Any, gain: Gain, options: dict[str, Any]) -> Any:
        cfg = env_config(env)
        return make(
            *env_spaces(env), cfg, gain, {"max_linear": cfg.max_linear, "max_angular": cfg.max_angular, **options}
        )

    return build


def _ibvs_policy(obs: Any, act: Any, cfg: Any, g: Gain, o: dict[str, Any]) -> Any:
    interaction = o.pop("interaction", "current")
    return P.IBVSPolicy(obs, act, interaction, g, dt=cfg.dt, eye_to_hand=eye_to_hand_of(cfg), **o)


def _pbvs_controller(g: Gain, o: dict[str, Any], object_points: np.ndarray | None) -> PBVS:
    if object_points is None:
        raise ValueError("object_points: PBVS needs the target's geometry")
    return PBVS(object_points, g, **o)


def _feature_policy(cls_name: str) -> Callable[[Any, Gain, dict[str, Any]], Any]:
    """A feature law's policy factory: ``policies.<cls_name>.from_env(env, gain=..., **options)``."""
    return lambda env, g, o: getattr(P, cls_name).from_env(env, gain=g, **o)


_CAM, _LIM = ANALYTIC_CAMERA, ANALYTIC_LIMITS
register_law(
    Law(
        "ibvs",
        _point_policy(_ibvs_policy),
        lambda g, o, _: IBVS(gain=g, **o),
        doc="IBVS, twist = -lambda L^+ e (controllers.IBVS; policies.IBVSPolicy)",
        adaptive=True,
        eye_to_hand=True,
    )
)
register_law(
    Law(
        "pbvs",
        _point_policy(lambda obs, act, cfg, g, o: P.PBVSPolicy(obs, act, cfg.object_points, g, **o)),
        _pbvs_controller,
        doc="PBVS on the pose estimated from the points (controllers.PBVS; policies.PBVSPolicy)",
        grid="pbvs_gain",
        adaptive=True,
    )
)
register_law(
    Law(
        "partitioned",
        _point_policy(lambda obs, act, cfg, g, o: P.PartitionedIBVSPolicy(obs, act, g, **o)),
        lambda g, o, _: PartitionedIBVS(g, **o),
        doc="Corke & Hutchinson's partitioned IBVS (controllers.partitioned)",
    )
)
register_law(
    Law(
        "qp",
        _point_policy(lambda obs, act, cfg, g, o: P.ConstrainedIBVSPolicy(obs, act, cfg.camera, g, dt=cfg.dt, **o)),
        lambda g, o, _: ConstrainedIBVS(_CAM, g, **_LIM, **o),
        doc="IBVS as a QP with the image bounds as constraints (controllers.qp)",
    )
)
register_law(
    Law(
        "tracking",
        _point_policy(lambda obs, act, cfg, g, o: P.TrackingIBVSPolicy(obs, act, g, dt=cfg.dt, **o)),
        lambda g, o, _: TrackingIBVS(g, **_LIM, **o),
        doc="IBVS with a moving-target estimator, stateful (controllers.tracking)",
    )
)
register_law(
    Law(
        "observed",
        _point_policy(lambda obs, act, cfg, g, o: P.ObservedDepthIBVSPolicy(obs, act, g, dt=cfg.dt, **o)),
        lambda g, o, _: ObservedDepthIBVS(g, **_LIM, **o),
        doc="IBVS with depths observed from the motion, stateful (controllers.depth)",
    )
)
register_law(
    Law(
        "hybrid",
        _point_policy(lambda obs, act, cfg, g, o: P.HybridVSPolicy(obs, act, g, **o)),
        lambda g, o, _: HybridVS(g, **o),
        doc="Malis's 2 1/2 D visual servoing (controllers.hybrid)",
    )
)
register_law(
    Law(
        "boundary",
        _point_policy(lambda obs, act, cfg, g, o: P.BoundaryIBVSPolicy(obs, act, cfg.camera, g, **o)),
        lambda g, o, _: BoundaryIBVS(_CAM, g, **o),
        doc="IBVS with a projected image-boundary potential (controllers.boundary)",
    )
)
register_law(
    Law(
        "second_order",
        _point_policy(
            lambda obs, act, cfg, g, o: P.SecondOrderIBVSPolicy(obs, act, g, dt=cfg.dt, **{**accel_limits_of(cfg), **o})
        ),
        lambda g, o, _: SecondOrderIBVS(g, **_LIM, **o),
        doc="second-order IBVS, stateful; its gain is Kp (controllers.second_order)",
        grid="kp",
    )
)
# the other visual features' laws: the features part tunes them over their grid before it evaluates them
for _kind, _cls, _env, _doc in (
    ("line", "LineIBVSPolicy", "LineServo-v0", "IBVS on the target's edges as lines (features.lines)"),
    ("ellipse", "EllipseIBVSPolicy", "EllipseServo-v0", "IBVS on discs seen as ellipses (features.ellipses)"),
    ("moment", "MomentIBVSPolicy", "MomentServo-v0", "IBVS on the target region's moments (features.moments)"),
    (
        "homography",
        "HomographyVSPolicy",
        "PointServo-v0",
        "homography-based VS, no depth (controllers.homography)",
    ),
    ("stereo", "StereoIBVSPolicy", "StereoServo-v0", "IBVS with depths from a stereo pair's disparities"),
):
    register_law(
        Law(_kind, _feature_policy(_cls), doc=f"{_doc}; policies.{_cls}", envs=(f"ibvs_gym/{_env}",), part="features")
    )
register_law(
    Law(
        "photometric",
        _feature_policy("PhotometricVSPolicy"),
        doc="photometric servoing (policies.PhotometricVSPolicy); its Levenberg-Marquardt damping mu tuned with the "
        "gain (ViSP's example: 0.01; on the tuning episodes 1.0 was best on near, 0.001 on nominal)",
        grid="photometric_gain",
        option_grids={"mu": (0.001, 0.01, 0.1, 1.0)},
        envs=("ibvs_gym/PhotometricServo-v0", "ibvs_gym/KeypointServoImages-v0"),
        part="features",
    )
)

# pattern matching's laws, on KeypointServo-v0's correspondences (the RANSAC inliers of a keypoint front end)
for _kind, _cls, _doc in (
    ("keypoint_ibvs", "KeypointIBVSPolicy", "IBVS on a keypoint front end's RANSAC inliers"),
    ("keypoint_homography", "KeypointHomographyPolicy", "a homography law on a keypoint front end's RANSAC inliers"),
    ("keypoint_essential", "KeypointEssentialPolicy", "PBVS on the essential matrix of a keypoint front end's inliers"),
):
    register_law(
        Law(
            _kind,
            _feature_policy(_cls),
            doc=f"{_doc}; policies.{_cls}",
            grid="keypoint_gain",
            envs=("ibvs_gym/KeypointServo-v0",),
            part="features",
        )
    )

register("IBVS current", "ibvs", interaction="current")
register("IBVS desired", "ibvs", interaction="desired")
register("IBVS mean", "ibvs", interaction="mean")
register("IBVS mpj", "ibvs", interaction="mpj")
register("IBVS current adaptive", "ibvs", AdaptiveGain(4.0, 0.4, 30.0), interaction="current")
register("IBVS current continuous", "ibvs", in_env=False, interaction="current", continuous_start=4.0)
register("IBVS current DLS", "ibvs", in_env=False, interaction="current", damping=0.05)
register("IBVS partitioned", "partitioned")
register("IBVS QP", "qp", margin_px=10.0)
register("IBVS tracking Kalman", "tracking", estimator="kalman")
register("IBVS tracking integral", "tracking", estimator="integral")
register("IBVS observed depth", "observed", window=6)
register("2.5D hybrid", "hybrid")
register("IBVS mean boundary", "boundary", interaction="mean", margin_px=40.0, potential_gain=0.1)
register("IBVS second order", "second_order", 4.0)
register("PBVS camera", "pbvs", translation="camera")
register("PBVS object", "pbvs", in_env=False, translation="object")
register("2.5D model", "pbvs", translation="image")  # 2 1/2 D on the target's model: no plane needed
# the features part's baselines (their gains tuned there, over their law's grid)
register("line IBVS current", "line", interaction="current")
register("line IBVS mean", "line", interaction="mean")
register("ellipse IBVS current", "ellipse", interaction="current")
register("ellipse IBVS mean", "ellipse", interaction="mean")
register("moment IBVS current", "moment", interaction="current")
register("moment IBVS mean", "moment", interaction="mean")
register("homography VS (no depth)", "homography")
register("stereo IBVS current (disparity depth)", "stereo", interaction="current")
register("stereo IBVS mean (disparity depth)", "stereo", interaction="mean")
register("photometric VS (Levenberg-Marquardt)", "photometric")
register("keypoint IBVS current (depth prior)", "keypoint_ibvs", interaction="current")
register("keypoint IBVS mean (homography depths)", "keypoint_ibvs", interaction="mean", depth="homography")
register("keypoint homography VS (no depth)", "keypoint_homography", law="homography")
register("keypoint 2.5D hybrid (homography)", "keypoint_homography", law="hybrid")
register("keypoint PBVS (decomposed homography)", "keypoint_homography", law="pbvs")
register("keypoint IBVS mean (essential depths)", "keypoint_ibvs", interaction="mean", depth="essential")
register("keypoint PBVS (essential matrix)", "keypoint_essential")


def get(name: str) -> Baseline:
    """The registered baseline ``name``."""
    if not isinstance(name, str) or name not in BASELINES:
        raise ValueError(f"baseline must be one of {sorted(BASELINES)}, got {name!r}")
    return BASELINES[name]


def get_point(name: object, what: str = "baseline") -> Baseline:
    """The registered baseline ``name`` whose law acts on PointServo-v0's observation (what a residual PPO can
    run on: any point law, stateful ones included).

    Raises:
        ValueError: naming ``what`` if ``name`` is not such a baseline.
    """
    point = [n for n, b in BASELINES.items() if "ibvs_gym/PointServo-v0" in b.law.envs and b.law.part == "env"]
    if not isinstance(name, str) or name not in point:
        raise ValueError(f"{what} must be a registered baseline of PointServo-v0 (one of {point}), got {name!r}")
    return BASELINES[name]


def controller(name: str, object_points: np.ndarray | None = None, gain: Gain | None = None) -> Any:
    """``get(name).controller(object_points, gain)``."""
    return get(name).controller(object_points, gain)


def policy(name: str, env: Any, gain: Gain | None = None) -> Any:
    """``get(name).policy(env, gain)``."""
    return get(name).policy(env, gain)


#: The tuned gains (``agents/tune_baselines.py`` writes it; package data, read as JSON).
TUNED_PATH = Path(__file__).resolve().parent / "data" / "tuned_baselines.json"


def tuned_path(env_id: str | None = None, part: str = "env") -> Path:
    """The tuned-gains table of an env's ``part`` baselines: PointServo's env part's ``TUNED_PATH`` (None), or
    ``tuned_baselines_<name>.json`` for another registered env or the features part
    (``agents/tune_baselines.py --env``), e.g. the arm's."""
    if part not in PARTS:
        raise ValueError(f"part must be one of {PARTS}, got {part!r}")
    if (env_id is None or env_id == "ibvs_gym/PointServo-v0") and part == "env":
        return TUNED_PATH
    env_id = "ibvs_gym/PointServo-v0" if env_id is None else env_id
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


def has_tuned(name: str, tier: str, env_id: str | None = None) -> bool:
    """Whether the tuned table of ``env_id`` (default PointServo) has a gain of baseline ``name`` for ``tier``
    (a newly registered law has none until ``agents/tune_baselines.py`` runs; the benchmark shows it untuned)."""
    path = tuned_path(env_id, get(name).law.part)
    if not path.exists():
        return False
    return name in _tuned_table(path)["tiers"].get(tier, {})


def tuned_gain(name: str, tier: str, env_id: str | None = None) -> Gain:
    """The gain chosen for baseline ``name`` on ``tier`` of ``env_id`` (default PointServo) by the tuning
    (``ibvs_gym.tuning``)."""
    return gain_from_json(tuned_row(name, tier, env_id)["gain"])


def tuned_row(name: str, tier: str, env_id: str | None = None) -> dict[str, Any]:
    """What the tuning chose and measured for baseline ``name`` on ``tier`` (a tier name, or a features-part
    tier label such as "near, image noise 5.0") of ``env_id``: {"gain" (JSON form), "options" (tuned with
    the gain; {} if none), "success", "steps_mean"} on its tuning episodes."""
    tiers = _tuned_table(tuned_path(env_id, get(name).law.part))["tiers"]
    if not isinstance(tier, str) or tier not in tiers or name not in tiers[tier]:
        raise ValueError(f"tier: no tuned gain of {name!r} for tier {tier!r} (tuned tiers: {sorted(tiers)})")
    row = tiers[tier][name]
    options = dict(row.get("options", {}))
    return {
        "gain": row["gain"],
        "options": options,
        "success": float(row["success"]),
        "steps_mean": float(row["steps_mean"]),
    }


def tuned_score(name: str, tier: str, env_id: str | None = None) -> dict[str, Any]:
    """What the tuning measured for baseline ``name`` at its chosen gain on ``tier``'s tuning episodes:
    {"gain", "success", "steps_mean"}. A comparison picks its best baseline by this, on episodes of its
    own, never by the test episodes it then reports (a maximum over many laws on the test episodes is
    biased upwards)."""
    row = tuned_row(name, tier, env_id)
    return {k: row[k] for k in ("gain", "success", "steps_mean")}


def table_provenance(env_id: str | None = None, part: str = "env") -> dict[str, Any]:
    """The tuned table's provenance: {"commit", "command", "episodes", "seed", "depends_on"} (the last
    None for a table written before tables recorded the sources they depend on)."""
    table = _tuned_table(tuned_path(env_id, part))
    return {k: table.get(k) for k in ("commit", "command", "episodes", "seed", "depends_on")}


def tuned_policy(name: str, env: Any, tier: str, env_id: str | None = None) -> Any:
    """``policy(name, env)`` at the gain tuned for ``tier`` of ``env_id`` (default PointServo)."""
    return policy(name, env, tuned_gain(name, tier, env_id))
