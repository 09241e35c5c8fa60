"""The baseline policies of the other visual features' envs (lines, ellipses, moments, stereo)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ibvs_gym._checks import MIN_TWIST_LIMIT, as_array, as_float
from ibvs_gym.controllers.gains import Gain
from ibvs_gym.geometry import se3
from ibvs_gym.policies.base import env_config, env_spaces


class _FeatureEnvPolicy:
    """Shared body of the baseline policies of the feature envs (LineServo, MomentServo): the env's
    observation object (``features``: its ``dim`` and ``split``), the interaction choice, the gain and
    the twist limits; predict() checks the observation, asks ``_error_and_matrices`` for (e, L, L*), runs
    the feature-agnostic law (``controllers.law.servo_law``) and returns twist / limits."""

    stateless = True
    #: the smallest distance of the target plane to the optical centre the law uses, m
    PLANE_FLOOR = 1e-3
    #: the env attribute that holds the observation object, and the env's name in errors
    _features_attr, _env_name = "", ""

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        features: Any,
        interaction: str = "mean",
        gain: Gain = 1.0,
        max_linear: float = 1.0,
        max_angular: float = np.pi / 2,
    ) -> None:
        from ibvs_gym.controllers.gains import check_gain
        from ibvs_gym.controllers.kernels import INTERACTIONS

        if getattr(action_space, "shape", None) != (6,):
            raise ValueError(f"action_space must have shape (6,), got {getattr(action_space, 'shape', None)}")
        if getattr(observation_space, "shape", None) != (features.dim,):
            raise ValueError(f"observation_space must have shape ({features.dim},), got {observation_space.shape}")
        if not isinstance(interaction, str) or interaction not in INTERACTIONS:
            raise ValueError(f"interaction must be one of {sorted(INTERACTIONS)}, got {interaction!r}")
        self.observation_space, self.action_space, self.features = observation_space, action_space, features
        self.interaction, self.gain = interaction, check_gain(gain)
        # at least MIN_TWIST_LIMIT: a policy divides its twist by the limits, which a subnormal one overflows
        max_linear = as_float(max_linear, "max_linear", low=MIN_TWIST_LIMIT, high=1e3, unit="m/s")
        max_angular = as_float(max_angular, "max_angular", low=MIN_TWIST_LIMIT, high=1e3, unit="rad/s")
        self.limits = np.r_[np.full(3, max_linear), np.full(3, max_angular)]

    @classmethod
    def _features_of(cls, env: Any) -> Any:
        """The env's observation object (its ``_features_attr``); TypeError for another env."""
        features = getattr(getattr(env, "unwrapped", env), cls._features_attr, None)
        if features is None:
            raise TypeError(f"env must be a {cls._env_name} env, got {type(getattr(env, 'unwrapped', env)).__name__}")
        return features

    @classmethod
    def from_env(cls, env: Any, interaction: str = "mean", gain: Gain = 1.0) -> Any:
        """Build from the env (single or native vector): its spaces, observation layout and twist limits."""
        cfg = env_config(env)
        return cls(*env_spaces(env), cls._features_of(env), interaction, gain, cfg.max_linear, cfg.max_angular)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(interaction={self.interaction!r}, gain={self.gain!r})"

    def _plane(self, plane: np.ndarray) -> np.ndarray:
        """(B, 4) planes with D held at least PLANE_FLOOR from 0 (D < 0: the target ahead)."""
        p = np.array(plane, dtype=np.float64)
        p[:, 3] = np.minimum(p[:, 3], -self.PLANE_FLOOR)
        return p

    def _error_and_matrices(self, blocks: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions (B, 6) (or (6,) for one observation) for observations (B, dim) or (dim,)."""
        from ibvs_gym.controllers.law import servo_law

        obs = as_array(observation, "observation")
        single = obs.ndim == 1
        batch = np.asarray(obs[None] if single else obs, dtype=np.float64)
        dim = self.features.dim
        if batch.ndim != 2 or batch.shape[1] != dim:
            raise ValueError(f"observation must have shape ({dim},) or (B, {dim}), got {obs.shape}")
        if not np.isfinite(batch).all():
            raise ValueError("observation must be finite")
        e, L, L_star = self._error_and_matrices(self.features.split(batch))
        twist = servo_law(
            e,
            L,
            L_star,
            interaction=self.interaction,
            gain=self.gain,
            max_linear=self.limits[0],
            max_angular=self.limits[3],
        )
        action = np.clip(twist / self.limits, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), state


class LineIBVSPolicy(_FeatureEnvPolicy):
    """IBVS on line features, a baseline policy of LineServo-v0 (``ibvs_gym.envs.line_servo``).

    e = (rho - rho*, wrap(theta - theta*)) per edge (``features.lines.line_error``: the current lines
    aligned to the desired representation), L of the lines at the observed (fitted) target plane and L*
    at the desired one (``features.lines.line_interaction_matrix``), the twist of the feature-agnostic
    law (``controllers.law.servo_law``: interaction "current", "desired", "mean" or "mpj", gain, the
    env's twist limits by one common factor), the action twist / limits. A fitted plane nearer the
    optical centre than ``PLANE_FLOOR`` (the target seen edge-on) is held at that distance.
    """

    _features_attr, _env_name = "lines", "LineServo"

    @property
    def lines(self) -> Any:
        return self.features

    def _error_and_matrices(self, b: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from ibvs_gym.features.lines import align_lines, line_error, line_interaction_matrix

        n = self.features.n
        s = align_lines(b["lines"], b["lines_star"])
        planes = np.repeat(self._plane(b["plane"])[:, None, :], n, axis=1)
        planes_star = np.repeat(self._plane(b["plane_star"])[:, None, :], n, axis=1)
        return (
            line_error(s, b["lines_star"]),
            line_interaction_matrix(s, planes),
            line_interaction_matrix(b["lines_star"], planes_star),
        )


class EllipseIBVSPolicy(_FeatureEnvPolicy):
    """IBVS on ellipse features, a baseline policy of EllipseServo-v0 (``ibvs_gym.envs.ellipse_servo``):
    e = s - s* of the k ellipses (x_g, y_g, n20, n11, n02), L of each at the fitted plane and L* at the
    desired one (``features.ellipses.ellipse_interaction_matrix``), stacked (5 k, 6), and the
    feature-agnostic law.
    """

    _features_attr, _env_name = "ellipses", "EllipseServo"

    def _error_and_matrices(self, b: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from ibvs_gym.features.ellipses import ellipse_interaction_matrix
        from ibvs_gym.features.moments import inverse_depth_plane

        k = self.features.k
        B = len(b["plane"])

        def stacked(s: np.ndarray, plane: np.ndarray) -> np.ndarray:
            abc = np.repeat(inverse_depth_plane(self._plane(plane))[:, None, :], k, axis=1)
            return ellipse_interaction_matrix(s, abc).reshape(B, 5 * k, 6)

        e = (b["ellipses"] - b["ellipses_star"]).reshape(B, -1)
        return e, stacked(b["ellipses"], b["plane"]), stacked(b["ellipses_star"], b["plane_star"])


class MomentIBVSPolicy(_FeatureEnvPolicy):
    """IBVS on image moments, a baseline policy of MomentServo-v0 (``ibvs_gym.envs.moment_servo``).

    e = s - s* of Tahri & Chaumette's six features (x_n, y_n, a_n, s_x, s_y, alpha; alpha's difference
    wrapped into [-pi/2, pi/2) by ``features.moments.moment_error``), L from the observed moments at the
    fitted plane and L* from the desired ones (``features.moments.moment_features_interaction_matrix``,
    a* and Z* from the desired moments and plane), the feature-agnostic law, the action twist / limits.
    """

    _features_attr, _env_name = "moments", "MomentServo"

    def _error_and_matrices(self, b: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from ibvs_gym.features.moments import inverse_depth_plane, moment_error, moment_features_interaction_matrix

        e = moment_error(b["features"], b["features_star"])
        plane, plane_star = self._plane(b["plane"]), self._plane(b["plane_star"])
        M, M_star = self.features.moment_table(b["moments"]), self.features.moment_table(b["moments_star"])
        a_star = M_star[:, 0, 0]
        z_star = -plane_star[:, 3] / plane_star[:, 2]
        L = moment_features_interaction_matrix(M, inverse_depth_plane(plane), a_star, z_star)
        L_star = moment_features_interaction_matrix(M_star, inverse_depth_plane(plane_star), a_star, z_star)
        return e, L, L_star


class StereoIBVSPolicy(_FeatureEnvPolicy):
    """Multi-camera IBVS on a rectified stereo pair, a baseline policy of StereoServo-v0
    (``ibvs_gym.envs.stereo_servo``): the depths from the disparity, Z = b / (x_l - x_r) (no depth
    estimate used), the two cameras' point matrices stacked through the twist transform of the rig,
    L = [L_l; L_r Ad(T_r_l)] (``features.stereo.stacked_interaction_matrix``), e = (s_l - s_l*, s_r -
    s_r*), and the feature-agnostic law (interaction "current", "desired", "mean" or "mpj"). A
    disparity below b / (2 z_max) (a point too far, or noise) is held there.
    """

    _features_attr, _env_name = "stereo", "StereoServo"

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        stereo: Any,
        interaction: str = "current",
        gain: Gain = 1.0,
        max_linear: float = 1.0,
        max_angular: float = np.pi / 2,
        z_max: float = 5.0,
    ) -> None:
        from ibvs_gym.envs.stereo_servo import right_camera

        super().__init__(observation_space, action_space, stereo, interaction, gain, max_linear, max_angular)
        self.T_r_l = se3.inverse(right_camera(stereo.baseline))
        self.min_disparity = stereo.baseline / (2.0 * float(z_max))

    @property
    def stereo(self) -> Any:
        return self.features

    @classmethod
    def from_env(cls, env: Any, interaction: str = "current", gain: Gain = 1.0) -> StereoIBVSPolicy:
        """Build from a StereoServo env: its spaces, rig, twist limits and z_max (the disparity floor)."""
        cfg = env_config(env)
        return cls(
            *env_spaces(env), cls._features_of(env), interaction, gain, cfg.max_linear, cfg.max_angular, cfg.z_max
        )

    def depths(self, xy_l: np.ndarray, xy_r: np.ndarray) -> np.ndarray:
        """Z (..., n) = b / (x_l - x_r), the disparity held at least ``min_disparity``."""
        return self.stereo.baseline / np.maximum(xy_l[..., 0] - xy_r[..., 0], self.min_disparity)

    def _error_and_matrices(self, b: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from ibvs_gym.features.stereo import stacked_interaction_matrix

        poses = [np.eye(4), self.T_r_l]
        z, z_star = self.depths(b["xy"], b["xy_r"]), self.depths(b["xy_star"], b["xy_r_star"])
        L = stacked_interaction_matrix([b["xy"], b["xy_r"]], [z, z], poses)
        L_star = stacked_interaction_matrix([b["xy_star"], b["xy_r_star"]], [z_star, z_star], poses)
        B = len(z)
        e = np.concatenate(
            [(b["xy"] - b["xy_star"]).reshape(B, -1), (b["xy_r"] - b["xy_r_star"]).reshape(B, -1)], axis=-1
        )
        return e, L, L_star
