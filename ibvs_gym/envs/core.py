"""The batched servo task shared by the single and the vector environments.

``ServoCore`` holds B independent episodes: the camera and target poses, the per-episode noise
draws, the latency queues and the held observations. ``reset_rows`` draws new episodes for some rows,
each from its own ``np.random.Generator``; ``step`` advances every row with compiled kernels. A
single env is a ServoCore with B = 1, so a vector env's rows and N single envs run the same code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ibvs_gym._checks import as_batch, check_limit, check_object_points
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.envs import _kernels as K
from ibvs_gym.envs.scenarios import MOTION_DRAWS, Noise, Tier, get_tier
from ibvs_gym.geometry import relative_poses, transform_points
from ibvs_gym.sim.kinematic import desired_features, square_target

DEFAULT_T_CD_O = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0.75], [0, 0, 0, 1.0]])


def polygon_target(n_points: int, radius: float = 0.1 * math.sqrt(2)) -> np.ndarray:
    """n points (n, 3) on a circle in the plane z = 0; n = 4 gives ViSP's tutorial square."""
    if isinstance(n_points, bool) or not isinstance(n_points, int | np.integer) or n_points < 4:
        raise ValueError(f"n_points must be an integer >= 4, got {n_points!r}")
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
    success_bonus: float
    failure_penalty: float
    action_cost: float
    terminate_on_success: bool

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
        depth_noise: float | None,
        intrinsics_error: float | None,
        action_latency: int | None,
        feature_dropout: float | None,
        terminate_on_success: bool,
    ) -> TaskConfig:
        cam = PinholeCamera() if camera is None else camera
        if not isinstance(cam, PinholeCamera):
            raise ValueError(f"camera must be a PinholeCamera, got {type(cam).__name__}")
        pts = polygon_target(n_points) if object_points is None else check_object_points(object_points)
        if pts.shape[0] < 4:
            raise ValueError(f"object_points must hold at least 4 points, got {pts.shape[0]}")
        T_cd_o = DEFAULT_T_CD_O.copy() if desired_pose is None else as_batch(desired_pose, (4, 4), "desired_pose")[0][0]
        xy_star, _ = desired_features(pts, T_cd_o)
        if not cam.in_view(cam.to_pixels(xy_star)).all():
            raise ValueError("desired_pose: the target is not entirely in the image at the desired pose")
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0 s, got {dt!r}")
        if not (math.isfinite(success_tolerance_px) and success_tolerance_px > 0):
            raise ValueError(f"success_tolerance_px must be finite and > 0, got {success_tolerance_px!r}")
        t = get_tier(tier)
        overrides = {
            "pixel_noise": pixel_noise,
            "depth_bias": depth_bias,
            "depth_noise": depth_noise,
            "intrinsics_error": intrinsics_error,
            "action_latency": action_latency,
            "feature_dropout": feature_dropout,
        }
        noise = Noise(**{k: (getattr(t.noise, k) if v is None else v) for k, v in overrides.items()})
        return cls(
            camera=cam,
            object_points=pts,
            T_cd_o=T_cd_o,
            dt=float(dt),
            max_linear=check_limit(max_linear, "max_linear"),
            max_angular=check_limit(max_angular, "max_angular"),
            success_tolerance_px=float(success_tolerance_px),
            tier=t,
            noise=noise,
            margin_px=5.0,
            z_min=0.05,
            z_max=5.0,
            success_bonus=10.0,
            failure_penalty=10.0,
            action_cost=0.01,
            terminate_on_success=bool(terminate_on_success),
        )

    @property
    def n_points(self) -> int:
        return self.object_points.shape[0]

    @property
    def obs_dim(self) -> int:
        return 7 * self.n_points + 6

    @property
    def xy_bound(self) -> float:
        """Bound on |x|, |y| of the observation: twice the image's extent in normalized units."""
        c = self.camera
        return 2.0 * max(c.width, c.height) / min(c.fx, c.fy)

    def obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.n_points
        b = self.xy_bound
        low = np.r_[np.full(4 * n, -b), np.zeros(3 * n), -np.ones(6)].astype(np.float32)
        high = np.r_[np.full(4 * n, b), np.full(2 * n, 2 * self.z_max), np.ones(n), np.ones(6)].astype(np.float32)
        return low, high

    @property
    def limits(self) -> np.ndarray:
        """(6,) twist per unit action: (max_linear x3, max_angular x3)."""
        return np.r_[np.full(3, self.max_linear), np.full(3, self.max_angular)]


class ServoCore:
    """B episodes of the servo task (see the module docstring)."""

    def __init__(self, config: TaskConfig, batch: int) -> None:
        self.cfg = c = config
        self.B = b = int(batch)
        n = c.n_points
        cam = c.camera
        self.k_true = np.array([cam.fx, cam.fy, cam.cx, cam.cy])
        xy_star, z_star = desired_features(c.object_points, c.T_cd_o)
        self.uv_star = cam.to_pixels(xy_star)
        self.z_star = z_star.copy()
        self.limits = c.limits
        self.T_w_c = np.tile(np.eye(4), (b, 1, 1))
        self.T_w_o = np.tile(c.T_cd_o, (b, 1, 1))
        self.twist_const = np.zeros((b, 6))
        self.twist_amp = np.zeros((b, 6))
        self.twist_omega = np.zeros(b)
        self.twist_phase = np.zeros(b)
        self.step_count = np.zeros(b, dtype=np.int64)
        self.seed = np.zeros(b, dtype=np.uint64)
        self.k_believed = np.tile(self.k_true, (b, 1))
        self.depth_bias = np.zeros((b, n))
        self.xy_star_obs = np.tile(xy_star, (b, 1, 1))
        self.queue = np.zeros((b, c.noise.action_latency, 6))
        self.prev_action = np.zeros((b, 6))
        self.applied = np.zeros((b, 6))
        self.held_xy = np.zeros((b, n, 2))
        self.held_z = np.zeros((b, n))
        self.visible = np.ones((b, n))
        self.prev_error = np.zeros(b)
        self.obs = np.zeros((b, c.obs_dim), dtype=np.float32)
        self.pixel_error = np.zeros(b)
        self.pixel_error_max = np.zeros(b)
        self.depth = np.zeros(b)
        self.reason = np.zeros(b, dtype=np.int64)
        self.terms = np.zeros((b, len(K.TERMS)))
        self.reward = np.zeros(b)
        self.success = np.zeros(b, dtype=bool)
        self.terminated = np.zeros(b, dtype=bool)
        self.initial_T_c_o = np.tile(np.eye(4), (b, 1, 1))
        self._all_rows = np.arange(b, dtype=np.int64)

    # ------------------------------------------------------------------------------------------
    def reset_rows(self, rows: np.ndarray, rngs: list[np.random.Generator], options: dict | None = None) -> None:
        """Start new episodes in ``rows``, drawing each from its generator in ``rngs`` (same order).

        ``options={"T_c_o": T}`` (a (4, 4) pose, or (len(rows), 4, 4)) replaces the tier's draw of the
        initial pose, so that published cases can be replayed; the other draws are unchanged.
        """
        c = self.cfg
        n = c.n_points
        explicit = None
        if options and options.get("T_c_o") is not None:
            explicit, _ = as_batch(options["T_c_o"], (4, 4), "options['T_c_o']")
            if explicit.shape[0] not in (1, len(rows)):
                raise ValueError(f"options['T_c_o'] must hold 1 or {len(rows)} poses, got {explicit.shape[0]}")
        unknown = set(options or ()) - {"T_c_o"}
        if unknown:
            raise ValueError(f"options: unknown keys {sorted(unknown)}; the env takes 'T_c_o'")
        r = np.asarray(rows, dtype=np.int64)
        if len(rngs) != r.size:
            raise ValueError(f"rngs: one generator per row, got {len(rngs)} for {r.size} rows")
        T_c_o = c.tier.sample_poses(rngs, c.camera, c.object_points, c.T_cd_o, c.margin_px)
        if explicit is not None:
            T_c_o = np.broadcast_to(explicit, T_c_o.shape)
        # then, per row, one call for the other uniforms and one for the noise stream's seed
        u = np.array([rng.random(MOTION_DRAWS + 4 + n) for rng in rngs]).reshape(r.size, -1)
        seeds = np.array([rng.integers(0, 2**63, dtype=np.uint64) for rng in rngs], dtype=np.uint64)
        self.initial_T_c_o[r] = T_c_o
        self.T_w_c[r] = np.eye(4)
        self.T_w_o[r] = T_c_o
        const, amp, omega, phase = c.tier.motion(u[:, :MOTION_DRAWS])
        self.twist_const[r], self.twist_amp[r], self.twist_omega[r], self.twist_phase[r] = const, amp, omega, phase
        e = c.noise.intrinsics_error
        self.k_believed[r] = self.k_true * (1.0 + e * (2 * u[:, MOTION_DRAWS : MOTION_DRAWS + 4] - 1))
        self.depth_bias[r] = c.noise.depth_bias * (2 * u[:, MOTION_DRAWS + 4 :] - 1)
        self.seed[r] = seeds
        kb = self.k_believed[r]
        self.xy_star_obs[r] = (self.uv_star[None] - kb[:, None, 2:]) / kb[:, None, :2]
        self.step_count[r] = 0
        self.queue[r] = 0.0
        self.prev_action[r] = 0.0
        self.visible[r] = 1.0
        self._observe(r)
        self.prev_error[r] = self.pixel_error[r]
        self.terms[r] = 0.0
        self.reward[r] = 0.0
        self.success[r] = (self.reason[r] == K.NONE) & (self.pixel_error_max[r] < c.success_tolerance_px)
        self.terminated[r] = False

    def _observe(self, rows: np.ndarray) -> None:
        c = self.cfg
        nz = c.noise
        K.observe(
            rows, self.T_w_c, self.T_w_o, c.object_points, self.k_true, self.k_believed, self.uv_star,
            self.xy_star_obs, self.z_star, self.seed, self.step_count, self.depth_bias,
            nz.pixel_noise, nz.depth_noise, nz.feature_dropout, self.held_xy, self.held_z, self.visible,
            self.prev_action, float(c.camera.width), float(c.camera.height), c.z_min, c.z_max, c.xy_bound,
            self.obs, self.pixel_error, self.pixel_error_max, self.depth, self.reason,
        )  # fmt: skip

    def step(self, action: np.ndarray) -> None:
        """Advance every row by one dt with actions (B, 6) in [-1, 1] (clipped); fills obs, reward,
        terms, success, terminated, reason, pixel_error, depth.

        Raises:
            ValueError: if the actions have the wrong shape or are not finite.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.B, 6):
            a = a.reshape(self.B, 6) if a.size == 6 * self.B else a
            if a.shape != (self.B, 6):
                raise ValueError(f"action must have shape ({self.B}, 6) or (6,), got {np.shape(action)}")
        if not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        c = self.cfg
        ok = K.advance(
            a, self.queue, self.limits, c.dt, self.T_w_c, self.T_w_o, self.twist_const, self.twist_amp,
            self.twist_omega, self.twist_phase, self.step_count, self.prev_action, self.applied,
        )  # fmt: skip
        if not ok:
            raise ValueError("action must be finite")
        self._observe(self._all_rows)
        K.rewards(
            self.pixel_error, self.pixel_error_max, self.prev_error, self.reason, self.prev_action,
            c.success_tolerance_px, c.success_bonus, c.failure_penalty, c.action_cost, c.terminate_on_success,
            self.terms, self.reward, self.success, self.terminated,
        )  # fmt: skip

    def T_c_o(self) -> np.ndarray:
        """(B, 4, 4) true object poses in the camera frames."""
        return relative_poses(self.T_w_c, self.T_w_o)

    def true_pixels(self, row: int) -> np.ndarray:
        """True pixels (N, 2) of row's points, for rendering and analysis; a point at Z <= 1e-9 is put
        far outside the image (-1e9, -1e9) rather than made non-finite."""
        P = transform_points(self.T_c_o()[row : row + 1], self.cfg.object_points)[0]
        z = np.where(P[:, 2] > 1e-9, P[:, 2], np.nan)
        return self.cfg.camera.to_pixels(np.nan_to_num(P[:, :2] / z[:, None], nan=-1e9))
