"""The batched episodes shared by the single and the vector environments.

``ServoCore`` holds B independent episodes and is composed of three parts, each in its own module:

- a plant (``ibvs_gym.plants.Plant``: ``plants.camera.KinematicPlant``, or the arm's): the camera and
  target poses, the actuator (clip, latency, scaling) and the integration;
- a sensor (``sensor.PointSensor``): projection, pixel and depth noise, dropout, believed intrinsics,
  and the observation it writes through the ``layout.ObservationLayout``;
- a task (``task.ServoTask``): errors, success, failure and the reward with its weights.

``reset_rows`` draws new episodes for some rows, each from its own ``np.random.Generator`` (the tier
in ``scenarios`` draws the start); ``step`` advances every row with compiled kernels. A single env is
a ServoCore with B = 1, so a vector env's rows and N single envs run the same code. Analysis reads the
true state through ``true_state()`` (a ``TrueState``), never the parts' arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ibvs_gym._checks import (
    MIN_TWIST_LIMIT,
    as_array,
    as_batch,
    as_float,
    as_int,
    as_pose,
    check_object_points,
    check_poses,
)
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.envs.layout import ObservationLayout
from ibvs_gym.envs.scenarios import MOTION_DRAWS, Noise, Tier, get_tier
from ibvs_gym.envs.sensor import PointSensor
from ibvs_gym.envs.task import RewardWeights, ServoTask
from ibvs_gym.geometry import transform_points
from ibvs_gym.plants import REASONS, Plant
from ibvs_gym.plants.camera import KinematicPlant
from ibvs_gym.sim.kinematic import desired_features, square_target

DEFAULT_T_CD_O = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0.75], [0, 0, 0, 1.0]])


def check_target_points(points: object) -> np.ndarray:
    """(n, 3) target points, 4 <= n <= 1000, finite, neither coincident nor all on one line (a view of
    them must determine the camera's pose)."""
    pts = check_object_points(points)
    if not 4 <= pts.shape[0] <= 1000:
        raise ValueError(f"object_points must hold 4 to 1000 points, got {pts.shape[0]}")
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if s[1] <= 1e-6 * max(s[0], 1e-12) or s[0] < 1e-6:
        raise ValueError("object_points: the points are coincident or collinear (they must span a plane)")
    return pts


def polygon_target(n_points: int, radius: float = 0.1 * math.sqrt(2)) -> np.ndarray:
    """n points (n, 3) on a circle in the plane z = 0; n = 4 gives ViSP's tutorial square."""
    n_points = as_int(n_points, "n_points", low=4, high=1000)
    if n_points == 4:
        return square_target(0.2)
    a = 2 * np.pi * np.arange(n_points) / n_points + np.pi / 4
    return np.c_[radius * np.cos(a), radius * np.sin(a), np.zeros(n_points)]


@dataclass(frozen=True)
class TaskConfig:
    """Everything a study varies, validated once (the env constructors' arguments)."""

    camera: PinholeCamera
    object_points: np.ndarray
    T_cd_o: np.ndarray
    dt: float
    max_linear: float
    max_angular: float
    success_tolerance_px: float
    tier: Tier
    noise: Noise
    margin_px: float
    z_min: float
    z_max: float
    reward_weights: RewardWeights
    terminate_on_success: bool
    #: the largest rate of change of the linear / angular twist per axis (m/s^2, rad/s^2); None: no limit
    max_linear_accel: float | None = None
    max_angular_accel: float | None = None
    #: eye-to-hand (EyeToHand-v0): the end effector's frame in the target's, (4, 4); the action is then the
    #: effector's twist in its own frame. None: the action is the camera's twist (eye-in-hand).
    T_o_e: np.ndarray | None = None

    @classmethod
    def build(
        cls,
        *,
        camera: PinholeCamera | None,
        object_points: np.ndarray | None,
        n_points: int,
        desired_pose: np.ndarray | None,
        dt: float,
        max_linear: float,
        max_angular: float,
        success_tolerance_px: float,
        tier: str,
        pixel_noise: float | None,
        depth_bias: float | None,
        depth_scale: float | None,
        depth_noise: float | None,
        intrinsics_error: float | None,
        action_latency: int | None,
        feature_dropout: float | None,
        terminate_on_success: bool,
        distortion: float | None = None,
        occluder: float | None = None,
        outliers: float | None = None,
        measured_z_star: bool | None = None,
        success_bonus: float = 10.0,
        failure_penalty: float = 10.0,
        action_cost: float = 0.01,
        max_linear_accel: float | None = None,
        max_angular_accel: float | None = None,
        target_speed: float | None = None,
    ) -> TaskConfig:
        cam = PinholeCamera() if camera is None else camera
        if not isinstance(cam, PinholeCamera):
            raise ValueError(f"camera must be a PinholeCamera, got {type(cam).__name__}")
        n_points = as_int(n_points, "n_points", low=4, high=1000)  # checked also when object_points decide
        t = get_tier(tier)
        if target_speed is not None:
            if not t.tracking:
                raise ValueError(f"target_speed: tier {t.name!r} has a static target (a tracking tier has a motion)")
            t = replace(t, target_speed=as_float(target_speed, "target_speed", low=0.0, high=10.0))
        given = object_points if object_points is not None else t.object_points  # the env's, else the tier's
        pts = polygon_target(n_points) if given is None else check_target_points(given)
        if given is not None and n_points not in (4, len(pts)):  # 4: the default, left as it is
            whose = "object_points given" if object_points is not None else f"points of tier {t.name!r}'s target"
            raise ValueError(f"n_points: {n_points} conflicts with the {len(pts)} {whose}; give one or the other")
        T_cd_o = DEFAULT_T_CD_O.copy() if desired_pose is None else as_pose(desired_pose, "desired_pose")
        P = transform_points(T_cd_o[None], pts)[0]
        if (P[:, 2] <= 0.05).any():
            raise ValueError("desired_pose: a target point is behind the desired camera or closer than 0.05 m")
        xy_star, _ = desired_features(pts, T_cd_o)
        if not cam.in_view(cam.to_pixels(xy_star)).all():
            raise ValueError("desired_pose: the target is not entirely in the image at the desired pose")
        dt = as_float(dt, "dt", low=1e-6, high=10.0, unit="s")  # from 1 us: 1/dt (the render fps) stays finite
        success_tolerance_px = as_float(
            success_tolerance_px, "success_tolerance_px", low=0.0, high=1e4, low_open=True, unit="px"
        )
        # at least MIN_TWIST_LIMIT: a policy divides its twist by the limits, which a subnormal one overflows
        max_linear = as_float(max_linear, "max_linear", low=MIN_TWIST_LIMIT, high=1e3, unit="m/s")
        max_angular = as_float(max_angular, "max_angular", low=MIN_TWIST_LIMIT, high=1e3, unit="rad/s")
        accel = {}
        for name, value, unit in (  # None: the tier's (itself None but on the tiers of a sluggish plant)
            ("max_linear_accel", t.max_linear_accel if max_linear_accel is None else max_linear_accel, "m/s^2"),
            ("max_angular_accel", t.max_angular_accel if max_angular_accel is None else max_angular_accel, "rad/s^2"),
        ):
            accel[name] = None if value is None else as_float(value, name, low=0.0, high=1e6, low_open=True, unit=unit)
        overrides = {
            "pixel_noise": pixel_noise,
            "depth_bias": depth_bias,
            "depth_scale": depth_scale,
            "depth_noise": depth_noise,
            "intrinsics_error": intrinsics_error,
            "action_latency": action_latency,
            "feature_dropout": feature_dropout,
            "distortion": distortion,
            "occluder": occluder,
            "outliers": outliers,
            "measured_z_star": measured_z_star,
        }
        noise = Noise(**{k: (getattr(t.noise, k) if v is None else v) for k, v in overrides.items()})
        return cls(
            camera=cam,
            object_points=pts,
            T_cd_o=T_cd_o,
            dt=float(dt),
            max_linear=max_linear,
            max_angular=max_angular,
            success_tolerance_px=float(success_tolerance_px),
            tier=t,
            noise=noise,
            margin_px=5.0,
            z_min=0.05,
            z_max=5.0,
            reward_weights=RewardWeights(success_bonus, failure_penalty, action_cost),
            terminate_on_success=bool(terminate_on_success),
            **accel,
        )

    @property
    def n_points(self) -> int:
        return self.object_points.shape[0]

    @property
    def layout(self) -> ObservationLayout:
        """The layout of the flat observation."""
        return ObservationLayout(self.n_points)

    @property
    def obs_dim(self) -> int:
        return self.layout.dim

    @property
    def xy_bound(self) -> float:
        """Bound on |x|, |y| of the observation: twice the image's extent in normalized units."""
        c = self.camera
        return 2.0 * max(c.width, c.height) / min(c.fx, c.fy)

    def obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """float32 (low, high) of the flat observation space."""
        return self.layout.bounds(self.xy_bound, self.z_max)

    @property
    def limits(self) -> np.ndarray:
        """(6,) twist per unit action: (max_linear x3, max_angular x3)."""
        return np.r_[np.full(3, self.max_linear), np.full(3, self.max_angular)]

    @property
    def accel_limits(self) -> np.ndarray:
        """(6,) the largest rate of change of each twist axis (m/s^2 x3, rad/s^2 x3), inf where unlimited."""
        lin = math.inf if self.max_linear_accel is None else self.max_linear_accel
        ang = math.inf if self.max_angular_accel is None else self.max_angular_accel
        return np.r_[np.full(3, lin), np.full(3, ang)]


@dataclass(frozen=True)
class TrueState:
    """The privileged true state of B episodes, for analysis and rendering (never observed).

    Attributes:
        T_w_c: (B, 4, 4) camera poses in the world (the world is the camera's frame at the start).
        T_w_o: (B, 4, 4) target poses in the world.
        T_c_o: (B, 4, 4) target poses in the camera frames.
        initial_T_c_o: (B, 4, 4) the target poses in the camera frames at the episodes' starts.
        T_cd_o: (4, 4) the target pose in the desired camera frame.
        object_points: (N, 3) the target points in the target frame, m.
        points_c: (B, N, 3) the target points in the camera frames, m.
        uv: (B, N, 2) true pixels of the points; a point at Z <= 1e-9 is put at (-1e9, -1e9).
        uv_star: (N, 2) desired pixels.
        step: (B,) steps since each episode's start.
    """

    T_w_c: np.ndarray
    T_w_o: np.ndarray
    T_c_o: np.ndarray
    initial_T_c_o: np.ndarray
    T_cd_o: np.ndarray
    object_points: np.ndarray
    points_c: np.ndarray
    uv: np.ndarray
    uv_star: np.ndarray
    step: np.ndarray


class ServoCore:
    """B episodes of the servo task (see the module docstring)."""

    def __init__(self, config: TaskConfig, batch: int, plant: Plant | None = None) -> None:
        self.cfg = c = config
        self.B = b = int(batch)
        cam = c.camera
        xy_star, z_star = desired_features(c.object_points, c.T_cd_o)
        self.uv_star = cam.to_pixels(xy_star)
        self.z_star = z_star.copy()
        self.limits = c.limits
        self.layout = c.layout
        # another plant (the MuJoCo arm) has the same methods, and a ``failure`` (B,) of its own reasons
        self.plant = plant or KinematicPlant(b, c.object_points, c.limits, c.dt, c.noise.action_latency, c.accel_limits)
        self.sensor = PointSensor(b, cam, c.noise, self.layout, c.xy_bound, c.z_max, self.uv_star, z_star)
        self.task = ServoTask(
            b, cam, self.uv_star, c.success_tolerance_px, c.z_min, c.z_max, c.reward_weights, c.terminate_on_success
        )
        self.obs = np.zeros((b, self.layout.dim), dtype=np.float32)
        self.initial_T_c_o = np.tile(np.eye(4), (b, 1, 1))
        self._all_rows = np.arange(b, dtype=np.int64)

    # The true poses and the task's outputs, read by the envs' info and by the tests.
    @property
    def T_w_c(self) -> np.ndarray:
        return self.plant.T_w_c

    @property
    def T_w_o(self) -> np.ndarray:
        return self.plant.T_w_o

    @property
    def step_count(self) -> np.ndarray:
        return self.plant.step_count

    # ------------------------------------------------------------------------------------------
    def reset_rows(self, rows: np.ndarray, rngs: list[np.random.Generator], options: dict | None = None) -> None:
        """Start new episodes in ``rows``, drawing each from its generator in ``rngs`` (same order).

        ``options={"T_c_o": T}`` (a (4, 4) pose, or (len(rows), 4, 4)) replaces the tier's draw of the
        initial pose, so that published cases can be replayed; the other draws are unchanged.
        """
        c = self.cfg
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        explicit = None
        if options and options.get("T_c_o") is not None:
            explicit, lead = as_batch(options["T_c_o"], (4, 4), "options['T_c_o']")
            if len(lead) > 1 or explicit.shape[0] not in (1, len(rows)):
                raise ValueError(f"options['T_c_o'] must hold 1 or {len(rows)} poses, got shape {(*lead, 4, 4)}")
            check_poses(explicit, "options['T_c_o']")
            self._check_start(explicit)
        unknown = set(options or ()) - {"T_c_o"}
        if unknown:
            raise ValueError(f"options: unknown keys {sorted(unknown)}; the env takes 'T_c_o'")
        r = np.asarray(rows, dtype=np.int64)
        if len(rngs) != r.size:
            raise ValueError(f"rngs: one generator per row, got {len(rngs)} for {r.size} rows")
        T_c_o = c.tier.sample_poses(rngs, c.camera, c.object_points, c.T_cd_o, c.margin_px)
        if explicit is not None:
            T_c_o = np.broadcast_to(explicit, T_c_o.shape)
        reachable = getattr(self.plant, "reachable", None)
        if reachable is not None:  # a plant with a workspace (the arm) redraws the starts it cannot take

            def draw(g: list[np.random.Generator]) -> np.ndarray:
                return c.tier.sample_poses(g, c.camera, c.object_points, c.T_cd_o, c.margin_px)

            T_c_o = reachable(T_c_o, rngs, explicit is not None, draw)
        # then, per row, one call for the other uniforms and one for the noise stream's seed
        u = np.array([rng.random(MOTION_DRAWS + self.sensor.draws) for rng in rngs]).reshape(r.size, -1)
        seeds = np.array([rng.integers(0, 2**63, dtype=np.uint64) for rng in rngs], dtype=np.uint64)
        self.initial_T_c_o[r] = T_c_o
        self.plant.reset_rows(r, T_c_o, c.tier.motion(u[:, :MOTION_DRAWS]))
        self.sensor.reset_rows(r, u[:, MOTION_DRAWS:], seeds)
        self._observe(r)
        self.task.start_rows(r)

    def _check_start(self, T_c_o: np.ndarray) -> None:
        """Refuse explicit start poses (k, 4, 4) from which the episode would fail at once, with why
        (the task's own failure test, so the two cannot disagree)."""
        P = np.ascontiguousarray(transform_points(T_c_o, self.cfg.object_points))
        k = P.shape[0]
        reason = np.zeros(k, dtype=np.int64)
        self.task.failure_reasons(P, reason)
        if reason.any():
            why = REASONS[int(reason[np.flatnonzero(reason)[0]])].replace("_", " ")
            raise ValueError(
                f"options['T_c_o']: the start fails at once ({why}); choose a pose with the "
                f"target in view, {self.cfg.z_min} to {self.cfg.z_max} m away"
            )

    def _observe(self, rows: np.ndarray) -> None:
        p = self.plant
        points_c = p.camera_points(rows)
        self.task.assess(rows, points_c)
        failure = getattr(p, "failure", None)
        if failure is not None:  # the plant's events (joint limit, contact) where the image gives none
            reason = self.task.reason
            reason[rows] = np.where(reason[rows] == 0, failure[rows], reason[rows])
        measure = getattr(p, "measure", None)  # a plant whose features come from its rendered images
        measured = None if measure is None else measure(rows)
        self.sensor.observe(rows, points_c, p.step_count, p.prev_action, self.obs, measured)

    def step(self, action: np.ndarray, hold: np.ndarray | None = None) -> None:
        """Advance every row by one dt with actions (B, 6) in [-1, 1] (clipped); fills obs and the task's
        reward, terms, success, terminated, reason, pixel_error, depth. ``hold`` (B,) bool, for a plant that
        ``holds`` rows: those rows are neither advanced nor observed (their observation and task state stay).

        Raises:
            ValueError: if the actions have the wrong shape or are not finite.
        """
        a = as_array(action, "action")
        if a.shape != (self.B, 6):
            a = a.reshape(self.B, 6) if a.size == 6 * self.B else a
            if a.shape != (self.B, 6):
                raise ValueError(f"action must have shape ({self.B}, 6) or (6,), got {np.shape(action)}")
        if not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        if hold is not None and not getattr(self.plant, "holds", False):
            raise ValueError(f"hold: {type(self.plant).__name__} cannot hold rows")
        if not (self.plant.advance(a) if hold is None else self.plant.advance(a, hold)):
            raise ValueError("action must be finite")
        rows = self._all_rows if hold is None else self._all_rows[~hold]
        if rows.size:
            self._observe(rows)
        self.task.score(self.plant.prev_action)

    def T_c_o(self) -> np.ndarray:
        """(B, 4, 4) true object poses in the camera frames."""
        return self.plant.T_c_o()

    def true_pixels(self, row: int | None = None) -> np.ndarray:
        """True pixels (N, 2) of row's points, or (B, N, 2) of every row's, for rendering and analysis; a
        point at Z <= 1e-9 is put far outside the image (-1e9, -1e9) rather than made non-finite."""
        T = self.T_c_o() if row is None else self.T_c_o()[row : row + 1]
        uv = self._pixels(transform_points(T, self.cfg.object_points))
        return uv if row is None else uv[0]

    def _pixels(self, P: np.ndarray) -> np.ndarray:
        """True pixels of camera-frame points (..., N, 3); Z <= 1e-9 goes to (-1e9, -1e9)."""
        z = np.where(P[..., 2] > 1e-9, P[..., 2], np.nan)
        cam = self.cfg.camera
        # by hand, not cam.to_pixels: a point near the camera plane lies beyond its +-MAX_XY on purpose
        return np.nan_to_num(P[..., :2] / z[..., None], nan=-1e9) * (cam.fx, cam.fy) + (cam.cx, cam.cy)

    def true_state(self) -> TrueState:
        """A copy of the true state of every row (see TrueState). Its camera-frame points are those the task
        and the sensor see (the plant's ``camera_points``: the same numbers, and a third of the time of a
        numpy transform of T_c_o, which the benchmark's recorder spends at every step)."""
        T_c_o = self.T_c_o()
        P = self.plant.camera_points(self._all_rows).copy()
        return TrueState(
            T_w_c=self.plant.T_w_c.copy(),
            T_w_o=self.plant.T_w_o.copy(),
            T_c_o=T_c_o,
            initial_T_c_o=self.initial_T_c_o.copy(),
            T_cd_o=self.cfg.T_cd_o.copy(),
            object_points=self.cfg.object_points.copy(),
            points_c=P,
            uv=self._pixels(P),
            uv_star=self.uv_star.copy(),
            step=self.plant.step_count.copy(),
        )
