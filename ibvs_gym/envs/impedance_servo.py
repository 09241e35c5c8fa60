"""ImpedanceServo-v0: servo a probe on the MuJoCo arm to a marked spot from the image, touch, and press.

The arm (``arm.contact_scene``: the UR5e's kinematics on torque motors, gravity from ``qfrc_bias``) carries
the eye-in-hand camera and a probe; the plate on a work block carries a marked spot and four markers
around it (the camera's point features). An inner Cartesian impedance (``arm.impedance``, at 500 Hz) makes
the tool follow a reference; the action moves that reference with a camera twist and sets a push along the
tool's axis. The task: bring the tip onto the spot, make contact, and press with the desired normal force
while holding the position, until the force has stayed within its tolerance for ``hold_time``.

Observation ``Box(42)`` float32: PointServo's blocks for the four points (current x, y, desired x*, y*,
depths Z, desired depths Z*, visibility), the previous action (7), the measured external wrench on the
tool in the tool's frame (force N, torque N m: the F/T sensor's, gravity-compensated, with the tier's
noise), and the desired normal force (N). The desired features are those of the camera when the tip
touches the spot with the probe along the plate's normal.

Action ``Box(-1, 1, (7,))``: the reference's camera twist (v, w) over ``max_linear`` m/s and
``max_angular`` rad/s, and the push, (a + 1) / 2 * ``max_push`` N along the reference's axis.

Reward: minus a bounded cost per step (``impedance_task.STEP_COST`` times the mean of the pixel error, the force
error once touched and the tip's lateral error, each saturating as x / (x + scale), ``REWARD_SCALES``), minus
``action_cost`` times the squared action, plus ``success_bonus`` on success, minus ``failure_penalty`` on a failure.

Episode end (``info["failure_reason"]``): ``force_limit`` (the sensor's force above ``force_limit`` N at any
2 ms step), ``contact_lost`` (no contact for ``LOST_STEPS`` steps after the first), ``joint_limit``,
``collision`` (an arm link in contact), ``out_of_view`` (a point left the image); success when the contact
force has stayed within ``force_tolerance`` of the desired one and the tip within ``position_tolerance``
of the spot for ``hold_time`` s. Tiers: ``TIERS`` (rigid or compliant plate, with or without the
sensors' noise).

``ImpedanceServoVectorEnv`` is its native vector form (``gym.make_vec``): B arms stepped in one compiled
call (``arm.mujoco_direct.contact_substeps``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ibvs_gym._checks import as_array, as_int
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.envs.impedance_task import (
    DESIRED_FORCE,
    OBS_DIM,
    REASONS,
    TIERS,
    WRENCH,
    XY,
    XY_STAR,
    Z_STAR,
    ImpedanceCore,
    ImpedanceTier,
    Z,
    env_options,
    observation_bounds,
    task_arguments,
)
from ibvs_gym.envs.vector import autoreset_mode_of, reseeded, reset_rows, reset_seeds

if TYPE_CHECKING:
    from ibvs_gym.arm.impedance import Impedance


def _spaces() -> tuple[spaces.Box, spaces.Box]:
    lo, hi = observation_bounds()
    return spaces.Box(lo, hi, dtype=np.float32), spaces.Box(-1.0, 1.0, (7,), dtype=np.float32)


def _check_action(action: object, shape: tuple[int, ...]) -> np.ndarray:
    a = as_array(action, "action")
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("action must be finite")
    return a


class ImpedanceServoEnv(gym.Env):
    r"""Vision-impedance control on the MuJoCo arm (see the module docstring for the task).

    ## Arguments

    | Parameter            | Type                  | Default     | Description |
    |----------------------|-----------------------|-------------|-------------|
    | `tier`               | str                   | `"nominal"` | `TIERS`: `"nominal"`, `"noisy"`, `"compliant"`, `"compliant_noisy"` |
    | `camera`             | PinholeCamera \| None | `None`      | the eye camera (default 320 x 240, f = 200 px) |
    | `dt`                 | float                 | `0.02`      | control period, s (a multiple of 2 ms) |
    | `max_linear`         | float                 | `0.05`      | the reference's linear speed at action 1, m/s |
    | `max_angular`        | float                 | `0.5`       | the reference's angular speed at action 1, rad/s |
    | `max_push`           | float                 | `10.0`      | the push at action 1, N |
    | `desired_force`      | float                 | `5.0`       | the normal force to hold, N |
    | `force_tolerance`    | float                 | `1.0`       | success: the force within this of the desired one, N |
    | `position_tolerance` | float                 | `0.002`     | success: the tip within this of the spot, m |
    | `hold_time`          | float                 | `0.5`       | success: both held this long, s |
    | `force_limit`        | float                 | `30.0`      | the safety limit on the force, N |
    | `impedance`          | Impedance \| None     | `None`      | the inner loop's M, D, K (default mass 10 kg, 1000 N/m, inertia 1 kg m^2, 50 N m/rad, critically damped) |
    | `success_bonus`      | float                 | `10.0`      | reward on success |
    | `failure_penalty`    | float                 | `20.0`      | reward subtracted on a failure |
    | `action_cost`        | float                 | `0.001`     | weight of the squared action in the reward |
    | `render_mode`        | str \| None           | `None`      | `"rgb_array"`: an external view of the arm |
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        tier: str = "nominal",
        camera: PinholeCamera | None = None,
        dt: float = 0.02,
        max_linear: float = 0.05,
        max_angular: float = 0.5,
        max_push: float = 10.0,
        desired_force: float = 5.0,
        force_tolerance: float = 1.0,
        position_tolerance: float = 0.002,
        hold_time: float = 0.5,
        force_limit: float = 30.0,
        impedance: Impedance | None = None,
        success_bonus: float = 10.0,
        failure_penalty: float = 20.0,
        action_cost: float = 0.001,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.core = ImpedanceCore(
            1,
            env_options(**task_arguments(locals())),
        )
        self.observation_space, self.action_space = _spaces()
        self._renderer: Any = None
        self._rows = np.zeros(1, dtype=np.int64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.core.reset_rows(self._rows, [self.np_random])
        return self.core.obs[0].copy(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = _check_action(action, (7,))
        self.core.step(a[None], self._rows)
        c = self.core
        return c.obs[0].copy(), float(c.reward[0]), bool(c.terminated[0]), False, self._info()

    def _info(self) -> dict[str, Any]:
        return {k: v[0] for k, v in self.core.infos().items()}

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from ibvs_gym.arm.scene import make_renderer, mujoco

        m, d = self.core.scene.model, self.core.plant.datas[0]
        if self._renderer is None:
            self._renderer = make_renderer(m, 480, 640)
        mujoco.mj_camlight(m, d)
        self._renderer.update_scene(d, camera=self.core.scene.external_camera)
        return np.asarray(self._renderer.render())

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class ImpedanceServoVectorEnv(VectorEnv):
    r"""``num_envs`` ImpedanceServo episodes stepped together (one compiled call a step for every arm).

    Args:
        num_envs: sub-environments (>= 1).
        max_episode_steps: truncation horizon (the registration's, 400); None: never.
        autoreset_mode: NEXT_STEP (gymnasium's default), SAME_STEP (the last observation and info in
            ``info["final_obs"]``, ``info["final_info"]``) or DISABLED (the caller resets with
            ``options={"reset_mask": ...}``; a finished sub-env stepped on is held as it ended).
        the rest: ImpedanceServoEnv's.

    ## Arguments
    ImpedanceServoEnv's (its table) except `render_mode`, and:

    | Parameter           | Type                 | Default                   | Description |
    |---------------------|----------------------|---------------------------|-------------|
    | `num_envs`          | int                  | `1`                       | number of sub-environments (>= 1) |
    | `max_episode_steps` | int \| None          | `400`                     | truncation horizon per episode (the registration's); None: never |
    | `autoreset_mode`    | AutoresetMode \| str | `AutoresetMode.NEXT_STEP` | `NEXT_STEP`, `SAME_STEP` or `DISABLED` |
    """

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = 400,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        *,
        tier: str = "nominal",
        camera: PinholeCamera | None = None,
        dt: float = 0.02,
        max_linear: float = 0.05,
        max_angular: float = 0.5,
        max_push: float = 10.0,
        desired_force: float = 5.0,
        force_tolerance: float = 1.0,
        position_tolerance: float = 0.002,
        hold_time: float = 0.5,
        force_limit: float = 30.0,
        impedance: Impedance | None = None,
        success_bonus: float = 10.0,
        failure_penalty: float = 20.0,
        action_cost: float = 0.001,
    ) -> None:
        self.num_envs = as_int(num_envs, "num_envs", low=1, high=10_000)
        self.max_episode_steps = (
            None if max_episode_steps is None else as_int(max_episode_steps, "max_episode_steps", low=1)
        )
        self.autoreset_mode = autoreset_mode_of(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.core = ImpedanceCore(
            self.num_envs,
            env_options(**task_arguments(locals())),
        )
        self.single_observation_space, self.single_action_space = _spaces()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator] | None = None
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._pending = np.zeros(self.num_envs, dtype=bool)  # NEXT_STEP: reset at the next step
        self._ended = np.zeros(self.num_envs, dtype=bool)  # DISABLED: held until reset
        self._flags = np.zeros((2, self.num_envs), dtype=bool)
        self._started = np.zeros(self.num_envs, dtype=bool)

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        rows, options = reset_rows(options, self._started)
        if options:
            raise ValueError(f"options: unknown keys {sorted(options)} (only 'reset_mask')")
        self._rngs = reseeded(self._rngs, reset_seeds(seed, self.num_envs))
        self._reset_rows(rows)
        self._started[rows] = True
        return self.core.obs.copy(), self._infos()

    def _reset_rows(self, rows: np.ndarray) -> None:
        assert self._rngs is not None
        self.core.reset_rows(rows, [self._rngs[i] for i in rows])
        self._elapsed[rows] = 0
        self._pending[rows] = False
        self._ended[rows] = False

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        a = _check_action(actions, (self.num_envs, 7))
        core = self.core
        restart = np.flatnonzero(self._pending)
        live = np.flatnonzero(~self._pending & ~self._ended)
        if live.size:
            core.step(a, live)
        self._elapsed[live] += 1
        terminated = core.terminated.copy()
        truncated = (
            np.zeros(self.num_envs, dtype=bool) if self.max_episode_steps is None
            else self._elapsed >= self.max_episode_steps
        )  # fmt: skip
        rewards = core.reward.copy()
        if self.autoreset_mode == AutoresetMode.DISABLED:
            held = self._ended.copy()
            terminated[held], truncated[held] = self._flags[:, held]
            rewards[held] = 0.0
            new = (terminated | truncated) & ~self._ended
            self._flags[:, new] = terminated[new], truncated[new]
            self._ended |= new
            return core.obs.copy(), rewards, terminated, truncated, self._infos()
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            if restart.size:
                self._reset_rows(restart)
                rewards[restart], terminated[restart], truncated[restart] = 0.0, False, False
            self._pending = terminated | truncated
            return core.obs.copy(), rewards, terminated, truncated, self._infos()
        done = terminated | truncated
        rows = np.flatnonzero(done)
        infos = self._infos()
        if rows.size:
            final_obs = np.empty(self.num_envs, dtype=object)
            for i in rows:
                final_obs[i] = core.obs[i].copy()
            final_info = {k: v.copy() for k, v in infos.items()}
            self._reset_rows(rows)
            infos = self._infos()
            infos.update({"final_obs": final_obs, "_final_obs": done, "final_info": final_info, "_final_info": done})
        return core.obs.copy(), rewards, terminated, truncated, infos

    def _infos(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        mask = np.ones(self.num_envs, dtype=bool)
        for k, v in self.core.infos().items():
            out[k], out[f"_{k}"] = v, mask
        return out


__all__ = [
    "DESIRED_FORCE",
    "OBS_DIM",
    "REASONS",
    "TIERS",
    "WRENCH",
    "XY",
    "XY_STAR",
    "Z_STAR",
    "ImpedanceServoEnv",
    "ImpedanceServoVectorEnv",
    "ImpedanceTier",
    "Z",
]
