"""The analytic laws on a keypoint front end's correspondences (KeypointServo-v0): pattern matching's baselines.

Each step a policy reads the correspondences of the observation (``envs.keypoint_servo``), keeps the RANSAC
inliers (or every valid match) and servoes their current normalized points to their matches in the desired
image. What a controller knows of the scene's depth is the observation's desired-depth prior Z*, the plane's
depth on the desired camera's optical axis. With fewer than ``min_points`` points a policy stops (a zero
twist), and so does a homography law on a row whose points give no homography. The twist becomes the action
as every analytic policy's does (divided by the twist limits, scaled into [-1, 1] keeping its direction).

- ``KeypointIBVSPolicy``: the point law v = -lambda L^+ (s - s*), L at the current points ("current"), the
  desired ones ("desired") or their mean ("mean"), every point at the prior depth (``depth="prior"``: CNS's
  classical baseline uses the median depth so) or at its depth from the decomposed homography
  (``depth="homography"``: Z_i* = d* / (n*^T m_i*) with d* = n*_z Z*, and Z_i = Z_i* (H m_i*)_z), or at its
  depth triangulated from the essential matrix (``depth="essential"``, ``controllers.essential``: a scene no
  plane holds).
- ``KeypointHomographyPolicy``: the laws built on the homography of the inliers (least squares on them, as the
  point envs' laws fit theirs): Benhimane & Malis's homography-based law ("homography", no depth at all),
  2 1/2 D ("hybrid", the reference point's desired depth at the prior), and PBVS on the pose decomposed from
  it ("pbvs": X = R X* + t with t = (t / d*) d*, d* = n*_z Z*; the straight camera path of PBVS camera, v =
  lambda t, w = -lambda theta u(R^T)).
- ``KeypointEssentialPolicy``: PBVS on the displacement of ``controllers.essential.displacement``: the
  essential matrix's pose, its translation scaled by the prior, or the decomposed homography's when one
  homography explains the points (a plane, or no parallax left near the goal); the same twist as PBVS's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ibvs_gym._checks import as_array, as_float, as_int
from ibvs_gym.features.points import point_interaction_matrix
from ibvs_gym.policies.base import DEPTH_FLOOR, env_config, env_spaces

INTERACTIONS = ("current", "desired", "mean")
#: KeypointIBVSPolicy's depths: the prior Z* for every point, or each point's from the decomposed homography.
DEPTHS = ("prior", "homography", "essential")
#: KeypointHomographyPolicy's laws.
LAWS = ("homography", "hybrid", "pbvs")


class _KeypointPolicy:
    """The shared part of the keypoint policies: the spaces, the limits, the rows used and ``predict``."""

    stateless = True

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        max_matches: int,
        max_linear: float,
        max_angular: float,
        gain: float,
        inliers_only: bool,
        min_points: int,
    ) -> None:
        if getattr(action_space, "shape", None) != (6,):
            raise ValueError(f"action_space must have shape (6,), got {getattr(action_space, 'shape', None)}")
        self.max_matches = as_int(max_matches, "max_matches", low=4, high=256)
        if getattr(observation_space, "shape", None) != (7 * self.max_matches + 2,):
            raise ValueError(
                f"observation_space must have shape ({7 * self.max_matches + 2},) for max_matches "
                f"{self.max_matches}, got {getattr(observation_space, 'shape', None)}"
            )
        self.observation_space, self.action_space = observation_space, action_space
        self.gain = as_float(gain, "gain", low=1e-6, high=1e3, unit="1/s")
        self.inliers_only = bool(inliers_only)
        self.min_points = as_int(min_points, "min_points", low=4, high=self.max_matches)
        self.limits = np.r_[
            np.full(3, as_float(max_linear, "max_linear")), np.full(3, as_float(max_angular, "max_angular"))
        ]

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0, **kwargs: Any) -> Any:
        """The policy for a KeypointServo-v0 env (single or vector), its limits and rows read from it."""
        cfg = env_config(env)
        m = getattr(getattr(env, "unwrapped", env), "max_matches", None)
        if m is None:
            raise TypeError(f"env must be a KeypointServo-v0 env, got {type(env).__name__}")
        return cls(*env_spaces(env), m, cfg.max_linear, cfg.max_angular, gain, **kwargs)

    def rows(self, observation: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """(the observation's blocks, float64 points, and the (B, M) mask of the rows the law uses)."""
        from ibvs_gym.envs.keypoint_servo import rows_of

        r = rows_of(observation, self.max_matches)
        r = {**r, "current": r["current"].astype(np.float64), "desired": r["desired"].astype(np.float64)}
        return r, r["valid"] & (r["inlier"] if self.inliers_only else True)

    def twist(self, observation: np.ndarray) -> np.ndarray:
        """The law's twists (B, 6) for observations (B, 7 M + 2)."""
        raise NotImplementedError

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


def pbvs_twist(gain: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """PBVS camera's twist (6,) toward the desired camera at (R, t) in the current one (X = R X* + t):
    v = lambda t, w = -lambda theta u(R^T)."""
    from ibvs_gym.controllers.hybrid import thetau

    return np.r_[gain * t, -gain * thetau(R.T)]


def homography_depths(xy: np.ndarray, xy_star: np.ndarray, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """(Z (N,), Z* (N,)) of planar points from their homography's decomposition and the plane's depth ``depth``
    on the desired optical axis (see the module docstring).

    Raises:
        ValueError: if the points give no homography, or it puts a point behind either camera.
    """
    from ibvs_gym.controllers.hybrid import homography_decomposition, plane_depths

    return plane_depths(xy_star, *homography_decomposition(xy, xy_star), depth)


class KeypointIBVSPolicy(_KeypointPolicy):
    """IBVS on the correspondences of KeypointServo-v0's observations (see the module docstring).

    Args:
        observation_space, action_space: the env's (one env's for a vector env).
        max_matches: M, the observation's rows of correspondences.
        max_linear, max_angular: the env's twist limits, m/s and rad/s.
        gain: lambda, 1/s.
        interaction: "current", "desired" or "mean".
        depth: "prior" (every point at Z*), "homography" (each point's from the decomposed homography) or
            "essential" (each point's triangulated, ``controllers.essential``); a row whose points give no model
            falls back to the prior.
        inliers_only: servo the RANSAC inliers only (else every valid match, outliers too).
        min_points: the fewest points it servoes on (at least 4).
    """

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        max_matches: int,
        max_linear: float,
        max_angular: float,
        gain: float = 1.0,
        interaction: str = "current",
        depth: str = "prior",
        inliers_only: bool = True,
        min_points: int = 4,
    ) -> None:
        if interaction not in INTERACTIONS:
            raise ValueError(f"interaction must be one of {INTERACTIONS}, got {interaction!r}")
        if depth not in DEPTHS:
            raise ValueError(f"depth must be one of {DEPTHS}, got {depth!r}")
        super().__init__(
            observation_space, action_space, max_matches, max_linear, max_angular, gain, inliers_only, min_points
        )
        self.interaction, self.depth = interaction, depth

    def depths(self, r: dict[str, np.ndarray], use: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Z, Z*) (B, M) of the rows: the prior everywhere, or the homography's (or the essential matrix's)
        depths at the used rows."""
        z = np.maximum(r["depth"], DEPTH_FLOOR)[:, None] * np.ones(self.max_matches)
        z_star = z.copy()
        if self.depth != "prior":
            from ibvs_gym.controllers.essential import displacement

            for i in np.flatnonzero(use.sum(axis=1) >= max(self.min_points, 5 if self.depth == "essential" else 4)):
                k, xy, xy_star = use[i], r["current"][i, use[i]], r["desired"][i, use[i]]
                try:
                    if self.depth == "homography":
                        z[i, k], z_star[i, k] = homography_depths(xy, xy_star, z[i, 0])
                    else:
                        d = displacement(xy, xy_star, z[i, 0])
                        z[i, k], z_star[i, k] = d.z, d.z_star
                except ValueError:  # no model, or a point behind: this row keeps the prior
                    pass
        return np.maximum(z, DEPTH_FLOOR), np.maximum(z_star, DEPTH_FLOOR)

    def twist(self, observation: np.ndarray) -> np.ndarray:
        r, use = self.rows(observation)
        z, z_star = self.depths(r, use)
        xy, xy_star = r["current"], r["desired"]
        if self.interaction == "current":
            L = point_interaction_matrix(xy, z)
        elif self.interaction == "desired":
            L = point_interaction_matrix(xy_star, z_star)
        else:
            L = 0.5 * (point_interaction_matrix(xy, z) + point_interaction_matrix(xy_star, z_star))
        mask = np.repeat(use, 2, axis=1)  # (B, 2M): each point's two rows
        L = L * mask[..., None]  # an unused point's rows are zero: it adds nothing to the least squares
        e = (xy - xy_star).reshape(len(xy), -1) * mask
        v = -self.gain * np.einsum("bij,bj->bi", np.linalg.pinv(L), e)
        v[use.sum(axis=1) < self.min_points] = 0.0
        return v


class KeypointHomographyPolicy(_KeypointPolicy):
    """A homography law on the correspondences of KeypointServo-v0's observations (see the module docstring).

    Args:
        observation_space, action_space, max_matches, max_linear, max_angular, gain, inliers_only,
            min_points: as KeypointIBVSPolicy's.
        law: "homography" (Benhimane & Malis, ``controllers.HomographyVS``), "hybrid" (2 1/2 D,
            ``controllers.HybridVS``) or "pbvs" (PBVS on the decomposed homography's pose).
    """

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        max_matches: int,
        max_linear: float,
        max_angular: float,
        gain: float = 1.0,
        law: str = "hybrid",
        inliers_only: bool = True,
        min_points: int = 4,
    ) -> None:
        from ibvs_gym.controllers import HybridVS
        from ibvs_gym.controllers.homography import HomographyVS

        if law not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {law!r}")
        super().__init__(
            observation_space, action_space, max_matches, max_linear, max_angular, gain, inliers_only, min_points
        )
        self.law = law
        self.controller: Any = {"homography": HomographyVS, "hybrid": HybridVS}.get(law, lambda g: None)(self.gain)

    def _pbvs(self, xy: np.ndarray, xy_star: np.ndarray, depth: float) -> np.ndarray:
        from ibvs_gym.controllers.hybrid import homography_decomposition

        R, t, n = homography_decomposition(xy, xy_star)
        return pbvs_twist(self.gain, R, t * n[2] * depth)

    def _one(self, xy: np.ndarray, xy_star: np.ndarray, depth: float) -> np.ndarray:
        if self.law == "pbvs":
            return self._pbvs(xy, xy_star, depth)
        return self.controller.control(xy, None, xy_star, depth)

    def twist(self, observation: np.ndarray) -> np.ndarray:
        r, use = self.rows(observation)
        v = np.zeros((len(use), 6))
        for i in np.flatnonzero(use.sum(axis=1) >= self.min_points):
            k = use[i]
            try:
                v[i] = self._one(r["current"][i, k], r["desired"][i, k], max(float(r["depth"][i]), DEPTH_FLOOR))
            except ValueError:  # no homography from this row's points: it stops for this step
                pass
        return v


class KeypointEssentialPolicy(_KeypointPolicy):
    """PBVS on the essential matrix of KeypointServo-v0's correspondences (see the module docstring): v = lambda t,
    w = -lambda theta u(R^T), (R, t) the desired camera in the current one.

    Args:
        observation_space, action_space, max_matches, max_linear, max_angular, gain, inliers_only: as
            KeypointIBVSPolicy's.
        min_points: the fewest points it servoes on (at least 5, the five-point solver's).
        threshold: the essential fit's and the homography test's distance, normalized (``essential.displacement``).
    """

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        max_matches: int,
        max_linear: float,
        max_angular: float,
        gain: float = 1.0,
        inliers_only: bool = True,
        min_points: int = 5,
        threshold: float = 0.01,
    ) -> None:
        as_int(min_points, "min_points", low=5, high=256)  # the five-point solver's fewest
        super().__init__(
            observation_space, action_space, max_matches, max_linear, max_angular, gain, inliers_only, min_points
        )
        self.threshold = as_float(threshold, "threshold", low=1e-6, high=1.0)

    def twist(self, observation: np.ndarray) -> np.ndarray:
        from ibvs_gym.controllers.essential import displacement

        r, use = self.rows(observation)
        v = np.zeros((len(use), 6))
        for i in np.flatnonzero(use.sum(axis=1) >= self.min_points):
            k = use[i]
            depth = max(float(r["depth"][i]), DEPTH_FLOOR)
            try:
                d = displacement(r["current"][i, k], r["desired"][i, k], depth, self.threshold)
            except ValueError:  # no model explains this row's points: it stops for this step
                continue
            v[i] = pbvs_twist(self.gain, d.R, d.t)
        return v


__all__ = [
    "DEPTHS",
    "INTERACTIONS",
    "LAWS",
    "KeypointEssentialPolicy",
    "KeypointHomographyPolicy",
    "KeypointIBVSPolicy",
    "homography_depths",
    "pbvs_twist",
]
