"""IBVS on a keypoint front end's RANSAC inliers (KeypointServo-v0): the classical baseline of pattern matching.

Each step the policy reads the correspondences of the observation (``envs.keypoint_servo``), keeps the RANSAC
inliers (or every valid match), and servoes their current normalized points to their matches in the desired
image with the point law v = -lambda L^+ (s - s*), every point at the observation's desired-depth prior Z*
(the depth a controller knows of the scene: CNS's classical baseline uses the median depth so); L at the
current points ("current"), at the desired ones ("desired") or their mean ("mean"). With fewer than
``min_points`` points it stops (a zero twist). The twist becomes the action as every analytic policy's does
(divided by the twist limits, scaled into [-1, 1] keeping its direction).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ibvs_gym._checks import as_array, as_float, as_int
from ibvs_gym.features.points import point_interaction_matrix
from ibvs_gym.policies.base import DEPTH_FLOOR, env_config, env_spaces

INTERACTIONS = ("current", "desired", "mean")


class KeypointIBVSPolicy:
    """IBVS on the correspondences of KeypointServo-v0's observations (see the module docstring).

    Args:
        observation_space, action_space: the env's (one env's for a vector env).
        max_matches: M, the observation's rows of correspondences.
        max_linear, max_angular: the env's twist limits, m/s and rad/s.
        gain: lambda, 1/s.
        interaction: "current", "desired" or "mean".
        inliers_only: servo the RANSAC inliers only (else every valid match, outliers too).
        min_points: the fewest points it servoes on.
    """

    stateless = True

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        max_matches: int,
        max_linear: float,
        max_angular: float,
        gain: float = 1.0,
        interaction: str = "current",
        inliers_only: bool = True,
        min_points: int = 4,
    ) -> None:
        if getattr(action_space, "shape", None) != (6,):
            raise ValueError(f"action_space must have shape (6,), got {getattr(action_space, 'shape', None)}")
        if interaction not in INTERACTIONS:
            raise ValueError(f"interaction must be one of {INTERACTIONS}, got {interaction!r}")
        self.max_matches = as_int(max_matches, "max_matches", low=4, high=256)
        if getattr(observation_space, "shape", None) != (7 * self.max_matches + 2,):
            raise ValueError(
                f"observation_space must have shape ({7 * self.max_matches + 2},) for max_matches "
                f"{self.max_matches}, got {getattr(observation_space, 'shape', None)}"
            )
        self.observation_space, self.action_space = observation_space, action_space
        self.gain = as_float(gain, "gain", low=1e-6, high=1e3, unit="1/s")
        self.interaction, self.inliers_only = interaction, bool(inliers_only)
        self.min_points = as_int(min_points, "min_points", low=3, high=self.max_matches)
        self.limits = np.r_[
            np.full(3, as_float(max_linear, "max_linear")), np.full(3, as_float(max_angular, "max_angular"))
        ]

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0, interaction: str = "current", **kwargs: Any) -> KeypointIBVSPolicy:
        """The policy for a KeypointServo-v0 env (single or vector), its limits and rows read from it."""
        cfg = env_config(env)
        m = getattr(getattr(env, "unwrapped", env), "max_matches", None)
        if m is None:
            raise TypeError(f"env must be a KeypointServo-v0 env, got {type(env).__name__}")
        return cls(*env_spaces(env), m, cfg.max_linear, cfg.max_angular, gain, interaction, **kwargs)

    def twist(self, observation: np.ndarray) -> np.ndarray:
        """The law's twists (B, 6) for observations (B, 7 M + 2)."""
        from ibvs_gym.envs.keypoint_servo import rows_of

        r = rows_of(observation, self.max_matches)
        use = r["valid"] & (r["inlier"] if self.inliers_only else True)  # (B, M)
        z = np.maximum(r["depth"], DEPTH_FLOOR)[:, None] * np.ones(self.max_matches)
        xy, xy_star = r["current"].astype(np.float64), r["desired"].astype(np.float64)
        if self.interaction == "current":
            L = point_interaction_matrix(xy, z)
        elif self.interaction == "desired":
            L = point_interaction_matrix(xy_star, z)
        else:
            L = 0.5 * (point_interaction_matrix(xy, z) + point_interaction_matrix(xy_star, z))
        mask = np.repeat(use, 2, axis=1)  # (B, 2M): each point's two rows
        L = L * mask[..., None]  # an unused point's rows are zero: it adds nothing to the least squares
        e = (xy - xy_star).reshape(len(xy), -1) * mask
        v = -self.gain * np.einsum("bij,bj->bi", np.linalg.pinv(L), e)
        v[use.sum(axis=1) < self.min_points] = 0.0
        return v

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """Actions (B, 6) (or (6,)) for observations (B, 7 M + 2) (or one)."""
        obs = as_array(observation, "observation")
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != 7 * self.max_matches + 2 or not np.isfinite(batch).all():
            raise ValueError(f"observation must be finite of shape (B, {7 * self.max_matches + 2}), got {obs.shape}")
        action = self.twist(batch) / self.limits
        action = (action / np.maximum(np.abs(action).max(axis=1, keepdims=True), 1.0)).astype(np.float32)
        return (action[0] if single else action), state


__all__ = ["INTERACTIONS", "KeypointIBVSPolicy"]
