"""The single (unbatched) point-feature servo environments."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ibvs_gym._checks import as_array, as_float, as_int
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.envs import render
from ibvs_gym.envs.core import ServoCore, TaskConfig, TrueState
from ibvs_gym.envs.task import TERMS
from ibvs_gym.plants import REASONS


def _info(core: ServoCore, i: int) -> dict[str, Any]:
    """The info dict of row i: success, errors, failure reason, reward terms and geometry."""
    task, plant = core.task, core.plant
    x, y, z = plant.T_w_c[i, :3, 3].tolist()
    info: dict[str, Any] = {
        "is_success": bool(task.success[i]),
        "pixel_error": float(task.pixel_error[i]),
        "pixel_error_max": float(task.pixel_error_max[i]),
        "failure_reason": REASONS[task.reason[i]],
        "depth": float(task.depth[i]),
        # the vector env's formula, in the same order of operations: the two agree bitwise
        "camera_displacement": math.sqrt(x * x + y * y + z * z),
        "step": int(plant.step_count[i]),
    }
    for j, name in enumerate(TERMS):
        info[f"reward_{name}"] = float(task.terms[i, j])
    return info


class PointServoEnv(gym.Env):
    r"""Servo a free-flying camera so that n target points reach their desired image positions.

    ## Description
    A pinhole camera (640x480, f = 800 px by default) looks at a planar target of n points (ViSP's
    tutorial square by default: (+-0.1, +-0.1, 0) m) and must reach the view it has from the desired
    pose (0.75 m in front of the target). The agent commands the camera twist; the camera integrates
    it exactly in its own frame, ``T_w_c <- T_w_c @ se3.exp(twist * dt)``. The observation holds the
    same information an analytic IBVS or PBVS controller uses, so the baselines in
    ``ibvs_gym.policies`` act from it alone.

    ## Action Space
    `Box(-1, 1, (6,), float32)`: the camera twist in the camera frame, per unit of the twist limits.
    Out-of-range actions are clipped to [-1, 1] per axis; non-finite actions raise ValueError.

    | Num | Action                         | Min | Max | Unit                    |
    |-----|--------------------------------|-----|-----|-------------------------|
    | 0   | vx, along the image x axis     | -1  | 1   | max_linear m/s          |
    | 1   | vy, along the image y axis     | -1  | 1   | max_linear m/s          |
    | 2   | vz, along the optical axis     | -1  | 1   | max_linear m/s          |
    | 3   | wx, about the image x axis     | -1  | 1   | max_angular rad/s       |
    | 4   | wy, about the image y axis     | -1  | 1   | max_angular rad/s       |
    | 5   | wz, about the optical axis     | -1  | 1   | max_angular rad/s       |

    ## Observation Space
    `Box(float32)` of size 7 n + 6 with finite bounds (values are clipped into them). Features are
    normalized with the *believed* intrinsics (they differ from the true ones under intrinsics error).

    | Num            | Observation                                             | Min         | Max        | Unit         |
    |----------------|---------------------------------------------------------|-------------|------------|--------------|
    | 0 .. 2n-1      | current features x0, y0, x1, y1, ... (noisy, held when dropped) | -b   | b          | normalized   |
    | 2n .. 4n-1     | desired features x0*, y0*, ...                          | -b          | b          | normalized   |
    | 4n .. 5n-1     | depth estimates of the points (bias and noise applied)  | 0           | 2 z_max    | m            |
    | 5n .. 6n-1     | desired depths Z*                                       | 0           | 2 z_max    | m            |
    | 6n .. 7n-1     | visibility flags (0 when the point dropped out)         | 0           | 1          | -            |
    | 7n .. 7n+5     | previous action (clipped)                               | -1          | 1          | -            |

    b = 2 max(width, height) / min(fx, fy); z_max = 5 m.

    ## Rewards
    The reward is the sum of four terms, each also in `info`:
    - `reward_progress`: log(1 + e_prev) - log(1 + e), e the true mean pixel distance of the points to
      their desired positions (an episode's sum is log((1 + e_0) / (1 + e_T)));
    - `reward_success`: +`success_bonus` (10) on the step that reaches success;
    - `reward_failure`: -`failure_penalty` (10) on the step that fails;
    - `reward_action`: -`action_cost` (0.01) ||a||^2.
    The benchmark's metrics use `info["is_success"]`, `info["pixel_error"]` and the poses, never the reward.

    ## Starting State
    Drawn by the scenario tier (``ibvs_gym.envs.scenarios``: `nominal`, `large_rotation`,
    `fov_critical`, `noisy`, `tracking`), with every point in the image at least 5 px from its border.
    `reset(options={"T_c_o": T})` starts from the object pose T (4, 4) in the camera frame instead.

    ## Episode End
    ### Termination
    - success: the largest true pixel distance of a point to its desired position is below
      `success_tolerance_px` (`info["is_success"]`; not for PointTracking);
    - failure (`info["failure_reason"]`): `behind_camera` (a point at Z <= 0), `too_close`
      (Z < 0.05 m), `too_far` (Z > 5 m) or `out_of_view` (a point leaves the image).
    ### Truncation
    Only by the time limit: `max_episode_steps` of the registration (250 steps, 10 s).

    ## Arguments
    | Parameter              | Type                   | Default        | Description |
    |------------------------|------------------------|----------------|-------------|
    | `render_mode`          | str \| None            | `None`         | `"rgb_array"`: the image plane (desired points green, current red, joined by grey lines; blue trails; step, error, ending) |
    | `camera`               | PinholeCamera \| None  | `None`         | true intrinsics and image size; None: 640x480, f = 800 px, centred |
    | `object_points`        | np.ndarray \| None     | `None`         | (n, 3) target points in its frame, m, n >= 4; None: `n_points` on a circle (4: ViSP's square) |
    | `n_points`             | int                    | `4`            | number of points when `object_points` is None (>= 4) |
    | `desired_pose`         | np.ndarray \| None     | `None`         | T_cd_o (4, 4), the target in the desired camera frame; None: 0.75 m straight ahead |
    | `dt`                   | float                  | `0.04`         | control period, s |
    | `max_linear`           | float                  | `1.0`          | twist per unit action on vx, vy, vz, m/s |
    | `max_angular`          | float                  | `math.pi / 2`  | twist per unit action on wx, wy, wz, rad/s |
    | `success_tolerance_px` | float                  | `2.0`          | success when every point is closer than this to its desired pixel |
    | `tier`                 | str                    | `"nominal"`    | scenario tier: initial poses, default noise, target motion |
    | `pixel_noise`          | float \| None          | `None`         | pixel noise sigma, px; None: the tier's |
    | `depth_bias`           | float \| None          | `None`         | relative depth bias bound per point and episode; None: the tier's |
    | `depth_scale`          | float \| None          | `None`         | relative bound of one depth scale common to all points, per episode; None: the tier's |
    | `depth_noise`          | float \| None          | `None`         | relative per-step depth noise sigma; None: the tier's |
    | `intrinsics_error`     | float \| None          | `None`         | relative error bound of the believed fx, fy, cx, cy; None: the tier's |
    | `action_latency`       | int \| None            | `None`         | steps between an action and its effect; None: the tier's |
    | `feature_dropout`      | float \| None          | `None`         | probability that a point is unobserved at a step; None: the tier's |
    | `distortion`           | float \| None          | `None`         | bound of the true lens's radial distortion k1 (drawn per episode; the observation does not undo it); None: the tier's |
    | `occluder`             | float \| None          | `None`         | radius of a disc crossing the image (a fraction of its width), hiding the points under it in bursts; None: the tier's |
    | `outliers`             | float \| None          | `None`         | probability that a point's pixel at a step is a wrong correspondence (another point's, or clutter); None: the tier's |
    | `measured_z_star`      | bool \| None           | `None`         | the desired depths from the same biased depth sensor instead of exact; None: the tier's |
    | `success_bonus`        | float                  | `10.0`         | reward on the step that reaches success (>= 0) |
    | `failure_penalty`      | float                  | `10.0`         | penalty on the step that fails (>= 0) |
    | `action_cost`          | float                  | `0.01`         | weight c of the action cost -c \|\|a\|\|^2 (>= 0) |
    | `max_linear_accel`     | float \| None          | `None`         | largest change of vx, vy, vz per second, m/s^2 (the twist follows the action at most this fast); None: none |
    | `max_angular_accel`    | float \| None          | `None`         | the same for wx, wy, wz, rad/s^2 |
    | `target_speed`         | float \| None          | `None`         | a tracking tier's target motion scaled (its velocities; 0: static, 1: the tier's); None: the tier's; refused on a static tier |
    | `render_scale`         | float                  | `0.5`          | size of the rendered frame relative to the camera image |

    ## Version History
    - v0: initial release.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        render_mode: str | None = None,
        camera: PinholeCamera | None = None,
        object_points: np.ndarray | None = None,
        n_points: int = 4,
        desired_pose: np.ndarray | None = None,
        dt: float = 0.04,
        max_linear: float = 1.0,
        max_angular: float = math.pi / 2,
        success_tolerance_px: float = 2.0,
        tier: str = "nominal",
        pixel_noise: float | None = None,
        depth_bias: float | None = None,
        depth_scale: float | None = None,
        depth_noise: float | None = None,
        intrinsics_error: float | None = None,
        action_latency: int | None = None,
        feature_dropout: float | None = None,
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
        render_scale: float = 0.5,
    ) -> None:
        self._config = TaskConfig.build(
            camera=camera,
            object_points=object_points,
            n_points=n_points,
            desired_pose=desired_pose,
            dt=dt,
            max_linear=max_linear,
            max_angular=max_angular,
            success_tolerance_px=success_tolerance_px,
            tier=tier,
            pixel_noise=pixel_noise,
            depth_bias=depth_bias,
            depth_scale=depth_scale,
            depth_noise=depth_noise,
            intrinsics_error=intrinsics_error,
            action_latency=action_latency,
            feature_dropout=feature_dropout,
            distortion=distortion,
            occluder=occluder,
            outliers=outliers,
            measured_z_star=measured_z_star,
            terminate_on_success=self._terminate_on_success,
            success_bonus=success_bonus,
            failure_penalty=failure_penalty,
            action_cost=action_cost,
            max_linear_accel=max_linear_accel,
            max_angular_accel=max_angular_accel,
            target_speed=target_speed,
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            human = " ('human': gym.make(..., render_mode='human') adds gymnasium's HumanRendering; needs pygame)"
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
                + (human if render_mode == "human" else "")
            )
        render_scale = as_float(render_scale, "render_scale", low=0.0, high=4.0, low_open=True)
        cam = self._config.camera
        if round(min(cam.width, cam.height) * render_scale) < 16:
            raise ValueError(f"render_scale: {render_scale!r} makes frames smaller than 16 px")
        self.render_mode = render_mode
        self.render_scale = float(render_scale)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._config.dt)}
        self._core = self._make_core()
        low, high = self._config.obs_bounds()
        self.observation_space = self._make_observation_space(low, high)
        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self._trails = render.Trails(1, len(self._config.object_points))
        self._rows = np.zeros(1, dtype=np.int64)
        self._was_reset = False

    _terminate_on_success = True

    def _make_core(self) -> ServoCore:
        return ServoCore(self._config, 1)

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        return spaces.Box(low, high, dtype=np.float32)

    @property
    def config(self) -> TaskConfig:
        """The validated task configuration (camera, target, limits, tier, noise)."""
        return self._config

    @property
    def core(self) -> ServoCore:
        """The batched episode (B = 1): plant, sensor and task. Analysis should use ``true_state()``."""
        return self._core

    def true_state(self) -> TrueState:
        """The privileged true state (poses, true pixels, target geometry), with a batch axis of 1.

        For analysis, plots and the benchmark's metrics; it is never part of the observation.
        """
        return self._core.true_state()

    def _obs(self) -> Any:
        return self._core.obs[0].copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            seed = as_int(seed, "seed", low=0)
        super().reset(seed=seed)
        self._core.reset_rows(self._rows, [self.np_random], options)
        self._was_reset = True
        self._trails.clear(slice(None))
        return self._obs(), _info(self._core, 0)

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if not self._was_reset:
            raise RuntimeError("call reset() before step()")
        a = as_array(action, "action")
        if a.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {a.shape}")
        if self.render_mode is not None:
            self._trails.push(self._core.true_pixels())
        self._core.step(a[None])
        task = self._core.task
        return self._obs(), float(task.reward[0]), bool(task.terminated[0]), False, _info(self._core, 0)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        return render.episode_frame(self._core, 0, self._trails, self.render_scale)


class PointTrackingEnv(PointServoEnv):
    r"""PointServo with a moving target: track it (tier `tracking` by default).

    The target moves along a twist drawn per episode (constant or sinusoidal, seeded; see
    ``ibvs_gym.envs.scenarios``). Episodes never terminate on success: they end by failure or by the
    time limit, and `info["is_success"]` says whether the error is within tolerance at that step.
    Everything else, arguments included, is PointServoEnv's (see its documentation).

    ## Arguments
    PointServoEnv's (its table), and:

    | Parameter | Type | Default      | Description |
    |-----------|------|--------------|-------------|
    | `tier`    | str  | `"tracking"` | scenario tier (`"tracking"`: the target moves; episodes never end on success) |

    ## Version History
    - v0: initial release.
    """

    _terminate_on_success = False

    def __init__(self, *args: Any, tier: str = "tracking", **kwargs: Any) -> None:
        super().__init__(*args, tier=tier, **kwargs)


class PointServoGoalEnv(PointServoEnv):
    r"""PointServo with goal-conditioned Dict observations, for HER.

    ## Observation Space
    `Dict(observation=Box(7n + 6), achieved_goal=Box(2n), desired_goal=Box(2n))`: `observation` is
    PointServo's flat observation, `achieved_goal` the observed features s, `desired_goal` the desired
    features s* (normalized with the believed intrinsics).

    ## Rewards
    Sparse, from the goals alone so that HER can relabel: `compute_reward(achieved, desired, info)`
    is 0 when every point of `achieved` is within `success_tolerance_px` of `desired` (distances
    converted to pixels with the camera's fx, fy) and -1 otherwise; it works on batches. The single
    term is in `info["reward_goal"]`. The goals are what the agent observes (noisy features normalized
    with the believed intrinsics), while `info["is_success"]` is the task's judgement on the true
    pixels: on a noisy tier the two can disagree near the tolerance (the sparse reward is the
    agent's view, `is_success` the benchmark's).

    `gym.make` wraps the env, and gymnasium 1.x wrappers do not forward `compute_reward`: give
    stable-baselines3's `check_env` the unwrapped env, `check_env(gym.make(...).unwrapped)`. HER
    reaches it through its VecEnv's `env_method`, which works on the wrapped env.

    ## Arguments
    PointServoEnv's (its table).

    ## Version History
    - v0: initial release.
    """

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        s, s_star = self._config.layout.slice("xy"), self._config.layout.slice("xy_star")
        return spaces.Dict(
            {
                "observation": spaces.Box(low, high, dtype=np.float32),
                "achieved_goal": spaces.Box(low[s], high[s], dtype=np.float32),
                "desired_goal": spaces.Box(low[s_star], high[s_star], dtype=np.float32),
            }
        )

    def _obs(self) -> dict[str, np.ndarray]:
        flat = self._core.obs[0].copy()
        s, s_star = self._config.layout.slice("xy"), self._config.layout.slice("xy_star")
        return {"observation": flat, "achieved_goal": flat[s].copy(), "desired_goal": flat[s_star].copy()}

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """0 where every point is within tolerance (pixels), else -1; achieved/desired (..., 2n)."""
        a = as_array(achieved_goal, "achieved_goal")
        d = as_array(desired_goal, "desired_goal")
        n2 = 2 * self._config.n_points
        for name, g in (("achieved_goal", a), ("desired_goal", d)):
            if g.ndim < 1 or g.shape[-1] != n2:
                raise ValueError(f"{name} must have shape (..., {n2}), got {g.shape}")
            if not np.isfinite(g).all():
                raise ValueError(f"{name} must be finite")
        if a.shape != d.shape:
            raise ValueError(f"achieved_goal and desired_goal must have the same shape, got {a.shape} and {d.shape}")
        cam = self._config.camera
        with np.errstate(over="ignore"):  # a difference beyond the float range is inf: far, as it should be
            diff = (a - d).reshape((*a.shape[:-1], -1, 2)) * (cam.fx, cam.fy)
            far = np.hypot(diff[..., 0], diff[..., 1]).max(axis=-1) >= self._config.success_tolerance_px
        return np.where(far, -1.0, 0.0)  # not -far: that gives -0.0 on success

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = super().reset(seed=seed, options=options)
        return obs, self._goal_info(info, 0.0)

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = super().step(action)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, self._goal_info(info, reward)

    @staticmethod
    def _goal_info(info: dict[str, Any], reward: float) -> dict[str, Any]:
        out = {k: v for k, v in info.items() if not k.startswith("reward_")}
        out["reward_goal"] = reward
        return out
