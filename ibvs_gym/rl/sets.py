"""A permutation-invariant policy over a keypoint front end's correspondences (KeypointServo-v0).

KeypointServo's observation is a padded set of M correspondences (``envs.keypoint_servo``): which row holds
which match means nothing, and the valid rows vary in number. ``SetGainPolicy`` reads it as a set
(DeepSets, Zaheer et al. 2017): each row i becomes r_i = [x, y, x*, y*, log-scaled e_i, e_i / 100, score,
inlier], e_i = (x - x*, y - y*) * error_scale (about pixels); an MLP phi embeds it; the context c is the
masked mean of the embeddings over the valid rows with the valid fraction and the depth prior. The twist is
a weighted IBVS law plus a learned gain on each row's error,

    v = -lambda(c) (sum_i w_i L_i^T L_i + RIDGE I)^-1 sum_i w_i L_i^T (s_i - s_i*)  +  sum_i m_i G_i e_i / sum_i m_i,

with w_i = m_i sigmoid(.) a learned weight of each valid row (m_i its valid flag; the inlier flag and the
score enter it, so a row can be given none), L_i a learned blend of the current and the desired point's
interaction matrix at the depth prior (computed from the observation, nothing privileged), and G_i a 6 x 2
matrix, both from an MLP on [phi_i, c]; the twist then goes through the analytic policies' action scaling
(into [-1, 1] by one common factor). With w the inlier flags, G = 0 and the blend at 0 it is
KeypointIBVSPolicy's law (``weighted_ibvs``; tests/test_sets.py checks it against the law written there).
Why the structure: a free DeepSets gain a = sum_i G_i e_i must learn IBVS's (L^T L)^-1 from the pooled
embeddings: cloning KeypointIBVSPolicy (gain 2) from 2,048 labelled observations of 32 nominal episodes
(150 epochs of Adam, batches of 128), the free form fitted them to a relative squared error of 0.34 and
1.49 on 512 observations of other episodes, the structured one to 0.08 and 0.51 (a probe, not a test).
At the goal (every error 0) the action is exactly 0, as ``ErrorGainPolicy``'s; the exploration noise
shrinks with the largest inlier's pixel error as there. The critic is an MLP on [c, the masked mean of phi
over the inliers]. Shuffling the rows, or changing what the padding rows hold, changes nothing
(``tests/test_sets.py``).

``net_arch`` (a list) sizes phi, the rows' MLP and the critic alike.
"""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from ibvs_gym.rl.features import MeanAndWorstPolicy

#: A row's entries in the observation (``envs.keypoint_servo.ROW``) and the inputs phi reads of it.
ROW_ENTRIES = 7
ROW_INPUTS = 10


def set_size(dim: int, what: str = "observation_space") -> int:
    """M, the rows of a KeypointServo observation of ``dim`` = 7 M + 2 entries.

    Raises:
        ValueError: naming ``what`` if ``dim`` is no such size.
    """
    if dim < 7 * 4 + 2 or (dim - 2) % ROW_ENTRIES:
        raise ValueError(f"{what}: a KeypointServo observation has 7 M + 2 entries (M >= 4), got {dim}")
    return (dim - 2) // ROW_ENTRIES


class CorrespondenceExtractor(BaseFeaturesExtractor):
    """The observation as it is (B, 7 M + 2), its size checked; ``SetGainPolicy`` reads its rows.

    Args:
        observation_space: KeypointServo-v0's, Box(7 M + 2).
        error_scale: normalized-to-pixel factor of the errors (about the focal length, px).
    """

    def __init__(self, observation_space: gym.spaces.Box, error_scale: float = 138.6) -> None:
        dim = int(np.prod(observation_space.shape))
        self.m = set_size(dim)
        if not np.isfinite(error_scale) or error_scale <= 0:
            raise ValueError(f"error_scale must be a finite number > 0, got {error_scale!r}")
        super().__init__(observation_space, features_dim=dim)
        self.error_scale = float(error_scale)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return observations.reshape(observations.shape[0], -1)


def _mlp(sizes: list[int], activation: type[nn.Module]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), activation()]
    return nn.Sequential(*layers)


def interaction_rows(xy: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """(..., 2, 6): the point interaction matrix of normalized points xy (..., 2) at depths z (...)."""
    x, y, inv = xy[..., 0], xy[..., 1], 1.0 / z
    zero = torch.zeros_like(x)
    row_x = torch.stack([-inv + zero, zero, x * inv, x * y, -(1 + x * x), y], dim=-1)
    row_y = torch.stack([zero, -inv + zero, y * inv, 1 + y * y, -x * y, -x], dim=-1)
    return torch.stack([row_x, row_y], dim=-2)


#: The weighted IBVS term's regularisation of sum w_i L_i^T L_i, whose smallest eigenvalue is a few 1e-3 for a
#: dozen points across the image (1e-4 moved the twist by 2.5 %): it only keeps a row set of no weight solvable.
RIDGE = 1e-6


def weighted_ibvs(rows: torch.Tensor, z: torch.Tensor, w: torch.Tensor, blend: torch.Tensor, lam: torch.Tensor):
    """-lam (sum_i w_i L_i^T L_i + RIDGE I)^-1 sum_i w_i L_i^T (s_i - s_i*), (B, 6): IBVS weighted per row.

    Args:
        rows: (B, M, 7) the observation's rows (current x, y, desired x*, y*, ...).
        z: (B, M) the depths the interaction matrices take, m.
        w: (B, M) the rows' weights (0: unused).
        blend: L_i = L(current) + blend (L(desired) - L(current)), a scalar tensor.
        lam: (B, 1) the gain, 1/s.
    """
    L_cur, L_des = interaction_rows(rows[..., 0:2], z), interaction_rows(rows[..., 2:4], z)  # (B, M, 2, 6)
    L = L_cur + blend * (L_des - L_cur)
    Lw = L * w[..., None, None]
    A = torch.einsum("bmki,bmkj->bij", Lw, L) + RIDGE * torch.eye(6, dtype=L.dtype)
    g = torch.einsum("bmki,bmk->bi", Lw, rows[..., 0:2] - rows[..., 2:4])
    return -lam * torch.linalg.solve(A, g[..., None]).squeeze(-1)


class SetNetwork(nn.Module):
    """phi, the rows' head, the gain and the critic (see the module docstring); ``forward_actor`` gives
    [mean (6), worst (1)]."""

    def __init__(self, m: int, error_scale: float, net_arch: list[int], activation: type[nn.Module]) -> None:
        super().__init__()
        if not net_arch:
            raise ValueError("net_arch: SetGainPolicy needs at least one layer size")
        self.m, self.error_scale = m, error_scale
        width = net_arch[-1]
        self.phi = _mlp([ROW_INPUTS, *net_arch], activation)
        self.row_hidden = _mlp([2 * width + 2, *net_arch], activation)
        self.row_head = nn.Linear(width, 13)  # G_i (6 x 2) and the row's weight logit
        self.gain_head = nn.Linear(width + 2, 1)  # log lambda of the weighted IBVS term
        #: L's blend of the current (0) and desired (1) points' interaction matrices, through a sigmoid
        self.blend = nn.Parameter(torch.zeros(1))
        self.critic = _mlp([2 * width + 2, *net_arch], activation)
        self.latent_dim_pi, self.latent_dim_vf = 7, width

    def _parts(self, obs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        b = obs.shape[0]
        rows = obs[:, : ROW_ENTRIES * self.m].reshape(b, self.m, ROW_ENTRIES)
        e = (rows[..., 0:2] - rows[..., 2:4]) * self.error_scale
        log_e = torch.sign(e) * torch.log1p(e.abs())
        valid, inlier = rows[..., 6:7], rows[..., 5:6] * rows[..., 6:7]
        inputs = torch.cat([rows[..., 0:4], log_e, e / 100.0, rows[..., 4:6]], dim=-1) * valid
        phi = self.phi(inputs)
        n = valid.sum(dim=1).clamp(min=1.0)
        tail = torch.stack([valid.sum(dim=(1, 2)) / self.m, obs[:, -1]], dim=1)
        context = torch.cat([(phi * valid).sum(dim=1) / n, tail], dim=1)
        return rows, e, phi, valid, inlier, context

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        parts = self._parts(features)  # the rows' embeddings once, for the actor and the critic (PPO's rollouts)
        return self._actor(features, parts), self._critic(parts)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return self._actor(features, self._parts(features))

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self._critic(self._parts(features))

    def _actor(self, features: torch.Tensor, parts: tuple[torch.Tensor, ...]) -> torch.Tensor:
        rows, e, phi, valid, inlier, context = parts
        b = features.shape[0]
        out = self.row_head(self.row_hidden(torch.cat([phi, context[:, None].expand(b, self.m, -1)], dim=-1)))
        gains, w = out[..., :12].reshape(b, self.m, 6, 2), torch.sigmoid(out[..., 12:13]) * valid  # (B, M, 1)
        # the weighted IBVS term, L_i a learned blend of the current and desired points' interaction matrices at
        # the depth prior (the mean at first)
        z = features[:, -1].clamp(min=1e-3)[:, None].expand(b, self.m)
        lam = torch.exp(self.gain_head(context).clamp(max=5.0))
        ibvs = weighted_ibvs(rows, z, w[..., 0], torch.sigmoid(self.blend), lam)
        correction = (gains @ e[..., None]).squeeze(-1) * valid  # (B, M, 6)
        twist = ibvs + correction.sum(dim=1) / valid.sum(dim=1).clamp(min=1.0)
        # the analytic policies' action scaling: into [-1, 1] by one common factor, keeping the direction
        mean = twist / twist.abs().amax(dim=1, keepdim=True).clamp(min=1.0)
        worst = (e.norm(dim=-1, keepdim=True) * inlier).amax(dim=1)  # (B, 1) px
        return torch.cat([mean, worst], dim=1)

    def _critic(self, parts: tuple[torch.Tensor, ...]) -> torch.Tensor:
        _, _, phi, _, inlier, context = parts
        inliers = (phi * inlier).sum(dim=1) / inlier.sum(dim=1).clamp(min=1.0)
        return self.critic(torch.cat([context[:, : phi.shape[-1]], inliers, context[:, -2:]], dim=1))


class SetGainPolicy(MeanAndWorstPolicy):
    """The actor-critic over the correspondence set (see the module docstring). Needs CorrespondenceExtractor."""

    def _build_mlp_extractor(self) -> None:
        ext = self.features_extractor
        if not isinstance(ext, CorrespondenceExtractor):
            raise ValueError("SetGainPolicy needs features_extractor_class=CorrespondenceExtractor")
        if not isinstance(self.net_arch, list):
            raise ValueError(f"net_arch: SetGainPolicy takes a list of layer sizes, got {self.net_arch!r}")
        self.mlp_extractor = SetNetwork(ext.m, ext.error_scale, list(self.net_arch), self.activation_fn)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.action_net = nn.Identity()  # the mean is the network's own output (a sum of gains on errors)
        net = self.mlp_extractor
        assert isinstance(net, SetNetwork)
        if self.ortho_init:  # small corrections at first, as SB3 starts its action heads (orthogonal, gain 0.01)
            nn.init.orthogonal_(net.row_head.weight, gain=0.01)
            nn.init.zeros_(net.row_head.bias)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)


def set_parameter_count(m: int, net_arch: list[int]) -> int:
    """The parameters of a SetGainPolicy (phi, G, the critic, the value head and log_std) from its sizes alone."""
    del m  # the rows share their weights: the count does not depend on M

    def mlp(sizes: list[int]) -> int:
        return sum((a + 1) * b for a, b in itertools.pairwise(sizes))

    w = net_arch[-1]
    heads = (w + 1) * 13 + (w + 3) + 1 + (w + 1) + 6  # the rows' head, the gain, the blend, the value, log_std
    return mlp([ROW_INPUTS, *net_arch]) + 2 * mlp([2 * w + 2, *net_arch]) + heads


__all__ = [
    "CorrespondenceExtractor",
    "SetGainPolicy",
    "SetNetwork",
    "interaction_rows",
    "set_parameter_count",
    "set_size",
    "weighted_ibvs",
]
