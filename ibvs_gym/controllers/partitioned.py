"""Partitioned IBVS (Corke & Hutchinson 2001): the optical-axis motion from two image features of its own.

Classical IBVS couples rotation about the optical axis with translation along it: with L(s, Z) a
pure rotation theta about the axis makes the camera retreat to Z*/cos(theta/2), to infinity at 180 deg
(Chaumette 1998). The partitioned law takes the two z-axis velocities from features that see them
directly and leaves the other four to IBVS:

- theta_z, the angle of the directed segment between the two points farthest apart in the desired
  image (the longest segment, for conditioning, as the paper advises). A rotation w_z about the
  optical axis turns every image segment by -w_z, so ``w_z = gain_rz * wrap(theta_z - theta_z*)``
  makes theta_z follow exp(-gain_rz t), through 180 deg as well (the wrap picks one way round).
- sigma, the square root of the area of the polygon of the points (taken in their angular order
  about the centroid of the desired image, so the point order does not matter), which scales as 1/Z.
  ``v_z = gain_z * Zbar * ln(sigma*/sigma)``, Zbar the mean desired depth (the mean current depth when
  none is given): ln sigma follows exp(-gain_z t) near the goal. The paper's v_z = gamma ln(sigma*/sigma)
  has gamma = gain_z * Zbar, here expressed as a rate (1/s) like the other gains.
- the rest, ``(vx, vy, wx, wy) = -gain * L_xy^+ e_xy``, L_xy the columns (vx, vy, wx, wy) of the
  point interaction matrix, on the error that the z motions leave: ``e_xy = s - k R(alpha) s*``, the
  desired features turned by alpha = theta_z - theta_z* and scaled by k = sigma / sigma* about the
  principal point (what w_z and v_z do to an image). The paper writes the same part as
  ``-L_xy^+ (gain * e + L_z (v_z, w_z))`` (``residual="paper"``), L_z the columns (vz, wz), which agrees
  with it to first order near the goal. Far from it the two differ: after a pure rotation alpha the
  paper's residual keeps a tangential pattern gain * (sin alpha - alpha) r, which a near-singular L_xy
  (vx against wy) turns into a lateral motion that feeds itself; measured from 170 deg about the axis
  (gain 0.5): "paper" leaves the axis by 0.53 m and dips to 0.54 m depth, "consistent" stays on the axis.

Conventions as ``IBVS``: normalized features, twists (vx, vy, vz, wx, wy, wz) in the camera frame,
m/s and rad/s, batched over a leading axis B.

References:
    Corke & Hutchinson, "A new partitioned approach to image-based visual servo control", IEEE T-RA
    17(4), 2001, sec. III (eqs. 7-9: the partition; sec. III-A, B: theta_z and sigma).
    Chaumette & Hutchinson, "Visual servo control, Part II: Advanced approaches", IEEE RAM 2007,
    sec. "Partitioned approaches".
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import as_checked_depths, as_float, as_point_pair, check_limit, check_rcond_damping
from ibvs_gym.controllers import kernels
from ibvs_gym.controllers.gains import check_constant_gain
from ibvs_gym.controllers.law import lstsq
from ibvs_gym.features.points import point_interaction_matrix

#: The interaction matrices the (vx, vy, wx, wy) part may use (as IBVS's, without "mpj").
INTERACTIONS = ("current", "desired", "mean")
_XY_COLUMNS, _Z_COLUMNS = [0, 1, 3, 4], [2, 5]
#: sigma is floored here (normalized units): the points collinear or merged leave no area to servo.
MIN_SIGMA = 1e-9


def _layout(xy_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, 2) indices (i, j) of the longest desired segment (ties: the first pair in row-major order)
    and (B, N) the points' order by angle about the desired centroid."""
    d = np.linalg.norm(xy_star[:, :, None, :] - xy_star[:, None, :, :], axis=-1)
    n = xy_star.shape[1]
    flat = np.argmax(d.reshape(d.shape[0], -1), axis=1)
    pair = np.stack([flat // n, flat % n], axis=1)
    c = xy_star - xy_star.mean(axis=1, keepdims=True)
    order = np.argsort(np.arctan2(c[..., 1], c[..., 0]), axis=1, kind="stable")
    return pair, order


def segment_angle(xy: np.ndarray, pair: np.ndarray) -> np.ndarray:
    """(B,) angle of the directed segment from point pair[:, 0] to point pair[:, 1], rad."""
    rows = np.arange(xy.shape[0])
    d = xy[rows, pair[:, 1]] - xy[rows, pair[:, 0]]
    return np.arctan2(d[:, 1], d[:, 0])


def polygon_sigma(xy: np.ndarray, order: np.ndarray) -> np.ndarray:
    """(B,) square root of the polygon's area |shoelace| / 2, vertices in ``order`` (normalized units)."""
    p = np.take_along_axis(xy, order[..., None], axis=1)
    q = np.roll(p, -1, axis=1)
    area = 0.5 * np.abs((p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1]).sum(axis=1))
    return np.sqrt(np.maximum(area, MIN_SIGMA**2))


class PartitionedIBVS:
    """Corke & Hutchinson's partitioned IBVS for n >= 3 normalized point features (see the module docstring).

    Args:
        gain: lambda (1/s) of the (vx, vy, wx, wy) part.
        gain_z: the rate (1/s) of ln sigma, the translation along the optical axis (default: ``gain``).
        gain_rz: the rate (1/s) of theta_z, the rotation about the optical axis (default: ``gain``).
        interaction: the L_xy, L_z used by the four-axis part: "current" (L(s, Z), as the paper),
            "desired" (L(s*, Z*)) or "mean".
        residual: the error of the four-axis part, "consistent" (e_xy, the default) or "paper"
            (gain * e + L_z (v_z, w_z), Corke & Hutchinson's eq. 9); see the module docstring.
        rcond, damping: of the least squares on L_xy (as IBVS's).
        max_linear, max_angular: optional limits (m/s, rad/s), applied by one common factor.

    Example:
        >>> twist = PartitionedIBVS(gain=0.5).control(xy, Z, xy_star, Z_star)
    """

    def __init__(
        self,
        gain: float = 0.5,
        *,
        gain_z: float | None = None,
        gain_rz: float | None = None,
        interaction: str = "current",
        residual: str = "consistent",
        rcond: float = 1e-6,
        damping: float = 0.0,
        max_linear: float | None = None,
        max_angular: float | None = None,
    ) -> None:
        if not isinstance(interaction, str) or interaction not in INTERACTIONS:
            raise ValueError(f"interaction must be one of {list(INTERACTIONS)}, got {interaction!r}")
        self.gain = check_constant_gain(gain)
        self.gain_z = self.gain if gain_z is None else as_float(gain_z, "gain_z", low=0.0, high=1e6, low_open=True)
        self.gain_rz = self.gain if gain_rz is None else as_float(gain_rz, "gain_rz", low=0.0, high=1e6, low_open=True)
        if residual not in ("consistent", "paper"):
            raise ValueError(f"residual must be 'consistent' or 'paper', got {residual!r}")
        self.residual = residual
        check_rcond_damping(rcond, damping)
        self.interaction, self.rcond, self.damping = interaction, float(rcond), float(damping)
        self.max_linear = check_limit(max_linear, "max_linear")
        self.max_angular = check_limit(max_angular, "max_angular")
        #: The feature error s - s* of the last call, (2N,) or (B, 2N).
        self.error: np.ndarray | None = None

    def __repr__(self) -> str:
        return (
            f"PartitionedIBVS(gain={self.gain!r}, gain_z={self.gain_z!r}, gain_rz={self.gain_rz!r}, "
            f"residual={self.residual!r})"
        )

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Nothing to forget: the law is memoryless (the protocol's ``reset``)."""
        del mask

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
            xy: (N, 2) or (B, N, 2) current normalized features, N >= 3.
            Z: (N,) or (B, N) current depths, m, or a scalar; may be None for ``interaction="desired"``
                when ``Z_star`` is given.
            xy_star: desired normalized features, the same shape as ``xy`` (or (N, 2) for all rows).
            Z_star: desired depths, m; required for "desired" and "mean".
            t: unused (the protocol's time since the start).

        Returns:
            (6,) or (B, 6) twist (vx, vy, vz [m/s], wx, wy, wz [rad/s]) in the camera frame.

        Raises:
            ValueError: on bad shapes, non-finite input, fewer than 3 points, a missing depth, or a point
                behind or too close to the camera.
        """
        del t
        pts, star_b, single = as_point_pair(xy, xy_star)
        b, n = pts.shape[:2]
        if n < 3:
            raise ValueError(f"xy: partitioned IBVS needs at least 3 points (an area), got {n}")
        need_z, need_star = self.interaction != "desired", self.interaction != "current"
        z = self._depths(Z, b, n, "Z", need_z or Z_star is None)
        zs = self._depths(Z_star, b, n, "Z_star", need_star)
        pair, order = _layout(star_b)
        d_theta = segment_angle(pts, pair) - segment_angle(star_b, pair)
        d_theta = np.arctan2(np.sin(d_theta), np.cos(d_theta))  # wrap to [-pi, pi]
        log_ratio = np.log(polygon_sigma(star_b, order) / polygon_sigma(pts, order))  # ln(sigma* / sigma)
        ref = zs if zs is not None else z
        assert ref is not None  # _depths required Z when Z_star is None
        z_bar = ref.mean(axis=1)
        v_z = self.gain_z * np.broadcast_to(z_bar, (b,)) * log_ratio
        w_z = self.gain_rz * d_theta
        L = self._interaction(pts, z, star_b, zs)
        e = (pts - star_b).reshape(b, 2 * n)
        if self.residual == "paper":
            rhs = self.gain * e + (L[:, :, _Z_COLUMNS] @ np.stack([v_z, w_z], axis=1)[..., None])[..., 0]
        else:  # s - k R(alpha) s*, k = sigma / sigma*
            k, c, s_ = np.exp(-log_ratio), np.cos(d_theta), np.sin(d_theta)
            turned = np.stack([c[:, None] * star_b[..., 0] - s_[:, None] * star_b[..., 1],
                               s_[:, None] * star_b[..., 0] + c[:, None] * star_b[..., 1]], axis=-1)  # fmt: skip
            rhs = self.gain * (pts - k[:, None, None] * turned).reshape(b, 2 * n)
        v_xy = -lstsq(np.ascontiguousarray(L[:, :, _XY_COLUMNS]), rhs, self.rcond, self.damping)
        twist = np.empty((b, 6))
        twist[:, _XY_COLUMNS] = v_xy
        twist[:, 2], twist[:, 5] = v_z, w_z
        twist = kernels.saturate(twist, self.max_linear, self.max_angular)
        self.error = e[0] if single else e
        return twist[0] if single else twist

    def _depths(self, value: np.ndarray | float | None, b: int, n: int, name: str, needed: bool) -> np.ndarray | None:
        if value is None:
            if needed:
                raise ValueError(f"{name} is required for interaction={self.interaction!r}")
            return None
        return as_checked_depths(value, b, n, name)

    def _interaction(
        self, pts: np.ndarray, z: np.ndarray | None, star: np.ndarray, zs: np.ndarray | None
    ) -> np.ndarray:
        b, n = pts.shape[:2]
        if self.interaction == "current":
            assert z is not None
            return point_interaction_matrix(pts, np.broadcast_to(z, (b, n)))
        assert zs is not None
        L_star = point_interaction_matrix(star, np.broadcast_to(zs, (b, n)))
        if self.interaction == "desired":
            return L_star
        assert z is not None
        return 0.5 * (point_interaction_matrix(pts, np.broadcast_to(z, (b, n))) + L_star)
