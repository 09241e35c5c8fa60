"""The policy network's input layer for PointServo observations.

A plain MLP sees s and s* side by side and must learn their difference to pixel precision from raw
normalized coordinates (a 2 px error is 0.0025 at f = 800 px). This extractor hands it the feature
error e = s - s* directly, as sign(e) log(1 + |e| * error_scale), which is about linear in pixels near
the goal and compresses large errors, next to e itself and the rest of the observation. It only
re-expresses the observation (nothing privileged). Measured: with it the tuned PPO config reaches
100 % nominal success by 0.64 M steps; without it (VecNormalize on the raw observation) PPO stays
below 1 % at 1 M steps, median error 2.8 px.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, MlpExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from ibvs_gym.envs.layout import ObservationLayout


class FeatureErrorExtractor(BaseFeaturesExtractor):
    """[log-scaled e, e / 100 * error_scale, s, s*, depths, desired depths, flags, previous action].

    With ``frames`` > 1 the observation is that many PointServo observations side by side, oldest first
    (SB3's VecFrameStack): each frame is re-expressed so, and the features are every frame's log-scaled
    error, then every frame's scaled error, then every frame's rest, so that the error blocks lead (what
    ErrorGainPolicy zeroes) and the latest frame's scaled error ends them.

    Args:
        observation_space: the PointServo observation space, Box(7n + 6), or ``frames`` of them stacked.
        error_scale: normalized-to-pixel factor of the error (about the focal length, px).
        frames: how many observations the space stacks.
    """

    def __init__(self, observation_space: gym.spaces.Box, error_scale: float = 800.0, frames: int = 1) -> None:
        dim = int(np.prod(observation_space.shape))
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1 or dim % frames:
            raise ValueError(
                f"frames must be an integer >= 1 that divides the observation's {dim} entries, got {frames!r}"
            )
        layout = ObservationLayout.from_dim(dim // frames, "observation_space")
        n = layout.n
        super().__init__(observation_space, features_dim=frames * (11 * n + 6))
        self.n, self.frames, self.frame_dim = n, frames, layout.dim
        self._s, self._s_star = layout.slice("xy"), layout.slice("xy_star")
        self._rest = slice(layout.slice("z").start, layout.dim)  # depths, desired depths, flags, action
        if self._s_star.start != self._s.stop or self._rest.start != self._s_star.stop:
            raise ValueError("observation_space: FeatureErrorExtractor needs the blocks xy, xy_star, then the rest")
        self.error_scale = float(error_scale)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        obs = observations.reshape(observations.shape[0], self.frames, self.frame_dim)
        s, s_star = obs[..., self._s], obs[..., self._s_star]
        e = (s - s_star) * self.error_scale
        log_e = torch.sign(e) * torch.log1p(e.abs())
        # with one frame: [log e, e / 100, s, s*, rest], the order the shipped networks were trained on
        flat = functools.partial(torch.flatten, start_dim=1)
        rest = torch.cat([s, s_star, obs[..., self._rest]], dim=2)
        return torch.cat([flat(log_e), flat(e / 100.0), flat(rest)], dim=1)


class _PairedExtractor(MlpExtractor):
    """SB3's MlpExtractor whose actor also runs on the features with the error zeroed: the actor latent
    is [h(features), h(features at e = 0)], so that the action head can take their difference."""

    def __init__(self, n2: int, *args: Any, frames: int = 1, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.n2, self.frames = n2, frames
        self.hidden_dim_pi = self.latent_dim_pi
        self.latent_dim_pi = 2 * self.latent_dim_pi + 1

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        h0 = self.policy_net(at_goal(features, self.n2, self.frames))
        return torch.cat([self.policy_net(features), h0, worst_pixel_error(features, self.n2, self.frames)], dim=1)


def at_goal(features: torch.Tensor, n2: int, frames: int) -> torch.Tensor:
    """FeatureErrorExtractor's ``features`` with both error blocks of every frame zeroed (``n2`` = 2n)."""
    out = features.clone()
    out[:, : 2 * frames * n2] = 0.0
    return out


def worst_pixel_error(features: torch.Tensor, n2: int, frames: int) -> torch.Tensor:
    """(B, 1): the largest pixel distance of a point to its goal in the latest frame, from
    FeatureErrorExtractor's second block (e * error_scale / 100, the latest frame last)."""
    errors = frames * n2  # the entries of one error block over every frame
    e_px = 100.0 * features[:, 2 * errors - n2 : 2 * errors].reshape(features.shape[0], -1, 2)
    return e_px.norm(dim=-1).max(dim=1, keepdim=True).values


#: Exploration of ErrorGainPolicy: the std is scaled by w / (w + NOISE_PX) + NOISE_FLOOR, w the largest
#: pixel error of a point (0.19 at 2 px, 0.02 at the goal, 0.93 at 150 px).
NOISE_PX = 10.0
NOISE_FLOOR = 0.02


class ErrorGainPolicy(ActorCriticPolicy):
    """An actor-critic whose mean action is f(obs) - f(obs with e = 0), f an MLP with a linear head,
    and whose exploration noise shrinks as the features near their goal.

    Why: with a free mean a(obs) the deterministic policy settles where a(obs) = 0, a few pixels from
    the goal, at a spot that moves from one checkpoint to the next (measured: every validation episode
    of a seed ended at the same 3.74 px, another seed's at 1.56 px, so success flipped between 3 % and
    98 %). Here e = 0 gives a = 0 exactly, as for IBVS's -lambda L^+ e, while f stays a free MLP.
    And a fixed std of about 0.2 (0.2 m/s) jitters the camera by ~10 px a step, five times the success
    tolerance, so near the goal the noise is scaled down with the error (a Gaussian policy with a
    state-dependent std; PPO's log-probabilities and entropy use it as is). The critic is unchanged.
    Needs FeatureErrorExtractor.
    """

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = paired_extractor(self, self.features_dim)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        gain_heads(self, ("action_net",))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Distribution:
        ext = self.mlp_extractor
        assert isinstance(ext, _PairedExtractor) and isinstance(self.action_dist, DiagGaussianDistribution)
        k = ext.hidden_dim_pi
        h, h0, worst = latent_pi[:, :k], latent_pi[:, k : 2 * k], latent_pi[:, 2 * k :]
        mean = self.action_net(h) - self.action_net(h0)  # the bias cancels: a = W (h - h0)
        return self.action_dist.proba_distribution(mean, near_goal_log_std(self.log_std, worst))


def paired_extractor(policy: Any, input_dim: int) -> _PairedExtractor:
    """The error-gain policies' MLPs (``policy``'s net_arch and activation) on ``input_dim`` features whose
    leading blocks are FeatureErrorExtractor's errors (ErrorGainPolicy's, ErrorGainRecurrentPolicy's)."""
    extractor = policy.features_extractor
    if not isinstance(extractor, FeatureErrorExtractor):
        raise ValueError(f"{type(policy).__name__} needs features_extractor_class=FeatureErrorExtractor")
    return _PairedExtractor(
        2 * extractor.n,
        input_dim,
        net_arch=policy.net_arch,
        activation_fn=policy.activation_fn,
        device=policy.device,
        frames=extractor.frames,
    )


def gain_heads(policy: Any, names: tuple[str, ...]) -> None:
    """Linear heads from the actor's hidden layer to the 6 twist components, set on ``policy`` as ``names``,
    all made first and then (with ``ortho_init``) each orthogonal at gain 0.01 with a zero bias, as SB3 does
    for its action head."""
    ext = policy.mlp_extractor
    assert isinstance(ext, _PairedExtractor)
    heads = [nn.Linear(ext.hidden_dim_pi, 6) for _ in names]
    for name, head in zip(names, heads, strict=True):
        setattr(policy, name, head)
    if policy.ortho_init:
        for head in heads:
            nn.init.orthogonal_(head.weight, gain=0.01)
            nn.init.zeros_(head.bias)


def near_goal_log_std(log_std: torch.Tensor, worst: torch.Tensor) -> torch.Tensor:
    """The exploration's log std, shrunk near the goal: std = exp(log_std) * (w / (w + NOISE_PX) + NOISE_FLOOR),
    w (B, 1) the largest pixel error (ErrorGainPolicy's, the set and the pixel policies')."""
    return log_std + torch.log(worst / (worst + NOISE_PX) + NOISE_FLOOR)


class MeanAndWorstPolicy(ActorCriticPolicy):
    """An actor-critic whose actor latent is [mean action (6), largest pixel error (1)] (the set and the pixel
    policies): the Gaussian at that mean, its std shrunk near the goal (``near_goal_log_std``)."""

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Distribution:
        assert isinstance(self.action_dist, DiagGaussianDistribution)
        mean, worst = latent_pi[:, :6], latent_pi[:, 6:]
        return self.action_dist.proba_distribution(mean, near_goal_log_std(self.log_std, worst))
