"""The natively batched vector environment (the SB3 adapter is in ``ibvs_gym.envs.sb3``).

``PointServoVectorEnv`` steps all its sub-environments in one compiled call (no per-env Python loop
on the step path; resets loop over the rows that reset only, each drawing from its own generator).
Sub-env i of ``reset(seed=s)`` is seeded with s + i, as gymnasium's SyncVectorEnv does, so with the
same seeds its rollouts equal those of N single ``PointServoEnv``s exactly.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ibvs_gym._checks import as_array, as_float, as_int
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.envs.core import ServoCore, TaskConfig, TrueState
from ibvs_gym.envs.render import Trails, episode_frame
from ibvs_gym.envs.task import TERMS
from ibvs_gym.plants import REASONS

_REASONS = np.array(REASONS, dtype=object)


def autoreset_mode_of(value: AutoresetMode | str) -> AutoresetMode:
    """A native vector env's ``autoreset_mode``: the enum, its value ("NextStep") or its name ("NEXT_STEP", as
    the error names them)."""
    name = value.upper() if isinstance(value, str) else None
    members = AutoresetMode.__members__
    try:
        return members[name] if name in members else AutoresetMode(value)
    except ValueError:
        raise ValueError(f"autoreset_mode must be NEXT_STEP, SAME_STEP or DISABLED, got {value!r}") from None


def reset_rows(options: dict[str, Any] | None, started: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """A native vector env's reset options: (the rows to reset, the other options). ``options["reset_mask"]``
    (num_envs,) picks the rows (default every one); refused when a row it leaves out has never been reset
    (``started`` (num_envs,) False), which would leave that row without a state."""
    if options is not None and not isinstance(options, dict):
        raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
    options = dict(options or {})
    mask = options.pop("reset_mask", None)
    n = started.shape[0]
    if mask is None:
        return np.arange(n), options
    if np.shape(mask) != (n,):
        raise ValueError(f"options['reset_mask'] must have shape ({n},), got {np.shape(mask)}")
    keep = np.asarray(mask, dtype=bool)
    never = np.flatnonzero(~started & ~keep)
    if never.size:
        raise ValueError(
            f"options['reset_mask']: sub-envs {never[:8].tolist()}{' ...' if never.size > 8 else ''} have never "
            "been reset and would be left without a state; reset every sub-env first (reset() without a mask)"
        )
    return np.flatnonzero(keep), options


def reset_seeds(seed: int | list[int | None] | None, num_envs: int) -> list[int | None]:
    """A native vector env's ``reset(seed=...)`` as one seed per sub-env: an int s gives s, s + 1, ...; a list
    gives its entries (None: keep that sub-env's generator); None keeps them all."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        return [as_int(seed, "seed", low=0) + i for i in range(num_envs)]
    if isinstance(seed, list | tuple):
        seeds = list(seed)
        if len(seeds) != num_envs or not all(
            s is None or (isinstance(s, int | np.integer) and not isinstance(s, bool) and s >= 0) for s in seeds
        ):
            raise ValueError(f"seed must be an int, None or a list of {num_envs} ints or None, got {seed!r:.80}")
        return seeds
    raise TypeError(f"seed must be an int, None or a list of {num_envs} ints, got {type(seed).__name__}")


def reseeded(rngs: list[np.random.Generator] | None, seeds: list[int | None]) -> list[np.random.Generator]:
    """The sub-envs' generators after ``reset_seeds``'s seeds: new ones for the seeded (all of them on the
    first reset, ``rngs`` None), the others kept."""
    if rngs is None:
        return [seeding.np_random(s)[0] for s in seeds]
    return [r if s is None else seeding.np_random(s)[0] for r, s in zip(rngs, seeds, strict=True)]


class PointServoVectorEnv(VectorEnv):
    r"""``num_envs`` PointServo episodes stepped together (see PointServoEnv for the task).

    Args:
        num_envs: number of sub-environments (>= 1).
        max_episode_steps: truncation horizon per episode (the registration's, 250); None: never.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (gymnasium's default: a finished sub-env is reset
            by the next ``step``, whose action for it is ignored) or ``AutoresetMode.SAME_STEP`` (reset
            at once; the last observation and info go to ``info["final_obs"]``, ``info["final_info"]``)
            or ``AutoresetMode.DISABLED`` (never reset by ``step``: the caller resets finished sub-envs
            with ``reset(options={"reset_mask": ...})``; a finished sub-env stepped on is held as it
            ended until it is reset: not simulated, its observation and info as they were, its end
            flags again and reward 0, as the evaluation steps its batches on until their longest
            episode ends; gymnasium's own vector envs refuse to step it. A plant that cannot hold rows
            (no ``holds`` attribute) keeps moving the finished sub-env in its ended episode instead).
        render_mode: None, or ``"rgb_array"``: ``render()`` returns a tuple of every sub-env's frame
            (PointServoEnv's), as gymnasium's SyncVectorEnv does, so that
            ``gymnasium.wrappers.vector.HumanRendering`` shows them as a grid;
            ``ibvs_gym.envs.render.grid(frames)`` tiles them into one image.
        render_scale: size of a frame relative to the camera image.
        **kwargs: every other argument of PointServoEnv.

    ## Arguments
    PointServoEnv's (its table), and:

    | Parameter           | Type                 | Default                   | Description |
    |---------------------|----------------------|---------------------------|-------------|
    | `num_envs`          | int                  | `1`                       | number of sub-environments (>= 1) |
    | `max_episode_steps` | int \| None          | `250`                     | truncation horizon per episode (the registration's); None: never |
    | `autoreset_mode`    | AutoresetMode \| str | `AutoresetMode.NEXT_STEP` | `NEXT_STEP` (gymnasium's default), `SAME_STEP` (the last observation in `info["final_obs"]`) or `DISABLED` (the caller resets with `options={"reset_mask": ...}`) |
    | `tier`              | str \| None          | `None`                    | scenario tier; None: the env's own (`"nominal"`, PointTracking's `"tracking"`) |
    """

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"]}
    _terminate_on_success = True
    _default_tier = "nominal"

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = 250,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        *,
        camera: PinholeCamera | None = None,
        object_points: np.ndarray | None = None,
        n_points: int = 4,
        desired_pose: np.ndarray | None = None,
        dt: float = 0.04,
        max_linear: float = 1.0,
        max_angular: float = math.pi / 2,
        success_tolerance_px: float = 2.0,
        tier: str | None = None,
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
        render_mode: str | None = None,
        render_scale: float = 0.5,
    ) -> None:
        num_envs = as_int(num_envs, "num_envs", low=1, high=100_000)  # ~2 kB of state a sub-env
        if max_episode_steps is not None:
            max_episode_steps = as_int(max_episode_steps, "max_episode_steps", low=1)
        self.autoreset_mode = autoreset_mode_of(autoreset_mode)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = TaskConfig.build(
            camera=camera,
            object_points=object_points,
            n_points=n_points,
            desired_pose=desired_pose,
            dt=dt,
            max_linear=max_linear,
            max_angular=max_angular,
            success_tolerance_px=success_tolerance_px,
            tier=self._default_tier if tier is None else tier,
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
        render_scale = as_float(render_scale, "render_scale", low=0.0, high=4.0, low_open=True)
        if round(min(self.config.camera.width, self.config.camera.height) * render_scale) < 16:
            raise ValueError(f"render_scale: {render_scale!r} makes frames smaller than 16 px")
        self.metadata = {
            **self.metadata,
            "autoreset_mode": self.autoreset_mode,
            "render_fps": round(1.0 / self.config.dt),
        }
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.render_mode, self.render_scale = render_mode, float(render_scale)
        self.core = self._make_core()
        self._trails = None if render_mode is None else Trails(self.num_envs, len(self.config.object_points))
        low, high = self.config.obs_bounds()
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator] | None = None
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._started = np.zeros(self.num_envs, dtype=bool)  # which sub-envs have a state (reset once)
        self._truncated = np.zeros(self.num_envs, dtype=bool)
        self._all = np.arange(self.num_envs, dtype=np.int64)
        # DISABLED autoreset on a plant that holds rows: the sub-envs that ended (and their end flags),
        # held until reset
        self._holds = self.autoreset_mode == AutoresetMode.DISABLED and getattr(self.core.plant, "holds", False)
        self._ended = np.zeros(self.num_envs, dtype=bool)
        self._end_flags = np.zeros((2, self.num_envs), dtype=bool)

    def _make_core(self) -> ServoCore:
        return ServoCore(self.config, self.num_envs)

    def true_state(self) -> TrueState:
        """The privileged true state of every sub-env (poses, true pixels, target geometry).

        For analysis, plots and the benchmark's metrics; it is never part of the observation. Under
        NEXT_STEP autoreset a finished sub-env keeps its last state until the next ``step``.
        """
        return self.core.true_state()

    # ------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all sub-envs, or those in ``options["reset_mask"]``; see the class docstring for seeds.

        ``options["T_c_o"]``: (4, 4) or (num_envs or mask-count, 4, 4) initial object poses.
        """
        rows, options = reset_rows(options, self._started)
        self._rngs = reseeded(self._rngs, reset_seeds(seed, self.num_envs))
        self._reset_rows(rows, options)
        self._started[rows] = True
        self._autoreset[rows] = False
        return self.core.obs.copy(), self._infos(np.ones(self.num_envs, dtype=bool))

    def _reset_rows(self, rows: np.ndarray, options: dict[str, Any] | None = None) -> None:
        assert self._rngs is not None
        self.core.reset_rows(rows, [self._rngs[i] for i in rows], options)
        self._elapsed[rows] = 0
        self._ended[rows] = False
        if self._trails is not None:
            self._trails.clear(rows)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        a = as_array(actions, "actions")
        if a.shape != (self.num_envs, 6):
            raise ValueError(f"actions must have shape ({self.num_envs}, 6), got {a.shape}")
        core = self.core
        if self._trails is not None:
            self._trails.push(core.true_pixels())
        held = self._ended.copy() if self._holds and self._ended.any() else None
        core.step(a, hold=held)
        self._elapsed += 1 if held is None else ~held
        terminated = core.task.terminated.copy()
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            # as gymnasium's TimeLimit: truncated at the horizon even on a terminal step
            truncated = self._elapsed >= self.max_episode_steps
        rewards = core.task.reward.copy()
        if self._holds:
            if held is not None:
                terminated[held], truncated[held] = self._end_flags[:, held]
                rewards[held] = 0.0
            new = (terminated | truncated) & ~self._ended
            self._end_flags[:, new] = terminated[new], truncated[new]
            self._ended |= new
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            rows = np.flatnonzero(self._autoreset)
            if rows.size:
                self._reset_rows(rows)
                rewards[rows] = 0.0
                terminated[rows] = False
                truncated[rows] = False
            self._autoreset = terminated | truncated
        if self.autoreset_mode != AutoresetMode.SAME_STEP:  # NEXT_STEP (reset above) or DISABLED (never)
            return core.obs.copy(), rewards, terminated, truncated, self._infos(np.ones(self.num_envs, dtype=bool))
        # SAME_STEP
        done = terminated | truncated
        infos = self._infos(np.ones(self.num_envs, dtype=bool))
        rows = np.flatnonzero(done)
        if rows.size:
            final_obs = np.empty(self.num_envs, dtype=object)
            for i in rows:  # only the rows that finished
                final_obs[i] = core.obs[i].copy()
            final_info = {k: v.copy() for k, v in self._infos(done).items()}
            self._reset_rows(rows)
            infos = self._infos(np.ones(self.num_envs, dtype=bool))
            infos.update({"final_obs": final_obs, "_final_obs": done, "final_info": final_info, "_final_info": done})
        return core.obs.copy(), rewards, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every sub-env's frame (see PointServoEnv.render), or None without a render_mode."""
        if self._trails is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        return tuple(episode_frame(self.core, i, self._trails, self.render_scale) for i in range(self.num_envs))

    def _infos(self, mask: np.ndarray) -> dict[str, Any]:
        """gymnasium's vector info layout: one array a key, with its ``_key`` mask."""
        c, task = self.core, self.core.task
        values: dict[str, np.ndarray] = {
            "is_success": task.success.copy(),
            "pixel_error": task.pixel_error.copy(),
            "pixel_error_max": task.pixel_error_max.copy(),
            "failure_reason": _REASONS[task.reason],
            "depth": task.depth.copy(),
            "camera_displacement": np.sqrt(np.square(c.T_w_c[:, :3, 3]).sum(axis=1)),  # as the single env's
            "step": c.step_count.copy(),
        }
        for j, name in enumerate(TERMS):
            values[f"reward_{name}"] = task.terms[:, j].copy()
        out: dict[str, Any] = {}
        for k, v in values.items():
            out[k] = v
            out[f"_{k}"] = mask
        return out


class PointTrackingVectorEnv(PointServoVectorEnv):
    """The batched PointTracking (tier ``tracking`` by default; no termination on success).

    ## Arguments
    PointServoVectorEnv's (its table); `tier=None` is `"tracking"` here.
    """

    _terminate_on_success = False
    _default_tier = "tracking"
