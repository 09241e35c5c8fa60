"""SAC (stable-baselines3's) with the error-gain actor of the PPO policies, on the same native vector env.

``ErrorGainSACPolicy`` is SB3's ``SACPolicy`` whose actor's Gaussian mean, before the tanh squash, is
mu(h(features)) - mu(h(features at e = 0)) (``ErrorGainActor``): as for ``ErrorGainPolicy``, the
deterministic action is exactly 0 at the goal (tanh(0) = 0, the action space being [-1, 1]), so a
trained policy has no steady-state offset, while h stays a free MLP. The critics are SB3's, on
FeatureErrorExtractor's features and the action. Off-policy training steps the vector env ``train_freq``
times (``sac.n_envs`` rows each) between ``gradient_steps`` updates; the replay buffer travels in the
checkpoints (``ibvs_gym.rl.checkpoint``), so that a resumed run computes what the uninterrupted one does.
"""

from __future__ import annotations

from typing import Any

import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN, Actor, SACPolicy

from ibvs_gym.rl.features import FeatureErrorExtractor, at_goal


class ErrorGainActor(Actor):
    """SB3's SAC actor with the error-gain mean (see the module docstring). Needs FeatureErrorExtractor."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not isinstance(self.features_extractor, FeatureErrorExtractor):
            raise ValueError("ErrorGainSACPolicy needs features_extractor_class=FeatureErrorExtractor")
        if self.use_sde:
            raise ValueError("ErrorGainSACPolicy: gSDE is not supported (use_sde must be False)")

    def get_action_dist_params(self, obs: Any) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        ext = self.features_extractor
        assert isinstance(ext, FeatureErrorExtractor)
        features = self.extract_features(obs, ext)
        latent = self.latent_pi(features)
        # the bias cancels: mean = W (h - h0); at e = 0 the mean is 0 and so is the squashed action
        mean = self.mu(latent) - self.mu(self.latent_pi(at_goal(features, 2 * ext.n, ext.frames)))
        log_std = torch.clamp(self.log_std(latent), LOG_STD_MIN, LOG_STD_MAX)  # type: ignore[operator]
        return mean, log_std, {}


class ErrorGainSACPolicy(SACPolicy):
    """SB3's SACPolicy with ``ErrorGainActor`` (see the module docstring)."""

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> Actor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return ErrorGainActor(**actor_kwargs).to(self.device)


def extractor_of(policy: Any) -> Any:
    """The feature extractor the policy acts through: an actor-critic's own, a SAC policy's actor's."""
    actor = getattr(policy, "actor", None)
    return actor.features_extractor if actor is not None else policy.features_extractor
