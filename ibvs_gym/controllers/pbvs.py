"""Position-based visual servoing from the pose estimated on the observed points.

PBVS sees what IBVS sees: the normalized features of the known target. The pose of the target in the
current camera frame, and in the desired one, is estimated from them, so pixel noise reaches the pose as
it would on a robot: by IPPE for coplanar targets (``pnp_kernels``, compiled and batched over cameras; it
computes what OpenCV's ``solvePnP`` with ``SOLVEPNP_IPPE`` does, and OpenCV's solvers take the views it
finds no pose for), by OpenCV's SQPnP otherwise.
With R = R_cd_c and theta u its rotation vector, the laws are (camera frame, order v then w):

- ``translation="camera"``: s = (t_cd_c, theta u), v = -lambda R^T t_cd_c, w = -lambda theta u; the
  camera centre moves on a straight line (Chaumette & Hutchinson 2006, eqs. 24-25).
- ``translation="object"``: s = (t_c_o, theta u), v = -lambda ((t_cd_o - t_c_o) + [t_c_o]x theta u),
  w = -lambda theta u; the target origin moves on a straight line in the image (eqs. 22-23).
- ``translation="image"``: 2 1/2 D visual servoing with the target's model (Malis, Chaumette & Boudet
  1999, sec. 5, where the model gives the rotation and the depth ratio the homography gives a planar
  target): s = (x_r, y_r, log(Z_r / Z_r*), theta u) of the target's centroid r, w = -lambda theta u and
  v = -lambda Z_r A^-1 (e_v - L_vw theta u), with A = [[-1, 0, x_r], [0, -1, y_r], [0, 0, -1]] (L_v = A / Z_r)
  and L_vw the point's rows for (x, y, log Z). The centroid's image moves on a straight line, the camera
  rotates as PBVS's; unlike the homography's 2 1/2 D law it needs no plane (a target with depth relief).

Both use L_thetau ~ I for the rotation, as ViSP's vpFeatureThetaU-based tutorials do.

References:
    Chaumette & Hutchinson, "Visual servo control, Part I: Basic approaches", IEEE RAM 2006, sec. V.
    Collins & Bartoli, "Infinitesimal plane-based pose estimation", IJCV 2014 (IPPE).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ibvs_gym._checks import check_limit, check_object_points, check_points
from ibvs_gym.controllers import kernels, pnp_kernels
from ibvs_gym.controllers.gains import Gain, check_gain, evaluate_gain
from ibvs_gym.controllers.hybrid import check_on_failure
from ibvs_gym.geometry import kernels as geometry_kernels
from ibvs_gym.geometry import so3

TRANSLATIONS = ("camera", "object", "image")


def estimate_pose(object_points: np.ndarray, xy: np.ndarray, name: str = "xy", *, refine: bool = False) -> np.ndarray:
    """T_c_o (4, 4) of a known target from its normalized image points, by PnP.

    Args:
        object_points: (N, 3) target points in its frame, m (N >= 4; coplanar uses IPPE).
        xy: (N, 2) normalized image coordinates of the same points.
        name: the name of ``xy`` in error messages.
        refine: refine the pose by Gauss-Newton on the reprojection error (the least-squares pose
            of the solver's basin; OpenCV's ``solvePnPRefineLM`` for the views OpenCV solves).

    Returns:
        (4, 4) estimated object pose in the camera frame.

    Raises:
        ValueError: if the points are too few or the solver fails.
    """
    p = check_pnp_points(object_points)
    pts, single = check_points(xy, name)
    if not single or pts.shape[1] != p.shape[0]:
        raise ValueError(f"{name} must have shape ({p.shape[0]}, 2) to match object_points, got {np.shape(xy)}")
    return _estimate_poses(p, pts, name, refine=refine)[0]


def estimate_poses(object_points: np.ndarray, xy: np.ndarray, name: str = "xy", *, refine: bool = False) -> np.ndarray:
    """T_c_o (B, 4, 4) of a known target from B views of its normalized image points (B, N, 2), by
    PnP; ``estimate_pose`` of each view, with the inputs checked once for the batch."""
    p = check_pnp_points(object_points)
    pts, _ = check_points(xy, name)
    if pts.shape[1] != p.shape[0]:
        raise ValueError(f"{name} must have {p.shape[0]} points to match object_points, got shape {np.shape(xy)}")
    return _estimate_poses(p, pts, name, refine=refine)


def _estimate_poses(
    p: np.ndarray,
    pts: np.ndarray,
    name: str,
    failed: np.ndarray | None = None,
    *,
    plane: tuple[np.ndarray, np.ndarray] | None = None,
    refine: bool = False,
) -> np.ndarray:
    """The PnP of checked inputs: object points p (N, 3), views pts (B, N, 2). A degenerate view (its
    points coincident or collinear) or one no solver finds a pose for raises, or, given ``failed`` (a
    (B,) bool array), is marked there and gets the identity. ``plane``: p's ``planar_frame`` when p is
    coplanar (computed here when not given); ``refine``: see ``estimate_pose``."""
    T = np.zeros((pts.shape[0], 4, 4))
    T[:, [0, 1, 2, 3], [0, 1, 2, 3]] = 1.0
    coplanar = plane is not None or _coplanar(p)
    todo = np.ones(pts.shape[0], dtype=bool)
    if coplanar:
        uv, T_k_o = plane if plane is not None else pnp_kernels.planar_frame(p)
        T_c_k = np.empty_like(T)
        status = np.empty(pts.shape[0], dtype=np.int8)
        pnp_kernels.planar_pnp_into(uv, np.ascontiguousarray(pts, dtype=float), T_c_k, status, refine)
        solved = status == pnp_kernels.OK  # the kernel refuses views with three points on a line
        T[solved] = T_c_k[solved] @ T_k_o
        todo &= ~solved
    if todo.any():  # which of the rest are degenerate, by their singular values
        centred = pts[todo] - pts[todo].mean(axis=1, keepdims=True)
        sv = np.linalg.svd(centred, compute_uv=False)  # (B, 2), all views at once
        bad = np.zeros_like(todo)
        bad[todo] = (sv[:, -1] <= 1e-9 * np.maximum(sv[:, 0], 1e-300)) | (sv[:, 0] < 1e-12)
        if bad.any() and failed is None:
            raise ValueError(f"{name}: the image points are coincident or collinear; PnP needs a non-degenerate view")
        if failed is not None:
            failed |= bad
        todo &= ~bad
    # OpenCV's solvers take the rest. OpenCV 5.1's IPPE returns NaN for some exactly fronto-parallel
    # views of a square (a rotation of 45 or 170 deg about the optical axis): SQPnP, which also handles
    # planar targets, steps in. A non-planar target goes to several solvers and keeps the pose of least
    # reprojection error: OpenCV's SQPnP returns, with ok = True, a pose 2 rad off whose reprojection error
    # is 10 (normalized units) on some exact views of four points with depth relief, which AP3P and EPnP
    # solve (tests/test_hybrid.py's relief servo met one).
    if coplanar:
        flags: tuple[int, ...] = (cv2.SOLVEPNP_IPPE, cv2.SOLVEPNP_SQPNP)
    else:
        flags = (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_EPNP, cv2.SOLVEPNP_ITERATIVE)
        flags += (cv2.SOLVEPNP_AP3P,) if p.shape[0] == 4 else ()
    K = np.eye(3)  # normalized coordinates
    for b in np.flatnonzero(todo):  # OpenCV has no batched PnP
        image = np.ascontiguousarray(pts[b]).reshape(-1, 1, 2)
        best, best_err = None, math.inf
        for flag in flags:
            try:
                ok, rvec, tvec = cv2.solvePnP(p, image, K, None, flags=flag)
                if ok and refine:
                    rvec, tvec = cv2.solvePnPRefineLM(p, image, K, None, rvec, tvec)
            except cv2.error:
                continue  # the next solver, or the ValueError below
            if not (ok and np.isfinite(rvec).all() and np.isfinite(tvec).all()):
                continue
            if coplanar:  # IPPE or SQPnP on a plane: the first pose found, as before
                best = (rvec, tvec)
                break
            proj, _ = cv2.projectPoints(p, rvec, tvec, K, None)
            err = float(np.abs(proj.reshape(-1, 2) - pts[b]).max())
            if err < best_err:
                best, best_err = (rvec, tvec), err
        if best is not None:
            T[b, :3, :3] = so3.exp(best[0].reshape(1, 3))[0]
            T[b, :3, 3] = best[1].reshape(3)
        else:
            if failed is None:
                raise ValueError(f"{name}: PnP found no pose for these points")
            failed[b] = True
    return T


def check_pnp_points(object_points: object) -> np.ndarray:
    """Target points (N, 3) that determine a pose: N >= 4, not coincident, not all on one line."""
    p = check_object_points(object_points)
    if p.shape[0] < 4:
        raise ValueError(f"object_points: PnP needs at least 4 points, got {p.shape[0]}")
    s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    if s[1] <= 1e-9 * max(s[0], 1e-300):
        raise ValueError("object_points: the points are coincident or collinear; PnP needs them to span a plane")
    return p


def _coplanar(p: np.ndarray) -> bool:
    s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    return bool(s[-1] <= 1e-9 * max(s[0], 1e-300))


class PBVS:
    """PBVS on the pose estimated from the observed points of a known target.

    Args:
        object_points: (N, 3) target points in its frame, m (N >= 4).
        gain: lambda, a positive float (1/s) or an ``AdaptiveGain`` evaluated on ||e||_inf.
        translation: ``"camera"`` (straight camera path), ``"object"`` (straight target path in the
            image) or ``"image"`` (2 1/2 D on the model: the centroid's image and log depth ratio, then
            theta u); see the module docstring.
        max_linear: optional limit on |vx|, |vy|, |vz| (m/s), applied by one common factor.
        max_angular: optional limit on |wx|, |wy|, |wz| (rad/s).
        on_failure: what a camera whose view gives no pose gets (its points coincident or collinear, seen
            with non-coplanar targets under intrinsics error, or no PnP solution): "raise" (a ValueError)
            or "zero" (a zero twist for that step, marked in ``failed``), as the homography laws do.
        refine_pose: refine each estimated pose by Gauss-Newton on the reprojection error (the
            least-squares pose; ``estimate_pose``). Off by default: IPPE's closed form, as OpenCV's
            ``solvePnP`` gives it.
    """

    def __init__(
        self,
        object_points: np.ndarray,
        gain: Gain = 0.5,
        *,
        translation: str = "camera",
        max_linear: float | None = None,
        max_angular: float | None = None,
        on_failure: str = "raise",
        refine_pose: bool = False,
    ) -> None:
        if not isinstance(refine_pose, bool):
            raise ValueError(f"refine_pose must be a bool, got {refine_pose!r}")
        if not isinstance(translation, str) or translation not in TRANSLATIONS:
            raise ValueError(f"translation must be one of {TRANSLATIONS}, got {translation!r}")
        self.object_points = check_pnp_points(object_points)
        self.refine_pose = refine_pose
        self._plane = pnp_kernels.planar_frame(self.object_points) if _coplanar(self.object_points) else None
        self.gain = check_gain(gain)
        self.translation = translation
        self.max_linear = check_limit(max_linear, "max_linear")
        self.max_angular = check_limit(max_angular, "max_angular")
        self.on_failure = check_on_failure(on_failure)
        #: (B,) which cameras got the zero twist of on_failure="zero" in the last call.
        self.failed = np.zeros(0, dtype=bool)
        # the desired pose of each distinct xy_star seen (one per episode when the believed intrinsics
        # differ per episode), so that it is estimated once and not at every step
        self._desired: dict[bytes, np.ndarray] = {}
        #: The pose error (t, theta u) of the last call, (6,) or (B, 6).
        self.error: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"PBVS(translation={self.translation!r}, gain={self.gain!r})"

    def reset(self, mask: np.ndarray | None = None) -> None:
        """PBVS keeps no state between calls but the cached desired pose; present for symmetry with IBVS."""

    def control(
        self,
        xy: np.ndarray,
        Z: np.ndarray | float | None,
        xy_star: np.ndarray,
        Z_star: np.ndarray | float | None = None,
        t: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """The camera twist that servos the estimated pose to the desired one.

        Args:
            xy: (N, 2) or (B, N, 2) current normalized features.
            Z: ignored (the pose comes from the features alone); accepted so that PBVS and IBVS
                are interchangeable.
            xy_star: (N, 2) desired normalized features (the desired pose is estimated from them).
            Z_star: ignored, as Z.
            t: ignored (PBVS has no time-dependent term); accepted as IBVS accepts it.

        Returns:
            (6,) or (B, 6) twist (m/s, rad/s) in the camera frame.
        """
        pts, single = check_points(xy, "xy")
        star, _ = check_points(xy_star, "xy_star")
        if pts.shape[1] != self.object_points.shape[0]:
            raise ValueError(f"xy must have {self.object_points.shape[0]} points, got {pts.shape[1]}")
        if star.shape[1:] != pts.shape[1:] or star.shape[0] not in (1, pts.shape[0]):
            raise ValueError(f"xy_star must match xy's shape {pts.shape[1:]}, got {np.shape(xy_star)}")
        failed = None if self.on_failure == "raise" else np.zeros(pts.shape[0], dtype=bool)
        err, e_out = self._error(pts, np.broadcast_to(star, pts.shape), failed)
        if failed is not None:
            err[failed], e_out[failed] = 0.0, 0.0
        self.failed = np.zeros(pts.shape[0], dtype=bool) if failed is None else failed
        lam = evaluate_gain(self.gain, np.abs(err).max(axis=1))
        twist = -lam[:, None] * e_out
        if self.max_linear < math.inf or self.max_angular < math.inf:
            twist = kernels.saturate(np.ascontiguousarray(twist), self.max_linear, self.max_angular)
        self.error = err[0] if single else err
        return twist[0] if single else twist

    #: At most this many desired poses are kept (the cache starts over when full).
    DESIRED_CACHE = 4096

    def _desired_poses(self, xy_star: np.ndarray, failed: np.ndarray | None = None) -> np.ndarray:
        """T_cd_o (B, 4, 4) of the desired views (B, N, 2), each distinct one estimated once (a failed one
        is marked in ``failed`` and not cached)."""
        flat = xy_star.reshape(xy_star.shape[0], -1)
        if (flat == flat[0]).all():  # one desired view for all (np.unique's sort of rows costs ~2 us a row)
            rows, which = flat[:1], np.zeros(flat.shape[0], dtype=np.intp)
        else:
            rows, which = np.unique(flat, axis=0, return_inverse=True)
            which = which.reshape(-1)
        keys = [row.tobytes() for row in rows]
        new = [j for j, k in enumerate(keys) if k not in self._desired]
        lost = np.zeros(len(keys), dtype=bool)
        if new:
            if len(self._desired) + len(new) > self.DESIRED_CACHE:
                self._desired.clear()
                new = list(range(len(keys)))
            bad = None if failed is None else np.zeros(len(new), dtype=bool)
            poses = _estimate_poses(
                self.object_points,
                rows[new].reshape(len(new), *xy_star.shape[1:]),
                "xy_star",
                bad,
                plane=self._plane,
                refine=self.refine_pose,
            )
            for i, j in enumerate(new):
                if bad is None or not bad[i]:
                    self._desired[keys[j]] = poses[i]
            if bad is not None:
                lost[new] = bad
        if failed is not None:
            failed |= lost[which]
        identity = np.eye(4)  # a failed view's
        return np.stack([self._desired.get(k, identity) for k in keys])[which]

    def _error(
        self, xy: np.ndarray, xy_star: np.ndarray, failed: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(the task error s - s*, the direction e such that twist = -lambda e), (B, 6) each, for views
        xy and desired views xy_star (B, N, 2); views with no pose marked in ``failed`` if given."""
        T_c_o = _estimate_poses(self.object_points, xy, "xy", failed, plane=self._plane, refine=self.refine_pose)
        T_cd_o = self._desired_poses(xy_star, failed)
        # both poses come from the estimator, rotations by construction: se3.inverse's and so3.log's
        # checks of user input would cost more than the rest of the step (``make speed``)
        T_o_c = np.zeros_like(T_c_o)
        T_o_c[:, :3, :3] = np.swapaxes(T_c_o[:, :3, :3], -1, -2)
        T_o_c[:, :3, 3] = -np.einsum("bij,bj->bi", T_o_c[:, :3, :3], T_c_o[:, :3, 3])
        T_o_c[:, 3, 3] = 1.0
        T_cd_c = T_cd_o @ T_o_c
        tu = geometry_kernels.so3_log(np.ascontiguousarray(T_cd_c[:, :3, :3]))
        if self.translation == "camera":
            t = T_cd_c[:, :3, 3]
            v = np.einsum("bji,bj->bi", T_cd_c[:, :3, :3], t)  # R^T t
            return np.concatenate([t, tu], axis=1), np.concatenate([v, tu], axis=1)
        if self.translation == "image":
            return self._hybrid_error(T_c_o, T_cd_o, tu, failed)
        t_c_o, t_cd_o = T_c_o[:, :3, 3], T_cd_o[:, :3, 3]
        v = (t_cd_o - t_c_o) + np.cross(t_c_o, tu)
        return np.concatenate([t_c_o - t_cd_o, tu], axis=1), np.concatenate([v, tu], axis=1)

    def _hybrid_error(
        self, T_c_o: np.ndarray, T_cd_o: np.ndarray, tu: np.ndarray, failed: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``translation="image"``'s (s - s*, e) of the target's centroid (see the module docstring); a
        pose that puts the centroid behind either camera is a failed view (marked, or a ValueError)."""
        c = self.object_points.mean(axis=0)
        X = np.einsum("bij,j->bi", T_c_o[:, :3, :3], c) + T_c_o[:, :3, 3]
        X_d = np.einsum("bij,j->bi", T_cd_o[:, :3, :3], c) + T_cd_o[:, :3, 3]
        behind = ~((X[:, 2] > 0) & (X_d[:, 2] > 0))
        if behind.any():
            if failed is None:
                raise ValueError("xy: the estimated pose puts the target's centroid behind the camera")
            failed |= behind
            X[behind], X_d[behind] = (0.0, 0.0, 1.0), (0.0, 0.0, 1.0)
        z, z_d = X[:, 2], X_d[:, 2]
        x, y = X[:, 0] / z, X[:, 1] / z
        e_v = np.stack([x - X_d[:, 0] / z_d, y - X_d[:, 1] / z_d, np.log(z / z_d)], axis=1)
        wx, wy, wz = tu[:, 0], tu[:, 1], tu[:, 2]
        # r = e_v - L_vw theta u, the rows of (x, y, log Z)'s L_vw: (xy, -(1 + x^2), y), (1 + y^2, -xy, -x), (-y, x, 0)
        r = e_v - np.stack(
            [x * y * wx - (1 + x * x) * wy + y * wz, (1 + y * y) * wx - x * y * wy - x * wz, -y * wx + x * wy], axis=1
        )
        v = z[:, None] * np.stack([-r[:, 0] - x * r[:, 2], -r[:, 1] - y * r[:, 2], -r[:, 2]], axis=1)  # Z A^-1 r
        return np.concatenate([e_v, tu], axis=1), np.concatenate([v, tu], axis=1)
