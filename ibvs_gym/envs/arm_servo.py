"""The eye-in-hand arm env: PointServo's task, observation and action on a MuJoCo arm."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from ibvs_gym._checks import as_float, as_int
from ibvs_gym.envs.core import ServoCore, TaskConfig
from ibvs_gym.envs.point_servo import PointServoEnv
from ibvs_gym.envs.vector import PointServoVectorEnv
from ibvs_gym.geometry import se3


def check_arm_options(mode: str, substeps: int, damping: float, features: str, ik: str = "dls") -> dict[str, Any]:
    """The arm envs' own arguments as ArmPlant's keyword arguments (it checks ``mode``, ``features``, ``ik``)."""
    return {
        "mode": mode,
        "substeps": as_int(substeps, "substeps", low=1, high=100),
        "damping": as_float(damping, "damping", low=0.0, high=1.0),
        "features": features,
        "ik": ik,
    }


def arm_core(
    config: TaskConfig, batch: int, configuration: str, options: dict[str, Any]
) -> tuple[TaskConfig, ServoCore]:
    """The config (eye-to-hand: with the effector's frame ``T_o_e``) and a ServoCore of B arms."""
    from ibvs_gym.arm.plant import ArmPlant
    from ibvs_gym.arm.scene import T_F_O, build_scene

    if configuration == "eye_to_hand":
        config = dataclasses.replace(config, T_o_e=se3.inverse(T_F_O))
    c = config
    scene = build_scene(c.camera, c.object_points, configuration=configuration)
    plant = ArmPlant(
        batch, scene, c.object_points, c.limits, c.dt, c.noise.action_latency, c.accel_limits, c.T_cd_o, **options
    )
    return config, ServoCore(c, batch, plant=plant)


class ArmServoEnv(PointServoEnv):
    r"""Servo the camera on the flange of a 6-DOF arm (the UR5e's kinematics) to the target on the table.

    The task, the observation, the action (a normalized camera twist in the camera frame), the rewards,
    the tiers and the noise are PointServo-v0's (see its documentation), so that its policies and the
    shipped PPO apply unchanged. What differs is the plant (``ibvs_gym.arm.plant.ArmPlant``): the twist
    moves the arm through the camera's Jacobian (damped least squares, joint speeds of 180 deg/s), in
    MuJoCo physics (position servos, 2 ms steps) or, with `mode="kinematic"`, by integrating the joint
    velocities (no dynamics, faster). The scene (``ibvs_gym/data/mjcf/ur5e_servo.xml``): the arm on a
    0.8 m pedestal, the camera 0.05 m along the flange's axis, the target plate on the table; at the
    desired pose the camera looks straight down from 0.75 m.

    ## Starting State
    The tier's draw of the target pose in the camera frame, reached by inverse kinematics from the
    desired configuration; a draw the arm cannot take (out of reach, beyond a joint range, in contact)
    is redrawn from the episode's generator (counted in ``env.unwrapped.core.plant.redraws``).
    Moving-target tiers (``tracking``) do not apply.

    ## Episode End
    PointServo's, and three failures of the arm (`info["failure_reason"]`): `joint_limit` (a joint
    within 0.01 rad of its range), `singular` (the camera Jacobian's smallest singular value below
    0.01) and `collision` (a contact between the arm, the pedestal, the table and the plate).

    ## Arguments
    PointServoEnv's (its table) except `render_scale`, and:

    | Parameter       | Type        | Default       | Description |
    |-----------------|-------------|---------------|-------------|
    | `render_mode`   | str \| None | `None`        | `"rgb_array"`: an external view of the arm |
    | `mode`          | str         | `"physics"`   | `"physics"` (MuJoCo dynamics) or `"kinematic"` (joint velocities integrated) |
    | `substeps`      | int         | `4`           | Jacobian evaluations per control period |
    | `damping`       | float       | `0.02`        | damping mu of the least-squares joint velocities |
    | `features`      | str         | `"projected"` | `"projected"`: the marker sites, pinhole-projected; `"rendered"`: detected in the rendered image |
    | `ik`            | str         | `"dls"`       | `"dls"` (damped least squares) or `"mink"` (a QP with the joint ranges and speeds as constraints) |
    | `render_width`  | int         | `480`         | the external view's width, px |
    | `render_height` | int         | `360`         | the external view's height, px |

    `ik="dls"` solves damped least squares and scales the joint speeds by a common factor; `ik="mink"`
    solves a QP with the joint ranges and speeds as constraints (``ibvs_gym.arm.ik.MinkIK``, the mink
    package): the arm stops short of a joint range instead of ending the episode there (in physics mode
    the ranges bound the servos' set points, which the lagging joints follow without overshoot; four
    solves a step).

    With `features="rendered"` the pixels are the markers detected in the camera's rendered image
    (``ibvs_gym.arm.detect``, at most 12 markers); one not found (hidden by the arm, out of the image)
    is not observed: its visibility flag is 0 and its last value is held.

    `info` adds `joint_positions` (6,), rad, and with rendered features `features_found` (markers detected).

    ## Version History
    - v0: initial release.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        mode: str = "physics",
        substeps: int = 4,
        damping: float = 0.02,
        features: str = "projected",
        ik: str = "dls",
        render_width: int = 480,
        render_height: int = 360,
        **kwargs: Any,
    ) -> None:
        self._arm = check_arm_options(mode, substeps, damping, features, ik)
        self._render_size = (
            as_int(render_width, "render_width", low=16, high=4096),
            as_int(render_height, "render_height", low=16, high=4096),
        )
        self._renderer: Any = None
        super().__init__(render_mode=render_mode, **kwargs)

    _configuration = "eye_in_hand"

    def _make_core(self) -> ServoCore:
        self._config, core = arm_core(self._config, 1, self._configuration, self._arm)
        return core

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = super().reset(seed=seed, options=options)
        return obs, self._arm_info(info)

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, self._arm_info(info)

    def _arm_info(self, info: dict[str, Any]) -> dict[str, Any]:
        plant = self._core.plant
        info["joint_positions"] = plant.datas[0].qpos.copy()
        if plant.measure is not None:
            info["features_found"] = int(plant.features_found[0])
        return info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return super().render()
        import mujoco

        from ibvs_gym.arm.scene import make_renderer

        plant = self._core.plant
        if self._renderer is None:  # created in the process that renders, on first use
            w, h = self._render_size
            self._renderer = make_renderer(plant.model, h, w)
        mujoco.mj_camlight(plant.model, plant.datas[0])  # the cameras' poses (mj_kinematics leaves them)
        self._renderer.update_scene(plant.datas[0], plant.scene.external_camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._core.plant.close()
        super().close()


class ArmServoPixelsEnv(ArmServoEnv):
    r"""ArmServo-v0 observed through its camera's pixels: for CNN policies.

    ## Observation Space
    `observation="image"` (default): `Box(0, 255, (H, W, 3), uint8)`, channel-last as SB3's
    CnnPolicy expects (it transposes to channel-first itself), the flange camera's view rendered at
    `image_size` = (W, H), default (112, 84): the camera's 4:3 field of view at 84 px high.
    The goal is not in the image: the desired view is the same in every episode (the desired pose is
    the env's), so a policy learns it; an agent that needs it explicitly takes `observation="dict"`:
    `Dict(image=that Box, features=PointServo's flat observation)` (desired features s*, depths and
    the previous action included), for SB3's MultiInputPolicy.

    Everything else (action, rewards, tiers, episode end, arguments) is ArmServo-v0's; `features`
    chooses how the `features` part of the Dict variant and the analytic baselines see the markers.

    ## Arguments
    ArmServoEnv's (its table), and:

    | Parameter     | Type            | Default     | Description |
    |---------------|-----------------|-------------|-------------|
    | `image_size`  | tuple[int, int] | `(112, 84)` | (W, H) of the rendered camera image, px, each in [36, 1024] |
    | `observation` | str             | `"image"`   | `"image"` (the camera's pixels) or `"dict"` (the pixels and the previous action) |

    ## Version History
    - v0: initial release.
    """

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        image_size: tuple[int, int] = (112, 84),
        observation: str = "image",
        **kwargs: Any,
    ) -> None:
        if observation not in ("image", "dict"):
            raise ValueError(f"observation must be 'image' or 'dict', got {observation!r}")
        if not (isinstance(image_size, tuple | list) and len(image_size) == 2):
            raise ValueError(f"image_size must be (width, height), got {image_size!r}")
        self._image = (
            as_int(image_size[0], "image_size", low=36, high=1024),
            as_int(image_size[1], "image_size", low=36, high=1024),
        )
        self._observation = observation
        super().__init__(render_mode, **kwargs)

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        w, h = self._image
        image = spaces.Box(0, 255, (h, w, 3), np.uint8)
        if self._observation == "image":
            return image
        return spaces.Dict({"image": image, "features": spaces.Box(low, high, dtype=np.float32)})

    def _obs(self) -> Any:
        image = self._core.plant.render_eye(0, *self._image).copy()
        if self._observation == "image":
            return image
        return {"image": image, "features": self._core.obs[0].copy()}


class EyeToHandEnv(ArmServoEnv):
    r"""Eye-to-hand: a camera fixed beside the robot watches the target plate carried by the flange.

    Everything is ArmServo-v0's (the tiers draw the plate's pose in the camera frame; the observation
    is PointServo's layout) except:

    - the scene: the plate (its markers) 0.2 m past the flange on a post, the target frame turned by
      pi about the flange's x (``ibvs_gym.arm.scene.T_F_O``); the camera fixed 1.95 m up, 0.55 m in
      front of the robot, looking straight down (``T_W_FIXED_CAMERA``), so that at the desired pose the
      plate faces it 0.75 m below and the tier's depths move it between 0.6 and 1.4 m up; the plate
      touches the table and the pedestal but not the arm's own links (a marker board on a post);
    - the action: the normalized twist (v, w) of the end effector (the flange) in the flange frame, as
      a robot's tool velocity command; the camera does not move. ``config.T_o_e`` (the flange in the
      target frame) is what the eye-to-hand law needs: ``IBVSPolicy.from_env`` reads it (ViSP's
      EYETOHAND_L_cVe_eJe: the features move as s' = -L cVe v_e, so v_e = lambda (L cVe)^+ e).

    About 6 % of the nominal tier's draws are out of reach and are redrawn (``core.plant.redraws``).

    ## Arguments
    ArmServoEnv's (its table).

    ## Version History
    - v0: initial release.
    """

    _configuration = "eye_to_hand"


class ArmServoVectorEnv(PointServoVectorEnv):
    """ArmServo-v0 natively vectorized: one ServoCore of B arms (one MjData each, one model), the same
    per-row code as the single env (so the two agree step for step), autoreset and seeds as
    PointServoVectorEnv's. The arms step one after the other: MuJoCo releases the GIL in ``mj_step``, but
    threads over the arms were measured slower on this machine's two cores (``ArmPlant.advance``), the
    per-substep Python work contending for the GIL.

    Args:
        num_envs, max_episode_steps, autoreset_mode, **kwargs: as PointServoVectorEnv's;
        mode, substeps, damping, features, ik: as ArmServoEnv's.

    ## Arguments
    PointServoVectorEnv's (its table), and:

    | Parameter  | Type  | Default       | Description |
    |------------|-------|---------------|-------------|
    | `mode`     | str   | `"physics"`   | `"physics"` (MuJoCo dynamics) or `"kinematic"` (joint velocities integrated) |
    | `substeps` | int   | `4`           | Jacobian evaluations per control period |
    | `damping`  | float | `0.02`        | damping mu of the least-squares joint velocities |
    | `features` | str   | `"projected"` | `"projected"`: the marker sites, pinhole-projected; `"rendered"`: detected in the rendered image |
    | `ik`       | str   | `"dls"`       | `"dls"` (damped least squares) or `"mink"` (a QP with the joint ranges and speeds as constraints) |
    """

    _configuration = "eye_in_hand"

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = 250,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        *,
        mode: str = "physics",
        substeps: int = 4,
        damping: float = 0.02,
        features: str = "projected",
        ik: str = "dls",
        **kwargs: Any,
    ) -> None:
        self._arm = check_arm_options(mode, substeps, damping, features, ik)
        super().__init__(num_envs, max_episode_steps, autoreset_mode, **kwargs)

    def _make_core(self) -> ServoCore:
        self.config, core = arm_core(self.config, self.num_envs, self._configuration, self._arm)
        return core

    def close(self, **kwargs: Any) -> None:
        self.core.plant.close()
        super().close(**kwargs)


class EyeToHandVectorEnv(ArmServoVectorEnv):
    """EyeToHand-v0 natively vectorized (see ArmServoVectorEnv).

    ## Arguments
    ArmServoVectorEnv's (its table).
    """

    _configuration = "eye_to_hand"


__all__ = ["ArmServoEnv", "ArmServoPixelsEnv", "ArmServoVectorEnv", "EyeToHandEnv", "EyeToHandVectorEnv"]
