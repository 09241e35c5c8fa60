"""What a training run builds: the training env (the native vector env, a tier mixture, residual, frames,
goals), the model (PPO, recurrent PPO or SAC, with or without HER) and the predictor the benchmark
evaluates (``ibvs_gym.rl.train`` runs them)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3 import PPO, SAC, HerReplayBuffer
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.vec_env import VecEnv, VecFrameStack, VecMonitor, VecNormalize, VecTransposeImage

from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
from ibvs_gym.envs.vector import PointServoVectorEnv
from ibvs_gym.rl.config import TrainConfig
from ibvs_gym.rl.contact import ContactErrorExtractor
from ibvs_gym.rl.features import ErrorGainPolicy, FeatureErrorExtractor
from ibvs_gym.rl.frames import with_frames
from ibvs_gym.rl.goal import GOAL_ENV, GoalErrorExtractor, GoalPredictor, GoalVecEnv
from ibvs_gym.rl.mixture import ConcatVecEnv
from ibvs_gym.rl.pixels import ImagePointsExtractor, PixelPointPolicy
from ibvs_gym.rl.recurrent import ErrorGainRecurrentPolicy, RecurrentPredictor
from ibvs_gym.rl.residual import ResidualPolicy, ResidualVecEnv
from ibvs_gym.rl.sac import ErrorGainSACPolicy
from ibvs_gym.rl.sets import CorrespondenceExtractor, SetGainPolicy

#: The natively batched envs PPO trains on (the arm's and KeypointServo's are imported when asked for: they need
#: mujoco, and KeypointServo OpenCV; KeypointServo trains the set policy, ``rl.sets``, KeypointServoImages the
#: pixel policy, ``rl.pixels``, ImpedanceServo the contact policy, ``rl.contact``).
TRAINABLE = (
    "ibvs_gym/PointServo-v0",
    "ibvs_gym/PointTracking-v0",
    "ibvs_gym/ArmServo-v0",
    "ibvs_gym/EyeToHand-v0",
    "ibvs_gym/KeypointServo-v0",
    "ibvs_gym/KeypointServoImages-v0",
    "ibvs_gym/ImpedanceServo-v0",
)


def vector_env_class(env_id: str) -> type[PointServoVectorEnv]:
    """The native vector env class of a trainable env: its registration's ``vector_entry_point``
    (PointServoGoal-v0's: PointServo's, turned into goals by ``goal.GoalVecEnv``)."""
    if env_id not in (*TRAINABLE, GOAL_ENV):
        raise ValueError(f"env_id must be one of {sorted(TRAINABLE)} (the natively batched envs), got {env_id!r}")
    if env_id == GOAL_ENV:
        return PointServoVectorEnv
    return load_env_creator(gym.spec(env_id).vector_entry_point)  # type: ignore[no-any-return]


def evaluation_env_id(env_id: str) -> str | None:
    """``evaluate``'s env_id for a trained env: None for PointServo and PointTracking (its default picks
    by tier), the id itself for the others."""
    return None if env_id in ("ibvs_gym/PointServo-v0", "ibvs_gym/PointTracking-v0", GOAL_ENV) else env_id


def tracks(env_id: str, tier: str) -> bool:
    """Whether PointServo's ``tier`` is a tracking one, whose episodes never end on success."""
    from ibvs_gym.envs.scenarios import get_tier

    return env_id in ("ibvs_gym/PointServo-v0", GOAL_ENV) and get_tier(tier).tracking


def make_training_env(cfg: TrainConfig) -> VecNormalize:
    """The native vector env (or a mixture of tiers) as an SB3 VecEnv, monitored, residual if asked,
    reward-normalized."""
    cls, h = vector_env_class(cfg.env_id), cfg.hyper
    if cfg.tiers:
        total = sum(cfg.tiers.values())
        counts = [max(1, round(h.n_envs * share / total)) for share in cfg.tiers.values()]
        counts[0] += h.n_envs - sum(counts)  # the first tier takes the rounding
        # a tracking tier of PointServo's mixture trains as the benchmark evaluates it: its episodes never end
        # on success (PointTracking's vector env)
        of = {t: vector_env_class("ibvs_gym/PointTracking-v0") if tracks(cfg.env_id, t) else cls for t in cfg.tiers}
        parts = [
            SB3VecEnvAdapter(of[tier](k, tier=tier, **cfg.env_kwargs))
            for tier, k in zip(cfg.tiers, counts, strict=True)
        ]
        base: VecEnv = ConcatVecEnv(parts)
    else:
        base = SB3VecEnvAdapter(cls(h.n_envs, **cfg.env_kwargs))
    venv: VecEnv = VecMonitor(base)
    if cfg.residual:
        venv = ResidualVecEnv(venv, cfg.residual_scale, cfg.env_kwargs, cfg.residual_base, cfg.residual_gain)
    if cfg.env_id == GOAL_ENV:  # PointServoGoal-v0's goals and sparse reward (the tiers share the camera)
        configs = [cls(1, tier=t, **cfg.env_kwargs).config for t in cfg.tiers] or [cls(1, **cfg.env_kwargs).config]
        cams = {(c.camera.fx, c.camera.fy, c.success_tolerance_px) for c in configs}
        if len(cams) != 1:
            raise ValueError(
                f"tiers: {GOAL_ENV}'s reward needs one camera and tolerance, the tiers have {sorted(cams)}"
            )
        venv = GoalVecEnv(venv, *cams.pop())
    if h.frames > 1:  # after the residual: its IBVS acts on the latest observation, as at evaluation
        venv = VecFrameStack(venv, h.frames, channels_order="last")
    space = venv.observation_space
    if is_image_space(space) and not is_image_space_channels_first(space):  # type: ignore[arg-type]
        # channel-first images, as SB3 would wrap them itself, but under the VecNormalize the checkpoints save
        venv = VecTransposeImage(venv)
    return VecNormalize(venv, norm_obs=False, norm_reward=h.normalize_reward, gamma=h.gamma, clip_reward=10.0)


def learning_rate(p: Any) -> float | Callable[[float], float]:
    """The constant rate, or a linear decay to 0 over SB3's progress_remaining (1 -> 0)."""
    if p.learning_rate_schedule == "constant":
        return p.learning_rate
    lr = p.learning_rate
    return lambda progress_remaining: lr * progress_remaining


def predictor(model: PPO | SAC, cfg: TrainConfig) -> Any:
    """What the benchmark evaluates: the model itself, or IBVS plus the model's residual; the model on its
    stacked frames if it stacks them (``FrameStackPolicy``)."""
    if cfg.env_id == GOAL_ENV:
        return GoalPredictor(model)
    net = RecurrentPredictor(model) if isinstance(model, RecurrentPPO) else with_frames(model, cfg.hyper.frames)
    if not cfg.residual:
        return net
    return ResidualPolicy(net, cfg.residual_scale, cfg.env_kwargs, cfg.residual_base, cfg.residual_gain)


def policy_class(cfg: TrainConfig) -> type[ActorCriticPolicy] | type[ErrorGainSACPolicy] | str:
    """The policy the model is built with: ErrorGainPolicy (ErrorGainSACPolicy for SAC), SB3's
    ``"MlpPolicy"``, SetGainPolicy over KeypointServo's correspondences, or with an LSTM sb3-contrib's
    RecurrentActorCriticPolicy (``mlp``) or ErrorGainRecurrentPolicy (``error_gain``)."""
    if cfg.algo == "recurrent_ppo":
        return ErrorGainRecurrentPolicy if cfg.hyper.policy == "error_gain" else RecurrentActorCriticPolicy
    if cfg.hyper.policy in ("mlp", "contact"):  # contact: SB3's MLP on ContactErrorExtractor (policy_kwargs)
        return "MlpPolicy"
    if cfg.hyper.policy == "set":
        return SetGainPolicy
    if cfg.hyper.policy == "pixels":
        return PixelPointPolicy
    return ErrorGainPolicy if cfg.sac is None else ErrorGainSACPolicy


def pixel_extractor_kwargs(cfg: TrainConfig) -> dict[str, Any]:
    """ImagePointsExtractor's arguments for a pixel-policy run: the target's points, the law's gain (the
    teacher's), the env's twist limits and focal length (from a one-row env of the config)."""
    from ibvs_gym import baselines

    env = vector_env_class(cfg.env_id)(1, **cfg.env_kwargs)
    try:
        c = env.config
    finally:
        env.close()
    assert cfg.imitation is not None  # TrainConfig requires it for the pixel policy
    gain = cfg.imitation.teacher_gain
    gain = float(baselines.get(cfg.imitation.teacher).gain) if gain is None else float(gain)  # type: ignore[arg-type]
    return {
        "n_points": len(c.object_points),
        "gain": gain,
        "max_linear": float(c.max_linear),
        "max_angular": float(c.max_angular),
        "focal": float(min(c.camera.fx, c.camera.fy)),
    }


def policy_kwargs(cfg: TrainConfig) -> dict[str, Any]:
    """The policy's constructor arguments (also rl-zoo3's ``policy_kwargs``, ``ibvs_gym.rl.zoo``)."""
    p = cfg.hyper
    if p.policy == "pixels":
        return {
            "net_arch": list(p.net_arch),
            "log_std_init": p.log_std_init,
            "features_extractor_class": ImagePointsExtractor,
            "features_extractor_kwargs": pixel_extractor_kwargs(cfg),
        }
    lstm = {"lstm_hidden_size": cfg.ppo.lstm_hidden_size, "n_lstm_layers": cfg.ppo.n_lstm_layers}
    return {
        "net_arch": list(p.net_arch),
        "log_std_init": p.log_std_init,
        "features_extractor_class": (
            GoalErrorExtractor
            if cfg.env_id == GOAL_ENV
            else ContactErrorExtractor
            if p.policy == "contact"
            else CorrespondenceExtractor
            if p.policy == "set"
            else FeatureErrorExtractor
        ),
        # frames only where stacked: the single-frame networks' descriptions stay as they were
        "features_extractor_kwargs": {"error_scale": p.error_scale, **({"frames": p.frames} if p.frames > 1 else {})},
        **(lstm if cfg.algo == "recurrent_ppo" else {}),
    }


def build_model(cfg: TrainConfig, seed: int, venv: VecNormalize, tb: str | None) -> PPO | SAC | RecurrentPPO:
    """A new PPO (or SAC, for a config with a sac section) of the configuration on ``venv`` (seeded with ``seed``)."""
    if cfg.sac is not None:
        s = cfg.sac
        return SAC(
            policy_class(cfg),
            venv,
            learning_rate=learning_rate(s),
            buffer_size=s.buffer_size,
            learning_starts=s.learning_starts,
            batch_size=s.batch_size,
            tau=s.tau,
            gamma=s.gamma,
            train_freq=(s.train_freq, "step"),
            gradient_steps=s.gradient_steps,
            ent_coef=f"auto_{s.ent_coef_init}",
            **(
                {
                    "replay_buffer_class": HerReplayBuffer,
                    "replay_buffer_kwargs": {"n_sampled_goal": s.her_goals, "goal_selection_strategy": "future"},
                }
                if s.her_goals
                else {}
            ),
            seed=seed,
            device="cpu",
            tensorboard_log=tb,
            policy_kwargs=policy_kwargs(cfg),
        )
    p = cfg.ppo
    return (RecurrentPPO if cfg.algo == "recurrent_ppo" else PPO)(
        policy_class(cfg),
        venv,
        n_steps=p.n_steps,
        batch_size=p.batch_size,
        n_epochs=p.n_epochs,
        learning_rate=learning_rate(p),
        gamma=p.gamma,
        gae_lambda=p.gae_lambda,
        clip_range=p.clip_range,
        ent_coef=p.ent_coef,
        vf_coef=p.vf_coef,
        max_grad_norm=p.max_grad_norm,
        seed=seed,
        device="cpu",
        tensorboard_log=tb,
        policy_kwargs=policy_kwargs(cfg),
    )
