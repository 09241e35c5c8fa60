"""ibvs-gym: a Gymnasium benchmark for learned versus analytic visual servoing.

Importing the package registers the environments (namespace ``ibvs_gym``, version ``-v0``); the
math layers (geometry, camera, features, controllers, sim) never import gymnasium themselves.
"""

import os

from gymnasium.envs.registration import register, registry

# render_mode="human" shows frames through gymnasium's HumanRendering, a pygame window. SDL's default
# window surface is an OpenGL texture, whose context clashes with MuJoCo's offscreen EGL context in the
# same process (measured: EGL_BAD_DISPLAY at the first step without a display, BadAccess (GLX) under
# Xvfb, and every later MuJoCo render failing once such a window had been closed). A software window
# surface (SDL's framebuffer acceleration off) keeps the two apart; set the variable to override.
os.environ.setdefault("SDL_FRAMEBUFFER_ACCELERATION", "0")

__version__ = "0.1.0"


def load_policy(name_or_path: str, folder: str | None = None, env=None):  # type: ignore[no-untyped-def]
    """A shipped policy, ready to ``predict`` (residual ones with their base law): by manifest name,
    e.g. ``ibvs_gym.load_policy("ppo_separating_seed0", env=env)``, or by the path of its ``.safetensors``
    file; or the policy of your own training run, by its folder (``runs/PointServo-v0__ppo__0__<time>``:
    its last checkpoint). With ``env``, the env is checked to be one whose observation the policy reads (ValueError
    otherwise: LineServo-v0's observation has PointServo-v0's size, so nothing else would tell); the
    policy's ``env_id`` says where it was trained. Needs the ``rl`` extra (torch, stable-baselines3); see
    ``ibvs_gym.rl.shipped.load_shipped``."""
    from pathlib import Path

    try:
        from ibvs_gym.rl.shipped import check_env, load_shipped
    except ModuleNotFoundError as exc:
        from ibvs_gym._io import missing_extra

        raise missing_extra(exc, "rl", "ibvs_gym.load_policy") from exc

    policy = load_shipped(name_or_path, None if folder is None else Path(folder))
    if env is not None:
        check_env(policy, env)
    return policy


#: The point envs' ids (the kinematic camera observing the target's points).
POINT_ENV_IDS = ("ibvs_gym/PointServo-v0", "ibvs_gym/PointServoGoal-v0", "ibvs_gym/PointTracking-v0")
MAX_EPISODE_STEPS = 250

_ENTRY_POINTS = {
    "ibvs_gym/PointServo-v0": ("PointServoEnv", "PointServoVectorEnv"),
    "ibvs_gym/PointServoGoal-v0": ("PointServoGoalEnv", None),
    "ibvs_gym/PointTracking-v0": ("PointTrackingEnv", "PointTrackingVectorEnv"),
}

#: The MuJoCo envs (``ibvs_gym.envs.arm_servo``; mujoco is imported when one is made).
ARM_ENV_IDS = ("ibvs_gym/ArmServo-v0", "ibvs_gym/EyeToHand-v0", "ibvs_gym/ArmServoPixels-v0")
if "ibvs_gym/ArmServoPixels-v0" not in registry:  # single: SB3's DummyVecEnv batches it
    register(
        id="ibvs_gym/ArmServoPixels-v0",
        entry_point="ibvs_gym.envs.arm_servo:ArmServoPixelsEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )

for _id, (_single, _vector) in _ENTRY_POINTS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point=f"ibvs_gym.envs.point_servo:{_single}",
            vector_entry_point=None if _vector is None else f"ibvs_gym.envs.vector:{_vector}",
            max_episode_steps=MAX_EPISODE_STEPS,
        )

#: The arm's and the features' envs with a native vector form: id -> (module of ibvs_gym.envs, class
#: prefix): the single `{prefix}Env` and the native vector `{prefix}VectorEnv`.
_PAIRED_ENTRY_POINTS = {
    "ibvs_gym/ArmServo-v0": ("arm_servo", "ArmServo"),
    "ibvs_gym/EyeToHand-v0": ("arm_servo", "EyeToHand"),
    "ibvs_gym/LineServo-v0": ("line_servo", "LineServo"),
    "ibvs_gym/EllipseServo-v0": ("ellipse_servo", "EllipseServo"),
    "ibvs_gym/MomentServo-v0": ("moment_servo", "MomentServo"),
    "ibvs_gym/StereoServo-v0": ("stereo_servo", "StereoServo"),
    "ibvs_gym/PhotometricServo-v0": ("photometric_servo", "PhotometricServo"),
    "ibvs_gym/KeypointServo-v0": ("keypoint_servo", "KeypointServo"),
    "ibvs_gym/KeypointServoImages-v0": ("keypoint_servo", "KeypointServoImages"),
}
#: The envs of the other visual features (issue 13): the same task observed through other features.
FEATURE_ENV_IDS = tuple(k for k in _PAIRED_ENTRY_POINTS if k not in ARM_ENV_IDS)
for _id, (_module, _prefix) in _PAIRED_ENTRY_POINTS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point=f"ibvs_gym.envs.{_module}:{_prefix}Env",
            vector_entry_point=f"ibvs_gym.envs.{_module}:{_prefix}VectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
        )

#: The contact envs on the torque-driven arm (``ibvs_gym.envs.impedance_servo``): servo, touch and press.
CONTACT_ENV_IDS = ("ibvs_gym/ImpedanceServo-v0",)
CONTACT_EPISODE_STEPS = 400  # 8 s at 50 Hz
if "ibvs_gym/ImpedanceServo-v0" not in registry:
    register(
        id="ibvs_gym/ImpedanceServo-v0",
        entry_point="ibvs_gym.envs.impedance_servo:ImpedanceServoEnv",
        vector_entry_point="ibvs_gym.envs.impedance_servo:ImpedanceServoVectorEnv",
        max_episode_steps=CONTACT_EPISODE_STEPS,
    )

#: Every registered environment id: the point envs, the MuJoCo arm's, the other features', the contact envs.
ENV_IDS = (*POINT_ENV_IDS, *ARM_ENV_IDS, *FEATURE_ENV_IDS, *CONTACT_ENV_IDS)
