"""Second-order (acceleration-level) IBVS: the error obeys e'' + Kd e' + Kp e = 0.

With a static target e' = L v, so e'' = L a + L' v (a = dv/dt the camera acceleration, L' the
interaction matrix's rate along the motion). Asking e'' = -Kd e' - Kp e gives

    a = L^+ (-Kd L v - Kp e - L' v),

which this controller integrates into the twist it commands, v <- v + a dt, with optional per-axis
acceleration limits (a camera or an arm that cannot change its velocity at once). With Kd = 2 sqrt(Kp)
(the default) each error component near the goal follows the critically damped closed form
e(t) = (e0 + (e'0 + w e0) t) exp(-w t), w = sqrt(Kp). L' is the directional derivative of the point
interaction matrix along (s', Z') = (L v, the depths' rate -v_z + Z (w_y x - w_x y)), by a central
difference of step 1e-6 s (exact to that order; a closed form would only re-derive the same terms).

References:
    Chaumette & Hutchinson, "Visual servo control, Part II", IEEE RAM 2007, sec. "Second-order
    schemes"; Siciliano, Sciavicco, Villani & Oriolo, "Robotics: Modelling, Planning and Control",
    Springer 2009, sec. 10.7 (image-based control at the acceleration level).
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym._checks import as_checked_depths, as_float, as_point_pair, as_twist_batch, check_limit
from ibvs_gym.controllers.law import lstsq
from ibvs_gym.features.points import point_interaction_matrix

_H = 1e-6  # s, the central difference of L along the motion


def depth_rate(xy: np.ndarray, Z: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """dZ/dt (B, N) of static points under the camera twist (B, 6): -v_z + Z (w_y x - w_x y)."""
    v_z, w_x, w_y = twist[:, None, 2], twist[:, None, 3], twist[:, None, 4]
    return -v_z + Z * (w_y * xy[..., 0] - w_x * xy[..., 1])


class SecondOrderIBVS:
    """IBVS at the acceleration level (see the module docstring); stateful: it holds the twist it commands.

    Args:
        kp: Kp (1/s^2).
        kd: Kd (1/s); default 2 sqrt(Kp), critical damping.
        dt: the control period, s (the twist's integration step).
        max_linear_accel, max_angular_accel: optional per-axis acceleration limits (m/s^2, rad/s^2).
        max_linear, max_angular: optional twist limits (m/s, rad/s), applied per axis to the integrated twist.
    """

    def __init__(
        self,
        kp: float = 4.0,
        *,
        kd: float | None = None,
        dt: float = 0.04,
        max_linear_accel: float | None = None,
        max_angular_accel: float | None = None,
        max_linear: float | None = None,
        max_angular: float | None = None,
    ) -> None:
        self.kp = as_float(kp, "kp", low=0.0, high=1e6, low_open=True, unit="1/s^2")
        self.kd = 2.0 * math.sqrt(self.kp) if kd is None else as_float(kd, "kd", low=0.0, high=1e6, unit="1/s")
        self.gain = self.kp
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self.accel_limits = np.r_[
            np.full(3, check_limit(max_linear_accel, "max_linear_accel")),
            np.full(3, check_limit(max_angular_accel, "max_angular_accel")),
        ]
        self.twist_limits = np.r_[
            np.full(3, check_limit(max_linear, "max_linear")), np.full(3, check_limit(max_angular, "max_angular"))
        ]
        self._v: np.ndarray | None = None
        self.error: np.ndarray | None = None
        #: The acceleration of the last call, (6,) or (B, 6).
        self.acceleration: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"SecondOrderIBVS(kp={self.kp!r}, kd={self.kd!r})"

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stop the rows in ``mask`` (B,) (all if None): their commanded twist restarts at zero."""
        if mask is None or self._v is None:
            self._v = None
        else:
            self._v[np.asarray(mask, dtype=bool)] = 0.0

    def control(
        self,
        xy: np.ndarray,
        Z: np.ndarray | float,
        xy_star: np.ndarray,
        Z_star: np.ndarray | float | None = None,
        t: float | np.ndarray | None = None,
        applied: np.ndarray | None = None,
    ) -> np.ndarray:
        """The twist to command now, (6,) or (B, 6): the last one plus dt times the acceleration.

        Args:
            xy, Z, xy_star: as ``IBVS.control`` (interaction "current"); ``Z_star``, ``t`` unused.
            applied: (B, 6) the twist the camera has now (default: this controller's last command).
        """
        del Z_star, t
        pts, star, single = as_point_pair(xy, xy_star)
        b, n = pts.shape[:2]
        z = as_checked_depths(Z, b, n, "Z")
        if applied is not None:
            v = as_twist_batch(applied, b, "applied")
        elif self._v is not None and self._v.shape[0] == b:
            v = self._v
        else:
            v = np.zeros((b, 6))
        L = point_interaction_matrix(pts, z)
        e = (pts - star).reshape(b, 2 * n)
        s_dot = np.einsum("bij,bj->bi", L, v).reshape(b, n, 2)
        z_dot = depth_rate(pts, z, v)
        L_dot = (
            point_interaction_matrix(pts + _H * s_dot, z + _H * z_dot)
            - point_interaction_matrix(pts - _H * s_dot, z - _H * z_dot)
        ) / (2 * _H)
        rhs = -self.kd * np.einsum("bij,bj->bi", L, v) - self.kp * e - np.einsum("bij,bj->bi", L_dot, v)
        acc = np.clip(lstsq(L, rhs), -self.accel_limits, self.accel_limits)
        twist = np.clip(v + self.dt * acc, -self.twist_limits, self.twist_limits)
        self._v = twist.copy()
        self.error, self.acceleration = (e[0], acc[0]) if single else (e, acc)
        return twist[0] if single else twist
