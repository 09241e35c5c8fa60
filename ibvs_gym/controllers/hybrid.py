"""2 1/2 D (hybrid) visual servoing (Malis, Chaumette & Boudet 1999): image error of one point, its depth
ratio and the rotation, all from the homography between the current and the desired image of a plane.

The features are s = (x_r, y_r, log rho, theta u): a reference point's normalized coordinates, the log
of its depth ratio rho = Z_r / Z_r*, and theta u of the rotation c*Rc of the current camera in the
desired one. Their interaction matrix is block upper triangular,

    L = [[L_v / (rho Z_r*), L_vw], [0, L_w]],
    L_v = [[-1, 0, x], [0, -1, y], [0, 0, -1]],  L_vw = [[x y, -(1 + x^2), y], [1 + y^2, -x y, -x], [-y, x, 0]],
    L_w = I - (theta/2) [u]x + (1 - sinc(theta) / sinc^2(theta/2)) [u]x^2,

and v = -lambda L^-1 e decouples: w = -lambda L_w^-1 theta u (so theta u = -lambda theta u: the rotation
follows theta u(0) exp(-lambda t)) and the translation makes (x_r, y_r, log rho) decay at the same rate,
so the reference point moves on a straight image line. No depth is needed beyond the ratio rho (from
the homography) and the desired depth Z_r* of the reference point, a gain-like scale.

The homography comes from OpenCV: ``findHomography`` (least squares on all points, normalized image
coordinates, so K = I) and ``decomposeHomographyMat``, whose four solutions (R, t, n) are filtered by
``filterHomographyDecompByVisibleRefpoints`` (every point in front of both cameras, Malis & Vargas
2007); of the two that remain, the one whose plane normal is closest to the desired optical axis is
kept, since in every tier the target plane faces the desired camera (fronto-parallel within a few
degrees). The reference point is the plane's point seen at the centroid of the desired image, carried
into the current image by the homography (no feature needs to lie there): centred, so a rotation about
the optical axis asks for no translation.

With four points (every env's target) the batch runs in one compiled pass that computes the same steps
(``ibvs_gym.controllers.homography_kernels``: the exact four-point homography, OpenCV's decomposition
and choice, ``cv2.Rodrigues``), equal to the OpenCV calls within their float32 precision; with more
points, OpenCV's calls run camera by camera (their least squares refines the homography, which four
points fix exactly).

References:
    Malis, Chaumette & Boudet, "2 1/2 D visual servoing", IEEE T-RA 15(2), 1999, sec. III-IV;
    Chaumette & Hutchinson, "Visual servo control, Part II", IEEE RAM 2007, sec. "Hybrid VS" (the
    interaction matrix); Malis & Vargas, "Deeper understanding of the homography decomposition for
    vision-based control", INRIA RR-6303, 2007.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from ibvs_gym._checks import as_checked_depths, as_kernel_input, as_point_pair, check_limit
from ibvs_gym.controllers import homography_kernels, kernels
from ibvs_gym.controllers.gains import check_constant_gain


def thetau(R: np.ndarray) -> np.ndarray:
    """theta u (3,) of a rotation matrix (OpenCV's Rodrigues: theta in [0, pi])."""
    return cv2.Rodrigues(np.ascontiguousarray(R))[0].reshape(3)


def _skew(u: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


def l_thetau(tu: np.ndarray) -> np.ndarray:
    """The interaction matrix (3, 3) of theta u: d(theta u)/dt = L_w w (Chaumette & Hutchinson 2006, eq. 15)."""
    theta = float(np.linalg.norm(tu))
    if theta < 1e-12:
        return np.eye(3)
    u = _skew(tu / theta)
    sinc = np.sinc(theta / np.pi)
    sinc_half = np.sinc(theta / 2 / np.pi)
    return np.eye(3) - theta / 2 * u + (1 - sinc / sinc_half**2) * (u @ u)


def homography_motion(xy: np.ndarray, xy_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(c*Rc (3, 3), the Euclidean homography H (3, 3), x ~ H x*) between a desired and a current view of
    planar points (N >= 4, normalized coordinates); see the module docstring for the solution chosen.

    Raises:
        ValueError: if the points give no homography (fewer than 4, or degenerate).
    """
    R, t, n = homography_decomposition(xy, xy_star)
    return R.T, R + np.outer(t, n)


def homography_decomposition(xy: np.ndarray, xy_star: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R (3, 3), t / d* (3,), n* (3,)) of the plane seen in a desired and a current view (N >= 4 normalized
    points): the desired camera frame in the current one, X = R X* + t, and the plane n*^T X* = d* in the
    desired frame, so that H = R + t n*^T / d* (x ~ H x*); the solution chosen as the module docstring says.
    A pure rotation (H a rotation up to scale) gives t = 0 and n* = e_z (any normal fits it).

    Raises:
        ValueError: if the points give no homography (fewer than 4, or degenerate).
    """
    H, _ = cv2.findHomography(xy_star, xy, 0)
    if H is None or not np.isfinite(H).all():
        raise ValueError("xy: no homography between the current and desired points (collinear or too few)")
    _, Rs, ts, ns = cv2.decomposeHomographyMat(H, np.eye(3))
    finite = [
        k for k in range(len(Rs)) if np.isfinite(Rs[k]).all() and np.isfinite(ts[k]).all() and np.isfinite(ns[k]).all()
    ]
    if not finite:
        # OpenCV's decomposition divides by the spread of H's singular values, which vanishes for a pure
        # rotation (H = R up to scale, every singular value equal): then R is H's nearest rotation, t = 0
        U, _, Vt = np.linalg.svd(H)
        return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt, np.zeros(3), np.array([0.0, 0.0, 1.0])
    Rs, ts, ns = [Rs[k] for k in finite], [ts[k] for k in finite], [ns[k] for k in finite]
    before = np.ascontiguousarray(xy_star.reshape(-1, 1, 2), dtype=np.float32)  # the type OpenCV asks
    after = np.ascontiguousarray(xy.reshape(-1, 1, 2), dtype=np.float32)
    keep = cv2.filterHomographyDecompByVisibleRefpoints(Rs, ns, before, after)
    idx = list(range(len(Rs))) if keep is None or len(keep) == 0 else [int(k) for k in np.ravel(keep)]
    m_star = np.c_[xy_star, np.ones(len(xy_star))].T
    # in float64 as well: every point in front of the current camera (Z / Z* = (H m*)_z > 0)
    idx = [k for k in idx if ((Rs[k] + ts[k] @ ns[k].T) @ m_star)[2].min() > 0] or idx
    best = max(idx, key=lambda k: float(ns[k][2, 0]))  # the normal nearest the desired optical axis
    return Rs[best], ts[best].reshape(3), ns[best].reshape(3)


def plane_depths(
    xy_star: np.ndarray, R: np.ndarray, t_d: np.ndarray, n: np.ndarray, depth: float
) -> tuple[np.ndarray, np.ndarray]:
    """(Z (N,), Z* (N,)) of the points of a decomposed homography's plane (``homography_decomposition``'s R,
    t / d* and n*), seen at xy_star (N, 2) in the desired view, the plane at depth ``depth`` on the desired
    optical axis: d* = n*_z depth, Z_i* = d* / (n*^T m_i*), Z_i = Z_i* ((R + t n*^T / d*) m_i*)_z.

    Raises:
        ValueError: if a point falls behind either camera (or the normal gives none: OpenCV's n* = 0 of a
            pure rotation).
    """
    m_star = np.c_[xy_star, np.ones(len(xy_star))]
    with np.errstate(divide="ignore", invalid="ignore"):  # n* = 0 gives NaN depths, refused below
        z_star = n[2] * depth / (m_star @ n)
        z = z_star * (m_star @ (R + np.outer(t_d, n)).T)[:, 2]
    if not (z_star > 0).all() or not (z > 0).all():
        raise ValueError("xy: the homography puts a point behind a camera")
    return z, z_star


def check_on_failure(on_failure: str) -> str:
    """The ``on_failure`` of the homography laws and PBVS ("raise" or "zero")."""
    if on_failure not in ("raise", "zero"):
        raise ValueError(f"on_failure must be 'raise' or 'zero', got {on_failure!r}")
    return on_failure


def per_camera(
    one: Callable[[int], tuple[np.ndarray, np.ndarray]], b: int, on_failure: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(twists (b, 6), errors (b, 6), failed (b,)) of ``one(i)`` for each camera i: a view with no usable
    homography (a ValueError) raises, or with on_failure="zero" leaves that camera a zero twist, marked."""
    twist, errors = np.zeros((b, 6)), np.zeros((b, 6))
    failed = np.zeros(b, dtype=bool)
    for i in range(b):
        try:
            twist[i], errors[i] = one(i)
        except ValueError:
            if on_failure == "raise":
                raise
            failed[i] = True
    return twist, errors, failed


class HybridVS:
    """2 1/2 D visual servoing from point correspondences of a planar target (see the module docstring).

    Args:
        gain: lambda (1/s).
        max_linear, max_angular: optional limits (m/s, rad/s), applied by one common factor.
        on_failure: what a camera whose view gives no usable homography gets: "raise" (a ValueError) or
            "zero" (a zero twist for that camera and step, and ``failed`` says which; what a policy in a
            noisy env wants rather than the whole batch stopping).
    """

    def __init__(
        self,
        gain: float = 1.0,
        *,
        max_linear: float | None = None,
        max_angular: float | None = None,
        on_failure: str = "raise",
    ) -> None:
        self.on_failure = check_on_failure(on_failure)
        #: (B,) which cameras got the zero twist of on_failure="zero" in the last call.
        self.failed: np.ndarray | None = None
        self.gain = check_constant_gain(gain)
        self.max_linear = check_limit(max_linear, "max_linear")
        self.max_angular = check_limit(max_angular, "max_angular")
        #: The last call's features error (x_r - x_r*, y_r - y_r*, log rho, theta u), (6,) or (B, 6).
        self.error: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"HybridVS(gain={self.gain!r})"

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Nothing to forget: the law is memoryless (the protocol's ``reset``)."""
        del mask

    def control(
        self,
        xy: np.ndarray,
        Z: np.ndarray | float | None,
        xy_star: np.ndarray,
        Z_star: np.ndarray | float,
        t: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """The camera twist (6,) or (B, 6) for (N, 2) or (B, N, 2) normalized points of a plane, N >= 4.

        Args:
            xy, xy_star: current and desired features.
            Z: unused (the law needs no current depth).
            Z_star: desired depths (N,) or (B, N), m, or a scalar: the reference point's (interpolated on the
                plane through the points) sets the translation's scale.
            t: unused.

        Raises:
            ValueError: on bad shapes or values, fewer than 4 points, or no homography.
        """
        del Z, t
        pts, star, single = as_point_pair(xy, xy_star)
        b, n = pts.shape[:2]
        if n < 4:
            raise ValueError(f"xy: the homography needs at least 4 points, got {n}")
        zs = as_checked_depths(Z_star, b, n, "Z_star")
        if n == 4:  # the whole batch in one compiled pass (homography_kernels; OpenCV's calls are its oracle)
            twist, errors = np.empty((b, 6)), np.empty((b, 6))
            self.failed = homography_kernels.hybrid_law(
                as_kernel_input(pts), as_kernel_input(star), as_kernel_input(zs), self.gain, twist, errors
            )
            if self.on_failure == "raise" and self.failed.any():
                where = "" if single else f" (batch row {int(np.argmax(self.failed))})"
                raise ValueError(
                    "xy: no homography between the current and desired points (collinear), or one that puts "
                    f"the reference point behind the camera{where}"
                )
        else:  # more points: OpenCV's least squares and its refinement, camera by camera
            twist, errors, self.failed = per_camera(lambda i: self._one(pts[i], star[i], zs[i]), b, self.on_failure)
        twist = kernels.saturate(twist, self.max_linear, self.max_angular)
        self.error = errors[0] if single else errors
        return twist[0] if single else twist

    def _one(self, xy: np.ndarray, xy_star: np.ndarray, z_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R_cd_c, H = homography_motion(xy, xy_star)
        # the reference point: the plane's point seen at the desired image's centroid, carried into the
        # current image by the homography (Z m = Z* H m*), with its desired depth on the plane through the
        # desired points (interpolated: the plane's inverse depth is affine in x, y)
        m_star = np.r_[xy_star.mean(axis=0), 1.0]
        hm = H @ m_star
        rho = float(hm[2])  # Z_r / Z_r*
        if not rho > 0:
            raise ValueError("xy: the homography puts the reference point behind the camera")
        x, y = hm[0] / rho, hm[1] / rho
        coef, *_ = np.linalg.lstsq(np.c_[xy_star, np.ones(len(xy_star))], 1.0 / z_star, rcond=None)
        z_ref = 1.0 / float(coef @ m_star)
        tu = thetau(R_cd_c)
        e = np.r_[x - m_star[0], y - m_star[1], np.log(rho), tu]
        Lv = np.array([[-1.0, 0.0, x], [0.0, -1.0, y], [0.0, 0.0, -1.0]]) / (rho * z_ref)
        Lvw = np.array([[x * y, -(1 + x * x), y], [1 + y * y, -x * y, -x], [-y, x, 0.0]])
        w = -self.gain * np.linalg.solve(l_thetau(tu), tu)
        v = np.linalg.solve(Lv, -self.gain * e[:3] - Lvw @ w)
        return np.r_[v, w], e
