"""Homography-based visual servoing (Benhimane & Malis 2007): no depth, no model of the target.

The Euclidean homography H between the desired and the current image of a plane (x ~ H x* in
normalized coordinates) is H = R + t n*^T / d*, with (R, t) the desired camera frame seen from the
current one and n*, d* the plane's normal and distance in the desired frame. It is estimated from the
point correspondences alone (OpenCV's ``findHomography``; K = I in normalized coordinates) and scaled
to its middle singular value, which is 1 for a Euclidean homography, with the sign that puts the
reference point in front of the camera. The errors

    e_v = (H - I) m*,     e_w = vee(H - H^T)

(m* = (x*, y*, 1), a reference point of the desired image: the desired points' centroid) vanish only
at H = I, and the law v = lambda_v e_v, w = lambda_w e_w drives them there without any depth: for a
pure translation e_v = t (n*^T m*) / d*, a positive multiple of t; for a pure rotation
e_w = 2 sin(theta) u. The signs are those of this package's convention (the camera's twist in its own
frame, points moving as X_dot = -v - w x X); ``tests/test_homography_vs.py`` checks the convergence
from the nominal tier and from 170 deg about the optical axis, with no depth given.

References:
    S. Benhimane, E. Malis, "Homography-based 2D visual tracking and servoing", IJRR 26(7), 2007,
    sec. 4 (the control law and its error).
"""

from __future__ import annotations

import cv2
import numpy as np

from ibvs_gym._checks import as_point_pair, check_limit
from ibvs_gym.controllers import kernels
from ibvs_gym.controllers.gains import check_constant_gain
from ibvs_gym.controllers.hybrid import check_on_failure, per_camera


def euclidean_homography(xy: np.ndarray, xy_star: np.ndarray) -> np.ndarray:
    """H (3, 3), x ~ H x*, of planar points (N >= 4, normalized) scaled to its middle singular value and
    signed so that the desired centroid maps in front of the camera.

    Raises:
        ValueError: if the points give no homography (fewer than 4, or degenerate).
    """
    H, _ = cv2.findHomography(xy_star, xy, 0)
    if H is None or not np.isfinite(H).all():
        raise ValueError("xy: no homography between the current and desired points (collinear or too few)")
    s = np.linalg.svd(H, compute_uv=False)
    H = H / s[1]
    if (H @ np.r_[xy_star.mean(axis=0), 1.0])[2] < 0:
        H = -H
    return H


class HomographyVS:
    """Benhimane & Malis's homography-based servo of a planar target (see the module docstring).

    Args:
        gain: lambda_v (1/s), the translation's gain.
        gain_rotation: lambda_w (1/s); None: the same as ``gain``.
        max_linear, max_angular: optional limits (m/s, rad/s), applied by one common factor.
        on_failure: "raise" (a ValueError) or "zero" (a zero twist for a camera whose points give no
            homography; ``failed`` says which), as HybridVS.
    """

    def __init__(
        self,
        gain: float = 1.0,
        gain_rotation: float | None = None,
        *,
        max_linear: float | None = None,
        max_angular: float | None = None,
        on_failure: str = "raise",
    ) -> None:
        self.on_failure = check_on_failure(on_failure)
        self.gain = check_constant_gain(gain)
        self.gain_rotation = self.gain if gain_rotation is None else check_constant_gain(gain_rotation)
        self.max_linear = check_limit(max_linear, "max_linear")
        self.max_angular = check_limit(max_angular, "max_angular")
        self.failed: np.ndarray | None = None
        #: The last call's error (e_v, e_w), (6,) or (B, 6).
        self.error: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"HomographyVS(gain={self.gain!r}, gain_rotation={self.gain_rotation!r})"

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Nothing to forget (the protocol's ``reset``)."""
        del mask

    def control(
        self,
        xy: np.ndarray,
        Z: np.ndarray | float | None,
        xy_star: np.ndarray,
        Z_star: np.ndarray | float | None = None,
        t: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """The camera twist (6,) or (B, 6) for (N, 2) or (B, N, 2) normalized points of a plane, N >= 4.

        Z, Z_star and t are unused: the law needs no depth (the protocol's signature).

        Raises:
            ValueError: on bad shapes or values, fewer than 4 points, or no homography.
        """
        del Z, Z_star, t
        pts, star, single = as_point_pair(xy, xy_star)
        b, n = pts.shape[:2]
        if n < 4:
            raise ValueError(f"xy: the homography needs at least 4 points, got {n}")
        twist, errors, self.failed = per_camera(lambda i: self._one(pts[i], star[i]), b, self.on_failure)
        self.error = errors[0] if single else errors
        twist = kernels.saturate(twist, self.max_linear, self.max_angular)
        return twist[0] if single else twist

    def _one(self, xy: np.ndarray, xy_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(twist, error (e_v, e_w)) of one camera."""
        H = euclidean_homography(xy, xy_star)
        m_star = np.r_[xy_star.mean(axis=0), 1.0]
        A = H - H.T
        e = np.r_[(H - np.eye(3)) @ m_star, A[2, 1], A[0, 2], A[1, 0]]
        return np.r_[self.gain * e[:3], self.gain_rotation * e[3:]], e
