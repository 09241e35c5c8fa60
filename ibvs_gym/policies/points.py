"""The analytic point laws as policies of the envs that observe the target's points (PointServo, the arm)."""

from __future__ import annotations

from typing import Any, Self

import numpy as np

from ibvs_gym._checks import as_float, as_pose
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
)
from ibvs_gym.controllers.gains import Gain
from ibvs_gym.controllers.pbvs import check_pnp_points, estimate_poses
from ibvs_gym.geometry import se3
from ibvs_gym.policies.base import (
    _AnalyticPolicy,
    _StatefulPolicy,
    accel_limits_of,
    env_config,
    env_spaces,
    eye_to_hand_of,
)


class IBVSPolicy(_AnalyticPolicy):
    """IBVS as a policy: every interaction choice and gain option of ``ibvs_gym.controllers.IBVS``.

    Args:
        observation_space: the env's observation space (flat Box or the Goal env's Dict).
        action_space: the env's action space, Box(-1, 1, (6,)).
        interaction: "current", "desired", "mean" or "mpj".
        gain: lambda (1/s), a float or an AdaptiveGain.
        max_linear, max_angular: the env's twist per unit action (m/s, rad/s), required: a policy
            built for other limits than its env's acts at the wrong scale (``from_env`` reads them).
        dt: the env's control period, s, the clock of the continuous start (``from_env`` reads it); required
            with ``continuous_start``, else unused.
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
        dt: float | None = None,
        eye_to_hand: tuple[np.ndarray, np.ndarray] | None = None,
        **ibvs_options: Any,
    ) -> None:
        super().__init__(observation_space, action_space, max_linear, max_angular)
        if dt is None and ibvs_options.get("continuous_start") is not None:
            raise ValueError("dt: the continuous start keeps time, give the env's control period (from_env reads it)")
        self.dt = None if dt is None else as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self.controller = IBVS(interaction, gain, **ibvs_options)
        self.eye_to_hand: tuple[np.ndarray, np.ndarray] | None = None
        if eye_to_hand is not None:
            points, T_o_e = eye_to_hand
            self.eye_to_hand = (check_pnp_points(points), as_pose(T_o_e, "eye_to_hand"))

    @classmethod
    def from_env(cls, env: Any, interaction: str = "current", gain: Gain = 1.0, **ibvs_options: Any) -> IBVSPolicy:
        """Build from an env (its spaces, twist limits, dt and, eye-to-hand, the effector's frame)."""
        lin, ang, dt = cls._limits_of(env)
        return cls(
            *env_spaces(env),
            interaction,
            gain,
            max_linear=lin,
            max_angular=ang,
            dt=dt,
            eye_to_hand=eye_to_hand_of(env_config(env)),
            **ibvs_options,
        )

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
        return cls(
            *env_spaces(env),
            env_config(env).object_points,
            gain,
            translation=translation,
            max_linear=lin,
            max_angular=ang,
        )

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
        self,
        observation_space: Any,
        action_space: Any,
        gain: float = 1.0,
        *,
        max_linear: float,
        max_angular: float,
        **options: Any,
    ) -> None:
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
        self,
        observation_space: Any,
        action_space: Any,
        camera: Any,
        gain: float = 1.0,
        *,
        max_linear: float,
        max_angular: float,
        dt: float,
        **options: Any,
    ) -> None:
        super().__init__(observation_space, action_space, max_linear, max_angular)
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self.controller = ConstrainedIBVS(
            camera, gain, dt=self.dt, max_linear=max_linear, max_angular=max_angular, **options
        )

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0, **options: Any) -> ConstrainedIBVSPolicy:
        """Build from an env (its spaces, camera, twist limits and dt)."""
        lin, ang, dt = cls._limits_of(env)
        return cls(*env_spaces(env), env_config(env).camera, gain, max_linear=lin, max_angular=ang, dt=dt, **options)

    def __repr__(self) -> str:
        return f"ConstrainedIBVSPolicy({self.controller!r})"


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
        self,
        observation_space: Any,
        action_space: Any,
        gain: float = 1.0,
        estimator: str = "kalman",
        *,
        max_linear: float,
        max_angular: float,
        dt: float,
        **options: Any,
    ) -> None:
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
        self,
        observation_space: Any,
        action_space: Any,
        gain: float = 1.0,
        interaction: str = "current",
        *,
        max_linear: float,
        max_angular: float,
        dt: float,
        **options: Any,
    ) -> None:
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
        return self.controller.control(
            xy, np.maximum(z, MIN_DEPTH), xy_star, z_star, applied=applied, valid=blocks["visible"] > 0.5
        )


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
        self,
        observation_space: Any,
        action_space: Any,
        camera: Any,
        gain: float = 1.0,
        interaction: str = "current",
        *,
        max_linear: float,
        max_angular: float,
        **options: Any,
    ) -> None:
        super().__init__(observation_space, action_space, max_linear, max_angular)
        self.controller = BoundaryIBVS(camera, gain, interaction=interaction, **options)

    @classmethod
    def from_env(cls, env: Any, gain: float = 1.0, interaction: str = "current", **options: Any) -> BoundaryIBVSPolicy:
        """Build from an env (its spaces, camera and twist limits)."""
        lin, ang, _ = cls._limits_of(env)
        return cls(
            *env_spaces(env), env_config(env).camera, gain, interaction, max_linear=lin, max_angular=ang, **options
        )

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
        self,
        observation_space: Any,
        action_space: Any,
        kp: float = 4.0,
        *,
        max_linear: float,
        max_angular: float,
        dt: float,
        **options: Any,
    ) -> None:
        super().__init__(observation_space, action_space, max_linear, max_angular, dt)
        # the twist limits per axis inside the law: the integrated twist saturates as an actuator's does,
        # and predict()'s common-factor saturation never rescales it (which would break the acceleration limits)
        self.controller = SecondOrderIBVS(kp, dt=self.dt, max_linear=max_linear, max_angular=max_angular, **options)

    @classmethod
    def from_env(cls, env: Any, kp: float = 4.0, **options: Any) -> SecondOrderIBVSPolicy:
        """Build from an env (its spaces, twist and acceleration limits, dt)."""
        lin, ang, dt = cls._limits_of(env)
        return cls(
            *env_spaces(env),
            kp,
            max_linear=lin,
            max_angular=ang,
            dt=dt,
            **{**accel_limits_of(env_config(env)), **options},
        )

    def __repr__(self) -> str:
        return f"SecondOrderIBVSPolicy({self.controller!r})"
