"""Photometric servoing as a policy of PhotometricServo-v0."""

from __future__ import annotations

from typing import Any

import numpy as np

from ibvs_gym.controllers import PhotometricVS, saturate_twist
from ibvs_gym.policies.base import env_config, env_spaces


class PhotometricVSPolicy:
    """Photometric servoing (Collewet & Marchand 2011, ViSP's photometric example's law) as a policy of
    PhotometricServo-v0 (single or its native vector form): e = I - I* over the pixels ``border`` px inside,
    L* from the desired image's gradients at the desired plane's depth (the env's desired pose), and the
    Levenberg-Marquardt twist -gain (H* + mu diag(H*))^-1 L*^T e (``controllers.PhotometricVS``), saturated
    by one common factor to the env's limits. It reads the env through its documented accessors
    (``K``, ``image_size``, ``plane_depth``, ``desired_image``) and the task configuration's limits."""

    stateless = True

    def __init__(self, env: Any, gain: float = 1.0, mu: float = 0.01, border: int | None = None) -> None:
        from ibvs_gym.features.photometric import image_gradients, luminance_interaction_matrix

        u = getattr(env, "unwrapped", env)
        if not all(hasattr(u, a) for a in ("K", "image_size", "plane_depth", "desired_image")):
            raise TypeError(f"env must be a PhotometricServo env, got {type(u).__name__}")
        cfg = env_config(env)
        w, h = u.image_size
        self.border = max(2, w // 32) if border is None else int(border)
        self.limits = np.r_[np.full(3, cfg.max_linear), np.full(3, cfg.max_angular)]
        self.observation_space, self.action_space = env_spaces(u)
        desired = u.desired_image.astype(np.float64)
        self.L_star = luminance_interaction_matrix(*image_gradients(desired), u.K, abs(u.plane_depth), self.border)
        self.controller = PhotometricVS(self.L_star, gain, mu)
        self._inner = (slice(self.border, h - self.border), slice(self.border, w - self.border))

    @property
    def gain(self) -> float:
        """lambda (1/s), the law's."""
        return self.controller.gain

    @property
    def mu(self) -> float:
        """The Levenberg-Marquardt damping, the law's."""
        return self.controller.mu

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0, mu: float = 0.01) -> PhotometricVSPolicy:
        return cls(env, gain, mu)

    def __repr__(self) -> str:
        return f"PhotometricVSPolicy(gain={self.gain!r}, mu={self.mu!r})"

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions (B, 6) (or (6,)) for image observations (B, H, W, 2) or (H, W, 2)."""
        obs = np.asarray(observation)
        shape = self.observation_space.shape
        single = obs.shape == shape
        batch = obs[None] if single else obs
        if batch.shape[1:] != shape:
            raise ValueError(f"observation must have shape {shape} or (B, *{shape}), got {obs.shape}")
        I = batch[(slice(None), *self._inner, 0)].astype(np.float64).reshape(len(batch), -1)
        I_star = batch[(slice(None), *self._inner, 1)].astype(np.float64).reshape(len(batch), -1)
        twist = saturate_twist(self.controller.control(I - I_star), self.limits[0], self.limits[3])
        action = np.clip(twist / self.limits, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), state
