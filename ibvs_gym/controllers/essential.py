"""The camera displacement between a desired and a current view of a scene that no plane holds: the essential
matrix of their correspondences, its pose, and the points' depths, scaled by a depth prior.

The essential matrix E = [t]x R of normalized correspondences (x ~ R x* + t up to depth, x the current
point, x* the desired one) gives the rotation and the translation's direction; ``cv2.findEssentialMat``
(Nister's five-point solver inside OpenCV's USAC, whose local optimisation refits E on the inliers: plain
RANSAC kept a wrong E on one noise-free view of 20 and was 4 times less precise under noise, measured in
``tests/test_steps_scene.py``) fits it and ``cv2.recoverPose`` picks, of E's four (R, t), the one
that puts the most points in front of both cameras, and triangulates them. The translation's length is
not in E: it comes from the depth prior Z*, the scene's depth on the desired camera's optical axis, which
the triangulated points' mean desired depth (10 % trimmed at each end) is scaled to: the mean plane of a
relief whose points fall on its levels evenly, as the steps scene's do on average (a median would pick one
level of a two-level relief).

E is defined by the parallax, which vanishes with the translation: near the goal (or for a planar scene,
where E is not unique) the points are explained by one homography, the images of a plane at any depth. When
a homography fits every point within ``threshold`` (its least squares on all of them, 90 % of the residuals
within), the displacement is the decomposed homography's instead (``hybrid.homography_decomposition``,
scaled by the prior as the keypoint PBVS is: a virtual plane through the points), the model choice of
Torr's GRIC reduced to its rule of thumb: the simpler model wins when it explains the data.

References:
    Nister, "An efficient solution to the five-point relative pose problem", IEEE T-PAMI 26(6), 2004;
    Hartley & Zisserman, "Multiple View Geometry", 2nd ed., sec. 9.6 (the four solutions, the cheirality);
    Torr, "Geometric motion segmentation and model selection", Phil. Trans. R. Soc. A 356, 1998 (GRIC);
    Malis & Chaumette, "2 1/2 D visual servoing with respect to unknown objects through a new estimation
    scheme of camera displacement", IJCV 37(1), 2000 (the virtual plane of a non-planar object).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.stats import trim_mean

from ibvs_gym._checks import as_float


@dataclass(frozen=True)
class Displacement:
    """The desired camera frame in the current one, X = R X* + t, with each point's depths.

    Attributes:
        R: (3, 3) rotation.
        t: (3,) translation, m (its length from the depth prior).
        z: (N,) the points' depths in the current camera, m.
        z_star: (N,) their depths in the desired camera, m.
        model: "essential" or "homography" (which model explained the points).
    """

    R: np.ndarray
    t: np.ndarray
    z: np.ndarray
    z_star: np.ndarray
    model: str


def homography_residuals(xy: np.ndarray, xy_star: np.ndarray) -> np.ndarray:
    """(N,) each point's distance (normalized) to its desired point mapped by the least-squares homography of
    all of them (x ~ H x*); infinite when they give none."""
    H, _ = cv2.findHomography(xy_star, xy, 0)
    if H is None or not np.isfinite(H).all():
        return np.full(len(xy), np.inf)
    p = np.c_[xy_star, np.ones(len(xy_star))] @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.linalg.norm(p[:, :2] / p[:, 2:] - xy, axis=1)
    return np.where(np.isfinite(r), r, np.inf)


def displacement(xy: np.ndarray, xy_star: np.ndarray, depth: float, threshold: float = 0.01) -> Displacement:
    """The displacement (see the module docstring) of N >= 5 normalized correspondences.

    Args:
        xy: (N, 2) the current points, normalized.
        xy_star: (N, 2) their desired points, normalized.
        depth: the depth prior Z*, m (> 0).
        threshold: RANSAC's and the homography test's distance, in normalized units (0.01: 1.4 px at the
            keypoint envs' 160 px wide images).

    Raises:
        ValueError: with fewer than 5 points, when no model explains them, or no point is in front of both
            cameras.
    """
    from ibvs_gym.controllers.hybrid import homography_decomposition, plane_depths

    xy = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    xy_star = np.ascontiguousarray(xy_star, dtype=np.float64).reshape(-1, 2)
    depth = as_float(depth, "depth", low=0.0, low_open=True, unit="m")
    threshold = as_float(threshold, "threshold", low=0.0, low_open=True)
    if len(xy) < 5 or xy.shape != xy_star.shape:
        raise ValueError(f"xy, xy_star: need the same N >= 5 points, got {xy.shape} and {xy_star.shape}")
    if np.percentile(homography_residuals(xy, xy_star), 90) <= threshold:
        R, t_d, n = homography_decomposition(xy, xy_star)
        if not np.linalg.norm(n) > 0.5:  # OpenCV's n = 0 of a pure rotation: any plane fits, the prior's
            t_d, n = np.zeros(3), np.array([0.0, 0.0, 1.0])
        z, z_star = plane_depths(xy_star, R, t_d, n, depth)  # the virtual plane's, at d* = n*_z depth
        return Displacement(R, t_d * n[2] * depth, z, z_star, "homography")
    try:
        E, mask = cv2.findEssentialMat(xy_star, xy, np.eye(3), cv2.USAC_ACCURATE, 0.999, threshold)
        if E is None or E.shape[0] < 3 or not np.isfinite(E).all():
            raise ValueError("xy: no essential matrix explains the points")
        # OpenCV may stack up to 10 solutions of the five-point solver: the first is RANSAC's, its mask theirs;
        # the distance bound keeps the points triangulated at infinity (no parallax) out of the depths
        _, R, t, seen, X = cv2.recoverPose(E[:3], xy_star, xy, np.eye(3), distanceThresh=1e6, mask=mask.copy())
    except cv2.error as exc:  # a degenerate sample OpenCV's solvers assert on
        raise ValueError(f"xy: no essential matrix explains the points ({type(exc).__name__})") from exc
    keep = seen.ravel() > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        z_unit = X[2] / X[3]  # desired depths at a unit baseline
    keep &= np.isfinite(z_unit) & (z_unit > 0)
    if not keep.any():
        raise ValueError("xy: no point is in front of both cameras")
    scale = depth / float(trim_mean(z_unit[keep], 0.1))
    t = t.reshape(3) * scale
    # every point's depths from its own triangulation (an outlier of E gets the prior)
    z_star = np.where(keep, z_unit * scale, depth)
    m_star = np.c_[xy_star, np.ones(len(xy_star))]
    z = np.where(keep, (z_star[:, None] * m_star @ R.T + t)[:, 2], depth)
    return Displacement(R, t, np.maximum(z, 1e-6), z_star, "essential")


__all__ = ["Displacement", "displacement", "homography_residuals"]
