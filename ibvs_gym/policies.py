"""The analytic controllers as policies with stable-baselines3's ``predict`` signature.

They read only the observation (the same array an agent gets: noisy, held-when-dropped features
normalized with the believed intrinsics, depth estimates, desired features and depths) and their
twist goes through the same action scaling as the agent's: action = twist / limits, scaled by one
common factor into [-1, 1] so the direction is kept, after which the env's per-axis clip is a no-op.
Nothing privileged is used; PBVS uses the target's geometry, which any PBVS implementation needs.

Anything with ``predict`` works with SB3's ``evaluate_policy`` and the ibvs-gym benchmark, IBVS and
PPO alike.
"""

from __future__ import annotations

from typing import Any, Self

import numpy as np

from ibvs_gym._checks import as_array, as_float, as_pose
from ibvs_gym.camera import MIN_DEPTH
from ibvs_gym.controllers import (
    IBVS,
    PBVS,
    BoundaryIBVS,
    ConstrainedIBVS,
    HybridVS,
    ObservedDepthIBVS,
    PartitionedIBVS,
    SecondOrderIBVS,
    TrackingIBVS,
    saturate_twist,
)
from ibvs_gym.controllers.gains import Gain
from ibvs_gym.controllers.pbvs import check_pnp_points, estimate_poses
from ibvs_gym.envs.layout import ObservationLayout
from ibvs_gym.geometry import se3

__all__ = [
    "DEPTH_FLOOR",
    "ConstrainedIBVSPolicy",
    "EllipseIBVSPolicy",
    "HomographyVSPolicy",
    "IBVSPolicy",
    "LineIBVSPolicy",
    "MomentIBVSPolicy",
    "ObservationLayout",
    "ObservedDepthIBVSPolicy",
    "PBVSPolicy",
    "PartitionedIBVSPolicy",
    "PhotometricVSPolicy",
    "StereoIBVSPolicy",
    "TrackingIBVSPolicy",
    "env_spaces",
]  # fmt: skip

#: Depth estimates are floored here before they reach the interaction matrix (a clipped estimate of
#: 0 m would otherwise be rejected as a point at the camera centre).
DEPTH_FLOOR = 1e-3


def eye_to_hand_of(cfg: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(object_points, T_o_e) of an eye-to-hand env's ``TaskConfig``, None for an eye-in-hand one."""
    T_o_e = getattr(cfg, "T_o_e", None)
    return None if T_o_e is None else (cfg.object_points, T_o_e)


def accel_limits_of(cfg: Any) -> dict[str, float | None]:
    """The acceleration limits of an env's ``TaskConfig``, as SecondOrderIBVS's keyword arguments."""
    return {"max_linear_accel": cfg.max_linear_accel, "max_angular_accel": cfg.max_angular_accel}


def env_config(env: Any) -> Any:
    """The task configuration (``TaskConfig``: twist limits, dt, target, camera) of an ibvs_gym env:
    a single env (wrapped or not), a native vector env, or a gymnasium ``SyncVectorEnv`` /
    ``AsyncVectorEnv`` of them (whose sub-envs must share their limits and dt).

    Raises:
        TypeError: if ``env`` is not an ibvs_gym env.
        ValueError: if the sub-envs of a vector env differ in limits or dt.
    """
    cfg = getattr(getattr(env, "unwrapped", env), "config", None)
    if cfg is None and hasattr(env, "get_attr"):  # gymnasium's vector envs reach their sub-envs so
        cfgs = env.get_attr("config")
        keys = {(c.max_linear, c.max_angular, c.dt) for c in cfgs}
        if len(keys) != 1:
            raise ValueError(f"env: the sub-envs differ in (max_linear, max_angular, dt): {sorted(keys)}")
        cfg = cfgs[0]
    if cfg is None or not hasattr(cfg, "max_linear"):
        raise TypeError(f"env must be an ibvs_gym env (single, vector or a gymnasium vector env of them), got "
                        f"{type(env).__name__}")  # fmt: skip
    return cfg


def env_spaces(env: Any) -> tuple[Any, Any]:
    """(observation space, action space) of a single env, or a vector env's single-env spaces."""
    if hasattr(env, "single_observation_space"):
        return env.single_observation_space, env.single_action_space
    return env.observation_space, env.action_space


class _AnalyticPolicy:
    """Shared predict(): observation -> controller twist -> action in [-1, 1]^6."""

    #: Whether predict() may be called on any subset of rows (no memory per row); the evaluation then
    #: skips the rows whose episode has ended (``evaluate_batch(live_only=...)``).
    stateless = True

    def __init__(self, observation_space: Any, action_space: Any, max_linear: float, max_angular: float) -> None:
        if getattr(action_space, "shape", None) != (6,):
            raise ValueError(f"action_space must have shape (6,), got {getattr(action_space, 'shape', None)}")
        max_linear = as_float(max_linear, "max_linear", low=0.0, high=1e3, low_open=True, unit="m/s")
        max_angular = as_float(max_angular, "max_angular", low=0.0, high=1e3, low_open=True, unit="rad/s")
        self.observation_space = observation_space
        self.action_space = action_space
        self.layout = ObservationLayout.from_space(observation_space)
        self.limits = np.r_[np.full(3, max_linear), np.full(3, max_angular)]
        #: the env's control period, s, for the laws that keep time (IBVS's continuous start, the stateful
        #: laws); None for a law that does not (its clock is not advanced)
        self.dt: float | None = None
        self._t: np.ndarray | None = None
        self._starts: np.ndarray | None = None  # predict()'s episode_start and observations, for _twist
        self._batch = np.zeros((0, self.layout.dim))

    @classmethod
    def _limits_of(cls, env: Any) -> tuple[float, float, float]:
        cfg = env_config(env)
        return cfg.max_linear, cfg.max_angular, cfg.dt

    def inputs(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What the controller is given of (B, 7n + 6) observations: xy (B, n, 2), Z (B, n), xy* (B, n, 2)
        and Z* (B, n), float64, depths floored at DEPTH_FLOOR."""
        blocks = self.layout.split(observation)
        z = np.maximum(blocks["z"], DEPTH_FLOOR)
        z_star = np.maximum(blocks["z_star"], DEPTH_FLOOR)
        return blocks["xy"], z, blocks["xy_star"], z_star

    def _twist(
        self, xy: np.ndarray, z: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        """The controller's twist (B, 6) from the observation's inputs (depths floored at MIN_DEPTH); the
        policies whose law takes other inputs override it."""
        return self.controller.control(xy, np.maximum(z, MIN_DEPTH), xy_star, z_star)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions (B, 6) (or (6,) for one observation) for observations (B, 7n + 6) or (7n + 6,).

        ``episode_start`` (B,) restarts the time of the continuous start for those rows (SB3 passes it
        in ``evaluate_policy``); ``state`` is returned unchanged; the policy is deterministic.
        """
        if isinstance(observation, dict):
            if "observation" not in observation:
                raise ValueError("observation: a dict observation must hold the key 'observation' (the Goal env's)")
            observation = observation["observation"]
        obs = observation
        obs = as_array(obs, "observation")
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.layout.dim:
            raise ValueError(
                f"observation must have shape ({self.layout.dim},) or (B, {self.layout.dim}), got {obs.shape}"
            )
        if not np.isfinite(batch).all():
            raise ValueError("observation must be finite")
        b = batch.shape[0]
        if self._t is None or self._t.shape[0] != b:
            self._t = np.zeros(b)
        if episode_start is not None:
            starts = as_array(episode_start, "episode_start")
            if starts.size != b:
                raise ValueError(f"episode_start must have {b} entries, got shape {starts.shape}")
            self._t[starts.reshape(b) != 0] = 0.0
        self._starts = None if episode_start is None else np.asarray(episode_start).reshape(b) != 0
        self._batch = batch
        twist = self._twist(*self.inputs(batch), self._t)
        if self.dt is not None:
            self._t += self.dt
        action = twist / self.limits
        peak = np.abs(action).max(axis=1, keepdims=True)
        action = action / np.maximum(peak, 1.0)
        action = action.astype(np.float32)
        return (action[0] if single else action), state

    def reset(self) -> None:
        """Restart the continuous-start clocks of every row."""
        self._t = None


class IBVSPolicy(_AnalyticPolicy):
    """IBVS as a policy: every interaction choice and gain option of ``ibvs_gym.controllers.IBVS``.

    Args:
        observation_space: the env's observation space (flat Box or the Goal env's Dict).
        action_space: the env's action space, Box(-1, 1, (6,)).
        interaction: "current", "desired", "mean" or "mpj".
        gain: lambda (1/s), a float or an AdaptiveGain.
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required: a policy
            built for other limits than its env's acts at the wrong scale (``from_env`` reads them).
        dt: the env's control period, s (the clock of the continuous start).
        eye_to_hand: (object_points (N, 3), T_o_e (4, 4)) for a fixed camera watching a target carried by
            the end effector (EyeToHand-v0; ``from_env`` reads them): the action is then the effector's
            twist in its own frame. The features move as s' = -L cVe v_e (the camera sees the target
            move, not itself), so the law is ViSP's EYETOHAND_L_cVe_eJe, v_e = lambda (L cVe)^+ e =
            -eVc v_c with v_c the eye-in-hand law's twist and cVe the twist transform of T_c_e =
            T_c_o T_o_e, T_c_o estimated from the observed features by PnP at each step (from the
            desired features where the view is degenerate) (Chaumette &
            Hutchinson, "Visual servo control, Part II", IEEE RAM 2007, sec. "Eye-in-hand and
            eye-to-hand systems").
        **ibvs_options: rcond, damping, continuous_start of IBVS.
    """

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        interaction: str = "current",
        gain: Gain = 1.0,
        *,
        max_linear: float,
        max_angular: float,
        dt: float = 0.04,
        eye_to_hand: tuple[np.ndarray, np.ndarray] | None = None,
        **ibvs_options: Any,
    ) -> None:
        super().__init__(observation_space, action_space, max_linear, max_angular)
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self.controller = IBVS(interaction, gain, **ibvs_options)
        self.eye_to_hand: tuple[np.ndarray, np.ndarray] | None = None
        if eye_to_hand is not None:
            points, T_o_e = eye_to_hand
            self.eye_to_hand = (check_pnp_points(points), as_pose(T_o_e, "eye_to_hand"))

    @classmethod
    def from_env(cls, env: Any, interaction: str = "current", gain: Gain = 1.0, **ibvs_options: Any) -> IBVSPolicy:
        """Build from an env (its spaces, twist limits, dt and, eye-to-hand, the effector's frame)."""
        lin, ang, dt = cls._limits_of(env)
        return cls(*env_spaces(env), interaction, gain, max_linear=lin, max_angular=ang, dt=dt,
                   eye_to_hand=eye_to_hand_of(env_config(env)), **ibvs_options)  # fmt: skip

    def __repr__(self) -> str:
        c = self.controller
        return f"IBVSPolicy(interaction={c.interaction!r}, gain={c.gain!r})"

    def _twist(
        self, xy: np.ndarray, z: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        v_c = self.controller.control(xy, np.maximum(z, MIN_DEPTH), xy_star, z_star, t=t)
        if self.eye_to_hand is None:
            return v_c
        points, T_o_e = self.eye_to_hand
        # a view PnP cannot use (the points collinear: an ended episode's clipped features, or heavy
        # noise) takes the pose of the desired view instead, as L* stands in for L
        centred = xy - xy.mean(axis=1, keepdims=True)
        sv = np.linalg.svd(centred, compute_uv=False)
        usable = (sv[:, -1] > 1e-6 * np.maximum(sv[:, 0], 1e-300)) & (sv[:, 0] > 1e-9)
        T_c_o = np.empty((xy.shape[0], 4, 4))
        if usable.any():
            T_c_o[usable] = estimate_poses(points, xy[usable])
        if not usable.all():
            T_c_o[~usable] = estimate_poses(points, xy_star[~usable])
        T_e_c = se3.inverse(T_c_o @ T_o_e)
        return -np.einsum("bij,bj->bi", se3.adjoint(T_e_c), v_c)


class PBVSPolicy(_AnalyticPolicy):
    """PBVS as a policy: the pose estimated by PnP from the observed features. A view that gives no pose
    (its points coincident or collinear, as non-coplanar targets under intrinsics error can give, or no
    PnP solution) gets a zero action for that step and the episode goes on, as the 2 1/2 D law does
    (``controller.failed`` marks those rows).

    Args:
        observation_space, action_space: the env's spaces.
        object_points: (n, 3) the target's geometry in its frame, m (``env.unwrapped.config.object_points``).
        gain: lambda (1/s), a float or an AdaptiveGain.
        translation: "camera" or "object" (see ``ibvs_gym.controllers.PBVS``).
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required (``from_env``
            reads them).
    """

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        object_points: np.ndarray,
        gain: Gain = 1.0,
        *,
        translation: str = "camera",
        max_linear: float,
        max_angular: float,
    ) -> None:
        super().__init__(observation_space, action_space, max_linear, max_angular)
        self.controller = PBVS(object_points, gain, translation=translation, on_failure="zero")
        if self.controller.object_points.shape[0] != self.layout.n:
            raise ValueError(f"object_points must have {self.layout.n} points to match the observation")

    @classmethod
    def from_env(cls, env: Any, gain: Gain = 1.0, translation: str = "camera") -> PBVSPolicy:
        lin, ang, _ = cls._limits_of(env)
        return cls(*env_spaces(env), env_config(env).object_points, gain, translation=translation,
                   max_linear=lin, max_angular=ang)  # fmt: skip

    def __repr__(self) -> str:
        return f"PBVSPolicy(translation={self.controller.translation!r}, gain={self.controller.gain!r})"

    def _twist(
        self, xy: np.ndarray, z: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        # the controller is batched (PnP per row inside; each desired pose estimated once and cached)
        return np.asarray(self.controller.control(xy, None, xy_star))


class PartitionedIBVSPolicy(_AnalyticPolicy):
    """Partitioned IBVS (``ibvs_gym.controllers.PartitionedIBVS``) as a policy.

    Args:
        observation_space, action_space: the env's spaces.
        gain: lambda (1/s) of the four-axis part; ``gain_z``, ``gain_rz`` (in ``options``) default to it.
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required (``from_env``
            reads them).
        **options: gain_z, gain_rz, interaction, residual, rcond, damping of PartitionedIBVS.
    """

    def __init__(
        self, observation_space: Any, action_space: Any, gain: float = 1.0, *, max_linear: float,
        max_angular: float, **options: Any,
    ) -> None:  # fmt: skip
        super().__init__(observation_space, action_space, max_linear, max_angular)
        self.controller = PartitionedIBVS(gain, **options)
        if self.layout.n < 3:
            raise ValueError(f"observation_space: partitioned IBVS needs >= 3 points, the env has {self.layout.n}")

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0, **options: Any) -> PartitionedIBVSPolicy:
        """Build from an env (its spaces and twist limits)."""
        lin, ang, _ = cls._limits_of(env)
        return cls(*env_spaces(env), gain, max_linear=lin, max_angular=ang, **options)

    def __repr__(self) -> str:
        return f"PartitionedIBVSPolicy({self.controller!r})"


class ConstrainedIBVSPolicy(_AnalyticPolicy):
    """IBVS as a QP under the env's per-axis twist limits and a visibility margin
    (``ibvs_gym.controllers.ConstrainedIBVS``) as a policy.

    Args:
        observation_space, action_space: the env's spaces.
        camera: the env's camera (the image bounds; ``env.unwrapped.config.camera``).
        gain: lambda (1/s).
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required: the QP's
            per-axis bounds, so the action is within [-1, 1] without scaling.
        dt: the env's control period, s (the visibility constraints look one period ahead).
        **options: margin_px, interaction of ConstrainedIBVS.
    """

    def __init__(
        self, observation_space: Any, action_space: Any, camera: Any, gain: float = 1.0, *, max_linear: float,
        max_angular: float, dt: float = 0.04, **options: Any,
    ) -> None:  # fmt: skip
        super().__init__(observation_space, action_space, max_linear, max_angular)
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self.controller = ConstrainedIBVS(camera, gain, dt=self.dt, max_linear=max_linear, max_angular=max_angular,
                                          **options)  # fmt: skip

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0, **options: Any) -> ConstrainedIBVSPolicy:
        """Build from an env (its spaces, camera, twist limits and dt)."""
        lin, ang, dt = cls._limits_of(env)
        return cls(*env_spaces(env), env_config(env).camera, gain, max_linear=lin, max_angular=ang, dt=dt, **options)

    def __repr__(self) -> str:
        return f"ConstrainedIBVSPolicy({self.controller!r})"


class _StatefulPolicy(_AnalyticPolicy):
    """A policy whose controller keeps memory per row (``controller.reset(mask)``): a batch of a new size
    starts every row afresh, SB3's ``episode_start`` (as ``evaluate_policy`` passes it) restarts its rows,
    and the rows must keep their places from one call to the next (``stateless = False``). The twist
    applied over the last period is the observation's previous action (clipped, as the plant applied
    it; zero at an episode's start)."""

    stateless = False

    def __init__(self, observation_space: Any, action_space: Any, max_linear: float, max_angular: float,
                 dt: float) -> None:  # fmt: skip
        super().__init__(observation_space, action_space, max_linear, max_angular)
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self._rows = -1  # the batch size the controller's memory is for

    def reset(self) -> None:
        """Forget every row's memory (and the clocks)."""
        super().reset()
        self.controller.reset()
        self._rows = -1

    def _begin(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Restart the controller's rows as this call asks; (the applied twists (B, 6), the observation's blocks)."""
        b = self._batch.shape[0]
        if b != self._rows:
            self.controller.reset()
            self._rows = b
        elif self._starts is not None and self._starts.any():
            self.controller.reset(self._starts)
        blocks = self.layout.split(self._batch)
        applied = blocks["prev_action"] * self.limits
        if self._starts is not None:
            applied[self._starts] = 0.0
        return applied, blocks

    def _twist(
        self, xy: np.ndarray, z: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        """The controller's twist from the features, current depths and the applied twist (the laws that
        take more, the observed-depth one, override it)."""
        applied, _ = self._begin()
        return self.controller.control(xy, np.maximum(z, MIN_DEPTH), xy_star, applied=applied)


class TrackingIBVSPolicy(_StatefulPolicy):
    """IBVS with a feature-motion estimate for moving targets (``ibvs_gym.controllers.TrackingIBVS``).

    Stateful (``_StatefulPolicy``): it keeps per row the previous error and the estimate.

    Args:
        observation_space, action_space: the env's spaces.
        gain: lambda (1/s).
        estimator: "kalman" or "integral".
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required.
        dt: the env's control period, s.
        **options: process_var, measure_var, integral_gain, switch of TrackingIBVS.
    """

    def __init__(
        self, observation_space: Any, action_space: Any, gain: float = 1.0, estimator: str = "kalman", *,
        max_linear: float, max_angular: float, dt: float = 0.04, **options: Any,
    ) -> None:  # fmt: skip
        super().__init__(observation_space, action_space, max_linear, max_angular, dt)
        self.controller = TrackingIBVS(gain, estimator=estimator, dt=self.dt, **options)

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0, estimator: str = "kalman", **options: Any) -> TrackingIBVSPolicy:
        """Build from an env (its spaces, twist limits and dt)."""
        lin, ang, dt = cls._limits_of(env)
        return cls(*env_spaces(env), gain, estimator, max_linear=lin, max_angular=ang, dt=dt, **options)

    def __repr__(self) -> str:
        return f"TrackingIBVSPolicy({self.controller!r})"


class ObservedDepthIBVSPolicy(_StatefulPolicy):
    """IBVS on depths observed from the image motion (``ibvs_gym.controllers.ObservedDepthIBVS``): the
    observation's depth estimates only seed each episode's observer; the twist applied is read from the
    observation's previous action, the measured points from its visibility flags. Stateful
    (``_StatefulPolicy``).

    Args:
        observation_space, action_space: the env's spaces.
        gain: lambda (1/s).
        interaction: "current" or "mean".
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required.
        dt: the env's control period, s.
        **options: prior_std, process_std, measure_std of the DepthObserver.
    """

    def __init__(
        self, observation_space: Any, action_space: Any, gain: float = 1.0, interaction: str = "current", *,
        max_linear: float, max_angular: float, dt: float = 0.04, **options: Any,
    ) -> None:  # fmt: skip
        super().__init__(observation_space, action_space, max_linear, max_angular, dt)
        self.controller = ObservedDepthIBVS(gain, interaction=interaction, dt=self.dt, **options)

    @classmethod
    def from_env(
        cls, env: Any, gain: float = 1.0, interaction: str = "current", **options: Any
    ) -> ObservedDepthIBVSPolicy:
        """Build from an env (its spaces, twist limits and dt)."""
        lin, ang, dt = cls._limits_of(env)
        return cls(*env_spaces(env), gain, interaction, max_linear=lin, max_angular=ang, dt=dt, **options)

    def __repr__(self) -> str:
        return f"ObservedDepthIBVSPolicy({self.controller!r})"

    def _twist(
        self, xy: np.ndarray, z: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        applied, blocks = self._begin()
        return self.controller.control(xy, np.maximum(z, MIN_DEPTH), xy_star, z_star, applied=applied,
                                       valid=blocks["visible"] > 0.5)  # fmt: skip


class HybridVSPolicy(_AnalyticPolicy):
    """2 1/2 D visual servoing (``ibvs_gym.controllers.HybridVS``) as a policy: the homography between the
    observed and desired features; of the depths only the desired ones (the reference point's scale). A
    view with no usable homography (degenerate under noise) gets a zero action for that step.

    Args:
        observation_space, action_space: the env's spaces.
        gain: lambda (1/s).
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required.
    """

    def __init__(
        self, observation_space: Any, action_space: Any, gain: float = 1.0, *, max_linear: float, max_angular: float
    ) -> None:
        super().__init__(observation_space, action_space, max_linear, max_angular)
        if self.layout.n < 4:
            raise ValueError(f"observation_space: the homography needs >= 4 points, the env has {self.layout.n}")
        self.controller = self._make_controller(gain)

    @staticmethod
    def _make_controller(gain: float) -> Any:
        return HybridVS(gain, on_failure="zero")

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0) -> Self:
        """Build from an env (its spaces and twist limits)."""
        lin, ang, _ = cls._limits_of(env)
        return cls(*env_spaces(env), gain, max_linear=lin, max_angular=ang)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.controller!r})"

    def _twist(
        self, xy: np.ndarray, z: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        return self.controller.control(xy, None, xy_star, z_star)


class HomographyVSPolicy(HybridVSPolicy):
    """Homography-based servoing (``ibvs_gym.controllers.homography.HomographyVS``, Benhimane & Malis
    2007) as a policy of PointServo-v0: HybridVSPolicy's body with the homography law, which uses no
    depth at all (neither observed nor desired: the law ignores the desired depths it is passed). A view
    with no usable homography gets a zero action.

    Args:
        observation_space, action_space: the env's spaces.
        gain: lambda_v = lambda_w (1/s).
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required.
    """

    @staticmethod
    def _make_controller(gain: float) -> Any:
        from ibvs_gym.controllers.homography import HomographyVS

        return HomographyVS(gain, on_failure="zero")


class BoundaryIBVSPolicy(_AnalyticPolicy):
    """IBVS with a projected image-boundary potential (``ibvs_gym.controllers.BoundaryIBVS``) as a policy.

    Args:
        observation_space, action_space: the env's spaces.
        camera: the env's camera (the image bounds; ``env.unwrapped.config.camera``).
        gain: lambda (1/s).
        interaction: the main task's interaction matrix.
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required.
        **options: margin_px, potential_gain of BoundaryIBVS.
    """

    def __init__(
        self, observation_space: Any, action_space: Any, camera: Any, gain: float = 1.0, interaction: str = "current",
        *, max_linear: float, max_angular: float, **options: Any,
    ) -> None:  # fmt: skip
        super().__init__(observation_space, action_space, max_linear, max_angular)
        self.controller = BoundaryIBVS(camera, gain, interaction=interaction, **options)

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0, interaction: str = "current", **options: Any) -> BoundaryIBVSPolicy:
        """Build from an env (its spaces, camera and twist limits)."""
        lin, ang, _ = cls._limits_of(env)
        return cls(*env_spaces(env), env_config(env).camera, gain, interaction, max_linear=lin, max_angular=ang,
                   **options)  # fmt: skip

    def __repr__(self) -> str:
        return f"BoundaryIBVSPolicy({self.controller!r})"


class SecondOrderIBVSPolicy(_StatefulPolicy):
    """Second-order IBVS (``ibvs_gym.controllers.SecondOrderIBVS``) as a policy: it integrates an
    acceleration into the twist it commands, starting each episode from rest, saturated per axis at the
    env's twist limits and, by default, at its acceleration limits (``max_linear_accel``,
    ``max_angular_accel``); the twist the camera has is read from the observation's previous action.
    Stateful (``_StatefulPolicy``).

    Args:
        observation_space, action_space: the env's spaces.
        kp: Kp (1/s^2); Kd defaults to critical damping.
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required.
        dt: the env's control period, s.
        **options: kd, max_linear_accel, max_angular_accel of SecondOrderIBVS.
    """

    def __init__(
        self, observation_space: Any, action_space: Any, kp: float = 4.0, *, max_linear: float, max_angular: float,
        dt: float = 0.04, **options: Any,
    ) -> None:  # fmt: skip
        super().__init__(observation_space, action_space, max_linear, max_angular, dt)
        # the twist limits per axis inside the law: the integrated twist saturates as an actuator's does,
        # and predict()'s common-factor saturation never rescales it (which would break the acceleration limits)
        self.controller = SecondOrderIBVS(kp, dt=self.dt, max_linear=max_linear, max_angular=max_angular, **options)

    @classmethod
    def from_env(cls, env: Any, kp: float = 4.0, **options: Any) -> SecondOrderIBVSPolicy:
        """Build from an env (its spaces, twist and acceleration limits, dt)."""
        lin, ang, dt = cls._limits_of(env)
        return cls(*env_spaces(env), kp, max_linear=lin, max_angular=ang, dt=dt,
                   **{**accel_limits_of(env_config(env)), **options})  # fmt: skip

    def __repr__(self) -> str:
        return f"SecondOrderIBVSPolicy({self.controller!r})"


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
        max_linear = as_float(max_linear, "max_linear", low=0.0, high=1e3, low_open=True, unit="m/s")
        max_angular = as_float(max_angular, "max_angular", low=0.0, high=1e3, low_open=True, unit="rad/s")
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
        twist = servo_law(e, L, L_star, interaction=self.interaction, gain=self.gain,
                          max_linear=self.limits[0], max_angular=self.limits[3])  # fmt: skip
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
    wrapped into (-pi/2, pi/2], as alpha is an axis's angle), L from the observed moments at the
    fitted plane and L* from the desired ones (``features.moments.moment_features_interaction_matrix``,
    a* and Z* from the desired moments and plane), the feature-agnostic law, the action twist / limits.
    """

    _features_attr, _env_name = "moments", "MomentServo"

    def _error_and_matrices(self, b: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from ibvs_gym.features.moments import inverse_depth_plane, moment_features_interaction_matrix

        e = b["features"] - b["features_star"]
        e[:, 5] = (e[:, 5] + np.pi / 2) % np.pi - np.pi / 2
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
        self, observation_space: Any, action_space: Any, stereo: Any, interaction: str = "current", gain: Gain = 1.0,
        max_linear: float = 1.0, max_angular: float = np.pi / 2, z_max: float = 5.0,
    ) -> None:  # fmt: skip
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
        return cls(*env_spaces(env), cls._features_of(env), interaction, gain, cfg.max_linear, cfg.max_angular,
                   cfg.z_max)  # fmt: skip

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
        e = np.concatenate([(b["xy"] - b["xy_star"]).reshape(B, -1), (b["xy_r"] - b["xy_r_star"]).reshape(B, -1)],
                           axis=-1)  # fmt: skip
        return e, L, L_star


class PhotometricVSPolicy:
    """Photometric servoing (Collewet & Marchand 2011, ViSP's photometric example's law) as a policy of
    PhotometricServo-v0 (single or its native vector form): e = I - I* over the pixels ``border`` px inside,
    L* from the desired image's gradients at the desired plane's depth (the env's desired pose), and the
    Levenberg-Marquardt twist -gain (H* + mu diag(H*))^-1 L*^T e, saturated by one common factor to the
    env's limits."""

    stateless = True

    def __init__(self, env: Any, gain: float = 1.0, mu: float = 0.01, border: int | None = None) -> None:
        from ibvs_gym.features.photometric import image_gradients, luminance_interaction_matrix

        u = getattr(env, "unwrapped", env)
        if not hasattr(u, "renderer"):
            raise TypeError(f"env must be a PhotometricServo env, got {type(u).__name__}")
        cfg = env_config(env)
        self.gain = as_float(gain, "gain", low=0.0, high=1e4, low_open=True)
        self.mu = as_float(mu, "mu", low=0.0, high=1e3)
        w, h = u.image_size
        self.border = max(2, w // 32) if border is None else int(border)
        self.limits = np.r_[np.full(3, cfg.max_linear), np.full(3, cfg.max_angular)]
        self.observation_space, self.action_space = env_spaces(u)
        desired = u.desired_image.astype(np.float64)
        self.L_star = luminance_interaction_matrix(*image_gradients(desired), u.K, abs(u.plane_depth), self.border)
        H = self.L_star.T @ self.L_star
        self._solve = np.linalg.inv(H + self.mu * np.diag(np.diag(H))) @ self.L_star.T
        self._inner = (slice(self.border, h - self.border), slice(self.border, w - self.border))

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
        twist = saturate_twist(-self.gain * (I - I_star) @ self._solve.T, self.limits[0], self.limits[3])
        action = np.clip(twist / self.limits, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), state
