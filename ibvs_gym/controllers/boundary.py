"""IBVS with an image-boundary potential, projected so that it never slows the main task.

A point closer than ``margin_px`` to the image border feels a repulsive potential,
V = sum 1/2 ((d0 - d) / d0)^2 over the coordinates with d < d0, d a coordinate's distance to a border
in normalized units and d0 the margin: a quadratic barrier, whose gradient stays bounded (1/d0) in a
sampled loop, where Khatib's 1/d form (FIRAS) is stiff enough at a few pixels to saturate the twist
(measured: with it more points were lost than without). Its gradient in the camera twist is
g = L^T dV/ds (V' = dV/ds L v).
With four points L (8 x 6) has full column rank, so the classical null-space projector I - L^+ L is
zero and leaves no room for a secondary task (ViSP's ``vpServo::secondaryTask`` then does nothing).
The norm of the error leaves five directions free instead: the secondary twist is

    v2 = -mu P g,   P = I - (L^T e)(L^T e)^T / ||L^T e||^2

(Marey & Chaumette's large projection operator for ||e||), so e^T L v2 = 0 and d||e||^2/dt is the
main task's alone, while the points are pushed away from the border. Near convergence (||L^T e||
small) the projector is undefined and the potential is zero there anyway (every point near its goal,
inside the image): v2 is then dropped.

References:
    Marey & Chaumette, "A new large projection operator for the redundancy framework", ICRA 2010
    (the projector of the error norm); Chaumette & Hutchinson, "Visual servo control, Part II", IEEE RAM
    2007, sec. "Task redundancy"; Khatib, "Real-time obstacle avoidance for manipulators and mobile
    robots", IJRR 1986 (the potential).
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import as_float, check_limit
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers import kernels
from ibvs_gym.controllers.ibvs import IBVS
from ibvs_gym.features.points import point_interaction_matrix

#: ||L^T e|| below this (normalized units / s) drops the secondary task (the projector's singularity).
MIN_PROJECTION_NORM = 1e-9


class BoundaryIBVS:
    """IBVS plus a projected image-boundary potential (see the module docstring).

    Args:
        camera: the image (its bounds in normalized units).
        gain: lambda (1/s) of the main task.
        interaction: IBVS's interaction choice for the main task ("current", "desired", "mean", "mpj").
        margin_px: d0, the distance to the border where the potential starts, px.
        potential_gain: mu * k, the secondary task's gain (1/s, normalized units).
        max_linear, max_angular: optional limits (m/s, rad/s), applied by one common factor to the sum.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        gain: float = 1.0,
        *,
        interaction: str = "current",
        margin_px: float = 40.0,
        potential_gain: float = 1e-3,
        max_linear: float | None = None,
        max_angular: float | None = None,
    ) -> None:
        if not isinstance(camera, PinholeCamera):
            raise TypeError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        self.main = IBVS(interaction, gain)
        self.gain, self.interaction, self.camera = self.main.gain, interaction, camera
        self.margin_px = as_float(
            margin_px, "margin_px", low=0.0, high=0.5 * min(camera.width, camera.height), low_open=True
        )
        self.potential_gain = as_float(potential_gain, "potential_gain", low=0.0, high=1e6)
        self.max_linear = check_limit(max_linear, "max_linear")
        self.max_angular = check_limit(max_angular, "max_angular")
        c = camera
        #: Normalized image bounds ((x_min, x_max), (y_min, y_max)) and the margin d0 per axis.
        self.bounds = np.array([[-c.cx / c.fx, (c.width - c.cx) / c.fx], [-c.cy / c.fy, (c.height - c.cy) / c.fy]])
        self.d0 = np.array([self.margin_px / c.fx, self.margin_px / c.fy])
        self.error: np.ndarray | None = None
        #: The secondary twist of the last call, (6,) or (B, 6).
        self.secondary: np.ndarray | None = None

    def __repr__(self) -> str:
        return (
            f"BoundaryIBVS(gain={self.gain!r}, interaction={self.interaction!r}, margin_px={self.margin_px!r}, "
            f"potential_gain={self.potential_gain!r})"
        )

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Nothing to forget: the law is memoryless (the protocol's ``reset``)."""
        del mask

    def potential_gradient(self, xy: np.ndarray) -> np.ndarray:
        """dV/ds (B, 2N) of the boundary potential at features (B, N, 2): V = sum 1/2 ((d0 - d) / d0)^2 over
        the coordinates with d < d0 (d their distance to a border, normalized units)."""
        grad = np.zeros_like(xy)
        for axis in range(2):
            lo, hi = self.bounds[axis]
            d0 = self.d0[axis]
            for dist, sign in ((xy[..., axis] - lo, 1.0), (hi - xy[..., axis], -1.0)):
                # dV/dd = -(d0 - d) / d0^2 inside the margin, dd/dx = sign
                grad[..., axis] += sign * np.where(dist < d0, -(d0 - dist) / d0**2, 0.0)
        return grad.reshape(xy.shape[0], -1)

    def control(
        self,
        xy: np.ndarray,
        Z: np.ndarray | float | None,
        xy_star: np.ndarray,
        Z_star: np.ndarray | float | None = None,
        t: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """The twist (6,) or (B, 6): IBVS's, plus the projected potential's (arguments as ``IBVS.control``;
        the projection uses L(s, Z), so ``Z`` is required)."""
        v1 = np.atleast_2d(self.main.control(xy, Z, xy_star, Z_star, t=t))
        pts = np.asarray(xy, dtype=np.float64)
        single = pts.ndim == 2
        pts = pts[None] if single else pts
        b, n = pts.shape[:2]
        if Z is None:
            raise ValueError("Z is required: the projection of the potential uses L(s, Z)")
        z = np.broadcast_to(np.asarray(Z, dtype=np.float64), (b, n))
        L = point_interaction_matrix(pts, z)
        assert self.main.error is not None  # set by the main task's control call
        e = np.atleast_2d(self.main.error).reshape(b, 2 * n)
        g = np.einsum("bji,bj->bi", L, self.potential_gradient(pts))  # L^T dV/ds
        a = np.einsum("bji,bj->bi", L, e)  # L^T e
        norm2 = (a * a).sum(axis=1)
        ok = norm2 > MIN_PROJECTION_NORM**2
        proj = g - a * ((a * g).sum(axis=1) / np.where(ok, norm2, 1.0))[:, None]
        v2 = np.where(ok[:, None], -self.potential_gain * proj, 0.0)
        twist = kernels.saturate(np.ascontiguousarray(v1 + v2), self.max_linear, self.max_angular)
        self.error = e[0] if single else e
        self.secondary = v2[0] if single else v2
        return twist[0] if single else twist
