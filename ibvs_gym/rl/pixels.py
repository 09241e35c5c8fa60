"""A policy learned from pixels (KeypointServoImages-v0): a learned front end under the analytic IBVS law.

KeypointServoImages-v0 observes two gray images, the current view and the desired one (channel-first as SB3
hands them on, ``(2, H, W)``). ``PixelPointPolicy`` reads each with one convolutional network f (the same
weights for both: a Siamese front end), which returns the target's n points as the camera sees them, their
normalized coordinates (x, y) and log depth; the twist is then the IBVS law of the mean interaction matrix
on what f found,

    v = -lambda (1/2 (L(f(I)) + L(f(I*))))^+ (s(f(I)) - s(f(I*))),

through the analytic policies' action scaling (into [-1, 1] by one common factor): PointServo's ``IBVS
mean`` (``policies.points.IBVSPolicy``, interaction "mean") on estimated features in place of the true ones
(``tests/test_pixels.py`` checks the two agree on the same features). When the current image is the desired
one the twist is exactly 0. lambda = exp(log_gain), a parameter started at ``gain`` (PPO may move it).

How f learns (``rl.imitation``, DAgger with a privileged teacher): the env knows where the target's points
are (``KeypointServoImagesVectorEnv.true_points``, never in the observation); f is fitted to them (a Huber
loss on the pixel error, ``focal`` px a normalized unit, and a squared error on log depth), on the images of
rollouts that the teacher (a PointServo law on the true features, ``point_observation``) and, round by round,
the student itself drive. The student is asymmetric in the sense of Pinto et al. ("Asymmetric actor critic
for image-based robot learning", RSS 2018): the teacher sees the privileged state, the student pixels only.

Why this structure and not a free CNN policy: SB3's CnnPolicy trained with PPO on ArmServoPixels-v0 reached
0 % in 100 k steps (docs/training.md), and a network that outputs the twist must learn (L^T L)^-1 as well
as where the points are; here it learns only the second, a regression with a label at every image, and the
law (which the analytic baselines share) does the rest. What it cannot do: f learns this scene's points
(one texture); a texture unseen in training needs a front end that matches the two images (the keypoint
env's), which is what this env family's correspondence variant is for.

f: a 2 x 2 average pooling, two coordinate channels (CoordConv, Liu et al. 2018: position is what is
regressed), convolutions of ``channels`` (5 x 5 then 3 x 3, stride 2, ReLU), a hidden layer of ``hidden``
units and a linear layer to 3 n outputs. The critic is an MLP (``net_arch``) on the 6 n estimated features, its
gradient stopped there (the value's regression does not move f).
"""

from __future__ import annotations

import itertools
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from ibvs_gym.rl.features import MeanAndWorstPolicy
from ibvs_gym.rl.sets import interaction_rows

#: f's convolutions' channels by default: 2.5 times the training throughput of (32, 64, 64, 64) on this CPU
#: (1,127 against 456 images/s in batches of 128, one thread).
CHANNELS = (16, 32, 64, 64)
#: The depth loss's weight against the pixel loss (log depth: 0.1 is a 10 % depth error, worth a 1 px one).
DEPTH_WEIGHT = 100.0


def conv_sizes(height: int, width: int, channels: list[int]) -> tuple[int, int]:
    """The (height, width) of f's last feature map for images of that size (after the pooling)."""
    h, w = height // 2, width // 2
    for i, _ in enumerate(channels):
        k = 5 if i == 0 else 3
        h, w = (h + 2 * (k // 2) - k) // 2 + 1, (w + 2 * (k // 2) - k) // 2 + 1
    return h, w


class PointsNetwork(nn.Module):
    """f: one gray image (B, 1, H, W) in [0, 1] to (B, n, 3), each point's x, y (normalized) and log Z."""

    def __init__(self, n_points: int, height: int, width: int, channels: list[int], hidden: int) -> None:
        super().__init__()
        self.n = n_points
        layers: list[nn.Module] = [nn.AvgPool2d(2)]
        self.pool = layers[0]
        convs: list[nn.Module] = []
        for i, (a, b) in enumerate(itertools.pairwise([3, *channels])):
            k = 5 if i == 0 else 3
            convs += [nn.Conv2d(a, b, k, stride=2, padding=k // 2), nn.ReLU()]
        self.convs = nn.Sequential(*convs, nn.Flatten())
        h, w = conv_sizes(height, width, channels)
        self.head = nn.Sequential(nn.Linear(channels[-1] * h * w, hidden), nn.ReLU(), nn.Linear(hidden, 3 * n_points))
        ys, xs = torch.meshgrid(
            torch.linspace(-1.0, 1.0, height // 2), torch.linspace(-1.0, 1.0, width // 2), indexing="ij"
        )
        self.register_buffer("coords", torch.stack([xs, ys])[None], persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = self.pool(images) - 0.5
        x = torch.cat([x, self.coords.expand(x.shape[0], -1, -1, -1)], dim=1)
        return self.head(self.convs(x)).reshape(-1, self.n, 3)


def points_parameter_count(n_points: int, height: int, width: int, channels: list[int], hidden: int) -> int:
    """f's parameters from its sizes alone (``tests/test_pixels.py`` checks it against the built network)."""
    total = 0
    for i, (a, b) in enumerate(itertools.pairwise([3, *channels])):
        k = 5 if i == 0 else 3
        total += (a * k * k + 1) * b
    h, w = conv_sizes(height, width, channels)
    return total + (channels[-1] * h * w + 1) * hidden + (hidden + 1) * 3 * n_points


class ImagePointsExtractor(BaseFeaturesExtractor):
    """f on the current and the desired image: features (B, 6 n), [x, y, log Z of each current point, then the
    same of each desired point]; the law's constants (gain, twist limits, focal) ride along for the policy.

    Args:
        observation_space: KeypointServoImages-v0's, channel-first (2, H, W) uint8 (SB3's transposition).
        n_points: n, the target's points.
        channels: f's convolutions' output channels.
        hidden: f's hidden layer's width.
        gain: the law's initial lambda, 1/s.
        max_linear: the env's linear twist limit, m/s (the action's unit).
        max_angular: its angular twist limit, rad/s.
        focal: the images' focal length, px (the loss's and the exploration's pixel unit).
    """

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        n_points: int = 4,
        channels: list[int] | None = None,
        hidden: int = 256,
        gain: float = 25.0,
        max_linear: float = 1.0,
        max_angular: float = float(np.pi / 2),
        focal: float = 138.6,
    ) -> None:
        shape = tuple(observation_space.shape)
        if len(shape) != 3 or shape[0] != 2 or observation_space.dtype != np.uint8:
            raise ValueError(
                f"observation_space: ImagePointsExtractor reads a (2, H, W) uint8 image pair, got {observation_space}"
            )
        channels = list(CHANNELS) if channels is None else [int(c) for c in channels]
        if not channels:
            raise ValueError("channels: f needs at least one convolution")
        for name, v in (("gain", gain), ("max_linear", max_linear), ("max_angular", max_angular), ("focal", focal)):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        super().__init__(observation_space, features_dim=6 * int(n_points))
        _, h, w = shape
        self.n, self.focal, self.gain = int(n_points), float(focal), float(gain)
        self.limits = (float(max_linear), float(max_angular))
        self.points = PointsNetwork(self.n, h, w, channels, int(hidden))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        b = observations.shape[0]
        both = self.points(observations.reshape(2 * b, 1, *observations.shape[2:]))  # (2B, n, 3)
        return both.reshape(b, 6 * self.n)


def mean_ibvs(features: torch.Tensor, n: int, log_gain: torch.Tensor, limits: torch.Tensor) -> torch.Tensor:
    """The action (B, 6) of IBVS with the mean interaction matrix on features (B, 6 n) [x, y, log Z of the current
    points, then of the desired ones]: -lambda L_mean^+ (s - s*), per unit of the twist limits, brought into
    [-1, 1] by one common factor (``policies.base``'s scaling)."""
    cur, des = features[:, : 3 * n].reshape(-1, n, 3), features[:, 3 * n :].reshape(-1, n, 3)
    L = 0.5 * (interaction_rows(cur[..., :2], cur[..., 2].exp()) + interaction_rows(des[..., :2], des[..., 2].exp()))
    e = (cur[..., :2] - des[..., :2]).reshape(-1, 2 * n, 1)
    twist = -log_gain.exp() * (torch.linalg.pinv(L.reshape(-1, 2 * n, 6)) @ e).squeeze(-1)
    action = twist / limits
    return action / action.abs().amax(dim=1, keepdim=True).clamp(min=1.0)


class PixelLaw(nn.Module):
    """The actor (the law on f's features, ``mean_ibvs``) and the critic (an MLP on them); ``forward_actor``
    gives [mean (6), worst (1)], worst the largest estimated point error, px."""

    def __init__(self, ext: ImagePointsExtractor, net_arch: list[int], activation: type[nn.Module]) -> None:
        super().__init__()
        self.n, self.focal = ext.n, ext.focal
        self.log_gain = nn.Parameter(torch.tensor([float(np.log(ext.gain))]))
        lin, ang = ext.limits
        self.register_buffer("limits", torch.tensor([lin] * 3 + [ang] * 3), persistent=False)
        layers: list[nn.Module] = []
        for a, b in itertools.pairwise([6 * ext.n, *net_arch]):
            layers += [nn.Linear(a, b), activation()]
        self.critic = nn.Sequential(*layers)
        self.latent_dim_pi, self.latent_dim_vf = 7, net_arch[-1]

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        n = self.n
        mean = mean_ibvs(features, n, self.log_gain, self.limits)
        e = (features[:, : 3 * n].reshape(-1, n, 3) - features[:, 3 * n :].reshape(-1, n, 3))[..., :2]
        worst = (e.norm(dim=-1) * self.focal).amax(dim=1, keepdim=True)
        return torch.cat([mean, worst], dim=1)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        # on f's features but not into f: the value's regression must not move where f puts the points
        return self.critic(features.detach())  # type: ignore[no-any-return]


class PixelPointPolicy(MeanAndWorstPolicy):
    """The actor-critic from the image pair (see the module docstring). Needs ImagePointsExtractor, shared."""

    def _build_mlp_extractor(self) -> None:
        ext = self.features_extractor
        if not isinstance(ext, ImagePointsExtractor):
            raise ValueError("PixelPointPolicy needs features_extractor_class=ImagePointsExtractor")
        if not isinstance(self.net_arch, list) or not self.net_arch:
            raise ValueError(f"net_arch: PixelPointPolicy takes a non-empty list of layer sizes, got {self.net_arch!r}")
        if not self.share_features_extractor:
            raise ValueError("share_features_extractor: PixelPointPolicy's critic reads the actor's f")
        self.mlp_extractor = PixelLaw(ext, list(self.net_arch), self.activation_fn)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.action_net = nn.Identity()  # the mean is the law's own output
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def estimated_points(self, obs: torch.Tensor) -> torch.Tensor:
        """f on the current images of raw observations (B, 2, H, W) uint8: (B, n, 3), x, y and log Z."""
        x = preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)
        assert isinstance(x, torch.Tensor)
        ext = self.features_extractor
        assert isinstance(ext, ImagePointsExtractor)
        return ext.points(x[:, :1])  # type: ignore[no-any-return]

    def supervised_loss(self, obs: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """f's loss on the current images of ``obs`` against ``labels`` (B, n, 3), the true x, y and Z: a Huber
        loss (1 px) on the pixel error and DEPTH_WEIGHT times the squared error of log Z."""
        ext = self.features_extractor
        assert isinstance(ext, ImagePointsExtractor)
        out = self.estimated_points(obs)
        px = (out[..., :2] - labels[..., :2]) * ext.focal
        depth = out[..., 2] - torch.log(labels[..., 2].clamp(min=1e-3))
        return nn.functional.huber_loss(px, torch.zeros_like(px), delta=1.0) + DEPTH_WEIGHT * (depth**2).mean()


def pixel_parameter_count(observation_shape: tuple[int, ...], kwargs: dict[str, Any], net_arch: list[int]) -> int:
    """A PixelPointPolicy's parameters (f, the gain, the critic, the value head and log_std) from its sizes alone."""
    _, h, w = observation_shape
    n = int(kwargs.get("n_points", 4))
    channels = [int(c) for c in kwargs.get("channels", CHANNELS)]
    f = points_parameter_count(n, h, w, channels, int(kwargs.get("hidden", 256)))
    critic = sum((a + 1) * b for a, b in itertools.pairwise([6 * n, *net_arch]))
    return f + 1 + critic + (net_arch[-1] + 1) + 6


__all__ = [
    "CHANNELS",
    "ImagePointsExtractor",
    "PixelLaw",
    "PixelPointPolicy",
    "PointsNetwork",
    "mean_ibvs",
    "pixel_parameter_count",
    "points_parameter_count",
]
