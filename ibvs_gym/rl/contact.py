"""The policy network's input layer for ImpedanceServo-v0 observations (``ppo.policy: contact``).

As for PointServo (``rl.features``), a plain MLP on the raw observation would have to learn the feature error to
pixel precision from normalized coordinates next to forces of a few newtons. This extractor re-expresses the
observation (nothing privileged) at the task's scales: the feature error in pixels, log-scaled and linear; the
depths over the desired ones, less 1; the visibility and the previous action as they are; the force over the
desired force and the torque over the desired force times 0.1 m (the probe's lever is 0.03 m off the axis and
0.18 m long); and the normal force's error over the desired force, log-scaled.
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from ibvs_gym.envs.impedance_task import (
    DESIRED_FORCE,
    N_POINTS,
    OBS_DIM,
    PREV_ACTION,
    VISIBLE,
    WRENCH,
    XY,
    XY_STAR,
    Z_STAR,
    Z,
)

#: The torque's scale: the desired force times this lever, m.
TORQUE_LEVER = 0.1
#: The extractor's output size: the error twice (2 x 8), depths and visibility (4 + 4), the action (7), the wrench
#: (6) and the normal force's error (1).
CONTACT_FEATURES = 2 * 2 * N_POINTS + 2 * N_POINTS + (WRENCH - PREV_ACTION) + 6 + 1


class ContactErrorExtractor(BaseFeaturesExtractor):
    """[log-scaled e, e / 100, Z / Z* - 1, visibility, previous action, f / F_d, tau / (0.1 F_d), log-scaled
    (F_n - F_d) / F_d], e = (s - s*) * ``error_scale`` (px).

    Args:
        observation_space: ImpedanceServo's observation space, Box(42).
        error_scale: normalized-to-pixel factor of the error (about the focal length, px).
    """

    def __init__(self, observation_space: gym.spaces.Box, error_scale: float = 200.0) -> None:
        if observation_space.shape != (OBS_DIM,):
            raise ValueError(f"observation_space: ImpedanceServo's Box({OBS_DIM}), got shape {observation_space.shape}")
        if not error_scale > 0:
            raise ValueError(f"error_scale must be > 0, got {error_scale!r}")
        super().__init__(observation_space, features_dim=CONTACT_FEATURES)
        self.error_scale = float(error_scale)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        e = (obs[:, XY:XY_STAR] - obs[:, XY_STAR:Z]) * self.error_scale
        depth = obs[:, Z:Z_STAR] / obs[:, Z_STAR:VISIBLE].clamp(min=1e-3) - 1.0
        fd = obs[:, DESIRED_FORCE : DESIRED_FORCE + 1].clamp(min=0.1)
        force = obs[:, WRENCH : WRENCH + 3] / fd
        torque = obs[:, WRENCH + 3 : DESIRED_FORCE] / (TORQUE_LEVER * fd)
        normal = (-obs[:, WRENCH + 2 : WRENCH + 3] - fd) / fd  # the plate pushes the tool back along its -z
        return torch.cat(
            [
                torch.sign(e) * torch.log1p(e.abs()),
                e / 100.0,
                depth,
                obs[:, VISIBLE:PREV_ACTION],
                obs[:, PREV_ACTION:WRENCH],
                force,
                torque,
                torch.sign(normal) * torch.log1p(10.0 * normal.abs()),
            ],
            dim=1,
        )


__all__ = ["CONTACT_FEATURES", "TORQUE_LEVER", "ContactErrorExtractor"]
