"""Image-based visual servoing with point features.

The law is twist = -lambda(||e1||_inf) e1 with e1 = L^+ (s - s*), in the camera frame, order
(vx, vy, vz, wx, wy, wz). The interaction matrix L is one of

- ``"current"``: L(s, Z), the current features and depths (Chaumette & Hutchinson 2006, eq. 5);
- ``"desired"``: L(s*, Z*), constant, needs no current depth;
- ``"mean"``: (L(s, Z) + L(s*, Z*)) / 2 (Malis 2004; ViSP's vpServo::MEAN);
- ``"mpj"``: e1 = (L(s, Z)^+ + L(s*, Z*)^+) e / 2, the mean of the two pseudo-inverses.

With the default relative singular-value threshold of 1e-6 and a constant gain, the law matches
ViSP's ``vpServo::computeControlLaw`` for an eye-in-hand camera to rounding.

References:
    Chaumette & Hutchinson, "Visual servo control, Part I: Basic approaches", IEEE RAM 2006,
    eqs. 3-5 and sec. IV.A-B; Mansard & Chaumette, "Task sequencing for high-level sensor-based
    control", IEEE T-RO 2007, sec. IV (the continuous start); Malis, "Improving vision-based
    control using efficient second-order minimization techniques", ICRA 2004 (the mean law).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ibvs_gym._checks import (
    MAX_XY,
    MIN_DEPTH,
    OK,
    as_array,
    as_depths,
    as_float,
    as_points,
    check_limit,
    check_rcond_damping,
    raise_status,
    taken_as_is,
)
from ibvs_gym.controllers import kernels
from ibvs_gym.controllers.gains import Gain, check_gain, gain_parameters

#: The interaction choices by name, with their kernel mode numbers (defined once, in the kernels).
INTERACTIONS = {name: mode for mode, name in enumerate(kernels.INTERACTIONS)}


class IBVS:
    """The classical IBVS controller for n normalized point features.

    Args:
        interaction: which interaction matrix, one of ``"current"``, ``"desired"``, ``"mean"``,
            ``"mpj"`` (see the module docstring).
        gain: lambda, a positive float (1/s) or an ``AdaptiveGain`` evaluated on ||L^+ e||_inf.
        rcond: relative singular-value threshold of the pseudo-inverse: singular values below
            ``rcond * s_max`` are dropped (ViSP's default 1e-6).
        damping: mu >= 0; when > 0, L^+ is replaced by the damped least-squares inverse
            (L^T L + mu^2 I)^-1 L^T, which stays bounded near singularities.
        continuous_start: mu_s > 0 (1/s) to start without a jump in the twist,
            twist(t) = -lambda e1 + lambda e1(0) exp(-mu_s t) (Mansard & Chaumette 2007); needs ``t``.
        max_linear: optional limit on |vx|, |vy|, |vz| (m/s); with ``max_angular`` the twist is
            scaled by one common factor, so its direction is kept.
        max_angular: optional limit on |wx|, |wy|, |wz| (rad/s).

    Example:
        >>> twist = IBVS(interaction="current", gain=0.5).control(xy, Z, xy_star, Z_star)
    """

    def __init__(
        self,
        interaction: str = "current",
        gain: Gain = 0.5,
        *,
        rcond: float = 1e-6,
        damping: float = 0.0,
        continuous_start: float | None = None,
        max_linear: float | None = None,
        max_angular: float | None = None,
    ) -> None:
        if not isinstance(interaction, str) or interaction not in INTERACTIONS:
            raise ValueError(f"interaction must be one of {sorted(INTERACTIONS)}, got {interaction!r}")
        check_rcond_damping(rcond, damping)
        if continuous_start is not None:
            continuous_start = as_float(continuous_start, "continuous_start", low=0.0, low_open=True, unit="1/s")
        self.interaction = interaction
        self.gain = check_gain(gain)
        self.rcond = float(rcond)
        self.damping = float(damping)
        self.continuous_start = continuous_start
        self.max_linear = check_limit(max_linear, "max_linear")
        self.max_angular = check_limit(max_angular, "max_angular")
        self._mode = INTERACTIONS[interaction]
        self._gain_params = gain_parameters(self.gain)
        self._e1_initial: np.ndarray | None = None
        # e1 and the gain of the last call (scratch, reused from call to call)
        self._e1, self._lam = np.empty((0, 6)), np.empty(0)
        self._desired_seen: tuple[Any, ...] = ()  # (xy_star, Z_star, b, n, checked star, checked zs) of the last call
        #: The feature error s - s* of the last call, (2N,) or (B, 2N).
        self.error: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"IBVS(interaction={self.interaction!r}, gain={self.gain!r})"

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the continuous-start memory e1(0), for all rows or for the rows in ``mask`` (B,)."""
        if mask is None or self._e1_initial is None:
            self._e1_initial = None
        else:
            self._e1_initial[np.asarray(mask, dtype=bool)] = np.nan

    def control(
        self,
        xy: np.ndarray,
        Z: np.ndarray | float | None,
        xy_star: np.ndarray,
        Z_star: np.ndarray | float | None = None,
        t: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """The camera twist for the current and desired features.

        Args:
            xy: (N, 2) or (B, N, 2) current normalized features.
            Z: (N,) or (B, N) current depths, m, or a scalar for all points; may be None for
                ``interaction="desired"``.
            xy_star: desired normalized features, the same shape as ``xy`` (or (N, 2) for all rows).
            Z_star: desired depths, m; may be None for ``interaction="current"``.
            t: time since the start, s, for the continuous start (a scalar or (B,)).

        Returns:
            (6,) or (B, 6) twist (vx, vy, vz [m/s], wx, wy, wz [rad/s]) in the camera frame.

        Raises:
            ValueError: on bad shapes, non-finite input, a missing depth, or a point behind or too
                close to the camera.
        """
        pts, single = as_points(xy, "xy")
        b, n = pts.shape[0], pts.shape[1]
        star, zs = self._desired(xy_star, Z_star, b, n)
        z = self._depths(Z, "Z", "current depths", kernels.MODE_DESIRED, b, n)
        smooth = self.continuous_start is not None
        twist, err = np.empty((b, 6)), np.empty((b, 2 * n))
        if self._lam.shape[0] != b:
            self._e1, self._lam = np.empty((b, 6)), np.empty(b)
        e1, lam = self._e1, self._lam
        status, row = kernels.ibvs_law(
            pts,
            z,
            star,
            zs,
            self._mode,
            self.damping,
            self.rcond,
            *self._gain_params,
            math.inf if smooth else self.max_linear,
            math.inf if smooth else self.max_angular,
            MIN_DEPTH,
            MAX_XY,
            twist,
            e1,
            lam,
            err,
        )
        if status != OK:
            raise_status(status, row, single)
        if smooth:
            twist += self._continuous_start_term(e1, lam, b, t)
            twist = kernels.saturate(twist, self.max_linear, self.max_angular)
        self.error = err[0] if single else err
        return twist[0] if single else twist

    def _desired(
        self, xy_star: np.ndarray, Z_star: np.ndarray | float | None, b: int, n: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """The desired features and depths as the kernel takes them, shape-checked (values: by the kernel).

        A servo passes the same desired arrays at every call: when they are the arrays of the last call
        and were taken without a copy (float64 ndarrays: the kernel reads the caller's memory, so a change
        in place is still seen), their checked views are reused instead of being checked again.
        """
        seen = self._desired_seen
        if seen and seen[0] is xy_star and seen[1] is Z_star and seen[2] == b and seen[3] == n:
            star_seen: np.ndarray = seen[4]
            zs_seen: np.ndarray = seen[5]
            return star_seen, zs_seen
        star, _ = as_points(xy_star, "xy_star")
        if star.shape[1] != n or star.shape[0] not in (1, b):
            raise ValueError(f"xy_star must have shape ({n}, 2) or ({b}, {n}, 2), got {np.shape(xy_star)}")
        zs = self._depths(Z_star, "Z_star", "desired depths", kernels.MODE_CURRENT, b, n)
        if taken_as_is(xy_star) and (Z_star is None or type(Z_star) in (float, int) or taken_as_is(Z_star)):
            self._desired_seen = (xy_star, Z_star, b, n, star, zs)
        else:
            self._desired_seen = ()
        return star, zs

    def _depths(self, Z: object, name: str, what: str, needless_in: int, b: int, n: int) -> np.ndarray:
        """Depths as the kernel takes them; None only where the mode ``needless_in`` does not read them."""
        if Z is None:
            if self._mode != needless_in:
                raise ValueError(f"{name} ({what}) is required for interaction={self.interaction!r}")
            return np.ones((1, n))
        return as_depths(Z, b, n, name)  # type: ignore[arg-type]

    def _continuous_start_term(self, e1: np.ndarray, lam: np.ndarray, b: int, t: object) -> np.ndarray:
        if t is None:
            raise ValueError("t (time since the start, s) is required when continuous_start is set")
        tt = as_array(t, "t")
        if tt.size not in (1, b):
            raise ValueError(f"t must be a scalar or have {b} entries, got shape {tt.shape}")
        tt = np.broadcast_to(tt.reshape(-1), (b,))
        if not np.isfinite(tt).all() or (tt < 0).any():
            raise ValueError(f"t must be finite and >= 0, got {t}")
        if self._e1_initial is None or self._e1_initial.shape != e1.shape:
            self._e1_initial = e1.copy()
        fresh = np.isnan(self._e1_initial[:, 0])
        self._e1_initial[fresh] = e1[fresh]
        mu = self.continuous_start
        assert mu is not None  # the caller checks it
        decay = np.exp(-mu * tt)
        return (lam * decay)[:, None] * self._e1_initial
