"""The kinematic closed-loop simulator: a free-flying camera in front of static target points.

It does what ViSP's ``vpSimulatorCamera`` does: the commanded camera twist is saturated by one
common factor (default 1 m/s and 90 deg/s, ViSP's defaults) and integrated exactly over ``dt`` in the
camera frame, ``T_w_c <- T_w_c @ se3.exp(twist * dt)``; the target pose ``T_w_o`` stays fixed unless a
target twist is given. Everything is batched over B independent cameras, and the same code serves a
single camera (B = 1).

The environments do not step this class: their plant (``ibvs_gym.plants.camera``) clips and scales a
normalized action instead of saturating a twist, delays it by the action latency and moves the target
along a sinusoidal twist, but it integrates with the same compiled kernel
(``ibvs_gym.geometry.kernels.se3_exp_into``), and ``tests/test_plant.py`` shows that the two give the
same poses for the same twists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ibvs_gym._checks import (
    BAD_TWIST,
    MAX_METRIC,
    MIN_DEPTH,
    OK,
    as_batch,
    as_float,
    as_int,
    as_read_only,
    check_limit,
    check_object_points,
    check_poses,
    raise_status,
)
from ibvs_gym._numba import njit
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers.kernels import saturate_row
from ibvs_gym.features.kernels import project_points, project_points_into
from ibvs_gym.geometry.frames import relative_poses, transform_points
from ibvs_gym.geometry.kernels import integrate_body, integrate_body_into

__all__ = [
    "VISP_MAX_ANGULAR",
    "VISP_MAX_LINEAR",
    "KinematicSim",
    "ServoResult",
    "desired_features",
    "relative_poses",
    "run_servo",
    "square_target",
    "transform_points",
]

#: ViSP's vpSimulatorCamera limits: 1 m/s and 90 deg/s on each axis.
VISP_MAX_LINEAR = 1.0
VISP_MAX_ANGULAR = math.radians(90.0)


class Controller(Protocol):
    """Anything with ``control(xy, Z, xy_star, Z_star, t) -> twist`` (IBVS, PBVS)."""

    def control(
        self, xy: np.ndarray, Z: np.ndarray, xy_star: np.ndarray, Z_star: np.ndarray, t: float
    ) -> np.ndarray: ...

    def reset(self) -> None: ...


def square_target(side: float = 0.2) -> np.ndarray:
    """The four corners (4, 3) of a square of the given side (m) in the plane z = 0 of its frame.

    The default is ViSP's tutorial-ibvs-4pts target, (+-0.1, +-0.1, 0), in ViSP's order.
    """
    h = side / 2
    return np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])


@njit
def step_cameras(
    t_w_c: np.ndarray,
    twist: np.ndarray,
    dt: float,
    max_linear: float,
    max_angular: float,
    max_twist: float,
    moved: np.ndarray,
    applied: np.ndarray,
) -> int:
    """Saturate the (B, 6) twists into ``applied`` and write the poses moved by them in the body frame into
    ``moved`` (B, 4, 4), arrays the caller made; returns the status.

    status is OK, or BAD_TWIST (nothing written) when a twist is not finite or beyond +-max_twist (the
    caller passes MAX_METRIC: an argument, not a global, so that numba's cache follows a change of it).
    """
    for b in range(twist.shape[0]):
        for j in range(6):
            if not abs(twist[b, j]) <= max_twist:  # false for NaN too
                return BAD_TWIST
    for b in range(twist.shape[0]):  # element by element: a slice copy compiles numpy's shape check
        for j in range(6):
            applied[b, j] = twist[b, j]
        saturate_row(applied[b], max_linear, max_angular)
    integrate_body_into(t_w_c, applied, dt, moved)
    return OK


class KinematicSim:
    """B free-flying cameras, each looking at its own copy of a rigid target.

    Args:
        object_points: (N, 3) target points in the object frame, m.
        dt: sampling time, s (> 0).
        max_linear: saturation of |vx|, |vy|, |vz|, m/s (None: no limit).
        max_angular: saturation of |wx|, |wy|, |wz|, rad/s (None: no limit).
    """

    def __init__(
        self,
        object_points: np.ndarray,
        dt: float = 0.04,
        max_linear: float | None = VISP_MAX_LINEAR,
        max_angular: float | None = VISP_MAX_ANGULAR,
    ) -> None:
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self.object_points = check_object_points(object_points)
        self.max_linear = check_limit(max_linear, "max_linear")
        self.max_angular = check_limit(max_angular, "max_angular")
        self.T_w_c = np.eye(4)[None].copy()
        self.T_w_o = np.eye(4)[None].copy()
        self.target_twist = np.zeros((1, 6))
        self._moving = False
        self._points = self.object_points[None].copy()

    @property
    def batch_size(self) -> int:
        return self.T_w_c.shape[0]

    def reset(self, T_c_o: np.ndarray, T_w_c: np.ndarray | None = None, target_twist: np.ndarray | None = None) -> None:
        """Place the cameras: object poses in the camera frames (B, 4, 4) or (4, 4).

        Args:
            T_c_o: (4, 4) or (B, 4, 4) object pose in each camera frame.
            T_w_c: camera poses in the world, identity by default (as in ViSP's tutorial).
            target_twist: (6,) or (B, 6) twist of the target in its own frame (m/s, rad/s); zero
                (static) by default.
        """
        t_c_o, _ = as_batch(T_c_o, (4, 4), "T_c_o")
        check_poses(t_c_o, "T_c_o")
        b = t_c_o.shape[0]
        t_w_c = np.broadcast_to(np.eye(4), (b, 4, 4)) if T_w_c is None else as_batch(T_w_c, (4, 4), "T_w_c")[0]
        check_poses(t_w_c, "T_w_c")
        if t_w_c.shape[0] != b:
            raise ValueError(f"T_w_c must have {b} poses to match T_c_o, got {t_w_c.shape[0]}")
        self.T_w_c = np.ascontiguousarray(t_w_c, dtype=np.float64).copy()
        self.T_w_o = self.T_w_c @ t_c_o
        tw = np.zeros((b, 6)) if target_twist is None else as_batch(target_twist, (6,), "target_twist")[0]
        self.target_twist = np.ascontiguousarray(np.broadcast_to(tw, (b, 6)))
        self._moving = bool(self.target_twist.any())
        self._points = np.ascontiguousarray(np.broadcast_to(self.object_points, (b, *self.object_points.shape)))

    @property
    def T_c_o(self) -> np.ndarray:
        """(B, 4, 4) object poses in the camera frames."""
        return relative_poses(self.T_w_c, self.T_w_o)

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """True normalized features (B, N, 2) and depths (B, N); xy is non-finite where Z = 0."""
        b, n = self._points.shape[0], self._points.shape[1]
        xy, z = np.empty((b, n, 2)), np.empty((b, n))
        project_points_into(self.T_w_c, self.T_w_o, self._points, xy, z)
        return xy, z

    def step(self, twist: np.ndarray) -> np.ndarray:
        """Apply camera twists (B, 6) for one dt after saturation; return the twists applied.

        The pose update is T_w_c <- T_w_c @ se3.exp(twist * dt), with twist saturated by one factor.

        Raises:
            ValueError: if a twist is not finite or has the wrong shape.
        """
        tw = as_read_only(twist, "twist")  # step_cameras reads it and returns its own copy
        if tw.shape != (self.T_w_c.shape[0], 6):
            raise ValueError(f"twist must have shape ({self.batch_size}, 6), got {np.shape(twist)}")
        if not tw.flags.c_contiguous:
            tw = np.ascontiguousarray(tw)
        moved, applied = np.empty_like(self.T_w_c), np.empty_like(tw)
        status = step_cameras(self.T_w_c, tw, self.dt, self.max_linear, self.max_angular, MAX_METRIC, moved, applied)
        if status != OK:
            raise_status(status, -1, True)
        self.T_w_c = moved
        if self._moving:
            self.T_w_o = integrate_body(self.T_w_o, self.target_twist, self.dt)
        return applied


@dataclass
class ServoResult:
    """The record of one closed-loop servo run (see ``run_servo``).

    ``iterations`` counts control-law calls minus one, as ViSP's tutorial does: the number of pose
    updates before the error fell below the tolerance.
    """

    converged: bool
    reason: str  # "converged", "max_iterations", "behind_camera", "too_close", "too_far", "out_of_view"
    iterations: int
    final_error: float  # ||s - s*||^2 at the last observation
    errors: np.ndarray  # (K,) ||s - s*||^2 per observation
    poses: np.ndarray  # (K, 4, 4) T_w_c per observation
    twists: np.ndarray  # (K - 1, 6) applied (saturated) twists
    min_depth: float  # smallest point depth seen, m
    max_depth: float  # largest point depth seen, m (the IBVS retreat shows here)
    path_length: float  # camera centre path length, m
    straight_line: float  # distance from the first to the last camera centre, m
    xy: np.ndarray = field(repr=False)  # (K, N, 2) observed features


def desired_features(object_points: np.ndarray, T_cd_o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized features (N, 2) and depths (N,) of the target seen from the desired pose."""
    p = check_object_points(object_points)
    t, lead = as_batch(T_cd_o, (4, 4), "T_cd_o")
    if lead != ():
        raise ValueError(f"T_cd_o must be one (4, 4) transform, got shape {(*lead, 4, 4)}")
    check_poses(t, "T_cd_o")
    xy, z = project_points(np.eye(4)[None], np.ascontiguousarray(t[:1]), p[None])
    if (z <= MIN_DEPTH).any():
        raise ValueError("T_cd_o: a target point (object_points) is behind or too close to the desired camera")
    return xy[0], z[0]


def run_servo(
    controller: Controller,
    object_points: np.ndarray,
    T_c_o: np.ndarray,
    T_cd_o: np.ndarray,
    *,
    dt: float = 0.04,
    tol: float = 1e-4,
    max_iterations: int = 2000,
    max_linear: float | None = VISP_MAX_LINEAR,
    max_angular: float | None = VISP_MAX_ANGULAR,
    max_depth: float = 100.0,
    camera: PinholeCamera | None = None,
) -> ServoResult:
    """Servo one camera from T_c_o towards the view of T_cd_o, as ViSP's tutorial-ibvs-4pts does.

    Each iteration observes the true features and depths, calls the controller, stops when
    ||s - s*||^2 < tol, and otherwise applies the (saturated) twist for dt.

    Args:
        controller: an object with ``control(xy, Z, xy_star, Z_star, t)`` returning a (6,) twist; t is
            the time since the start, s (used by IBVS's continuous start).
        object_points: (N, 3) target points in the object frame, m.
        T_c_o: (4, 4) initial object pose in the camera frame.
        T_cd_o: (4, 4) object pose in the desired camera frame.
        dt: sampling time, s.
        tol: stop when ||s - s*||^2 < tol (normalized units squared).
        max_iterations: give up after this many pose updates.
        max_linear, max_angular: twist saturation (m/s, rad/s), ViSP's simulator defaults.
        max_depth: stop with reason "too_far" when a point is farther than this, m.
        camera: if given, stop with reason "out_of_view" when a point leaves its image.

    Returns:
        The ServoResult of the run.
    """
    t_c_o, lead = as_batch(T_c_o, (4, 4), "T_c_o")
    if lead != ():
        raise ValueError(f"T_c_o must be one (4, 4) transform (run_servo_batch takes several), got {np.shape(T_c_o)}")
    limits = {"max_linear": max_linear, "max_angular": max_angular}
    return run_servo_batch(
        controller,
        object_points,
        t_c_o,
        T_cd_o,
        dt=dt,
        tol=tol,
        max_iterations=max_iterations,
        max_depth=max_depth,
        camera=camera,
        **limits,
    )[0]


def run_servo_batch(
    controller: Controller,
    object_points: np.ndarray,
    T_c_o: np.ndarray,
    T_cd_o: np.ndarray,
    *,
    dt: float = 0.04,
    tol: float = 1e-4,
    max_iterations: int = 2000,
    max_linear: float | None = VISP_MAX_LINEAR,
    max_angular: float | None = VISP_MAX_ANGULAR,
    max_depth: float = 100.0,
    camera: PinholeCamera | None = None,
) -> list[ServoResult]:
    """``run_servo`` from B start poses T_c_o (B, 4, 4) at once, with one batched controller call a
    iteration: the results equal B separate ``run_servo`` runs (the controllers are batched row by
    row). A run that has stopped holds still (zero twist) and its controller row is fed its last valid
    observation, which it ignores, until every run has stopped.
    """
    max_iterations = as_int(max_iterations, "max_iterations", low=0, high=10**8)
    tol = as_float(tol, "tol", low=0.0, low_open=True)
    max_depth = as_float(max_depth, "max_depth", low=0.0, low_open=True, unit="m")
    sim = KinematicSim(object_points, dt=dt, max_linear=max_linear, max_angular=max_angular)
    sim.reset(T_c_o)
    B = sim.batch_size
    controller.reset()
    xy_star, z_star = desired_features(sim.object_points, T_cd_o)
    s_star = xy_star.reshape(-1)
    errors: list[list[float]] = [[] for _ in range(B)]
    poses: list[list[np.ndarray]] = [[] for _ in range(B)]
    twists: list[list[np.ndarray]] = [[] for _ in range(B)]
    xys: list[list[np.ndarray]] = [[] for _ in range(B)]
    zmin, zmax = np.full(B, math.inf), np.zeros(B)
    reason = np.full(B, "max_iterations", dtype=object)
    live = np.ones(B, dtype=bool)
    # what a stopped row's controller is fed: its last valid view (the desired one before the first)
    last_xy, last_z = np.tile(xy_star, (B, 1, 1)), np.tile(z_star, (B, 1))
    last_err = np.full(B, math.inf)
    # the bookkeeping in whole-batch numpy calls, not a loop of numpy calls per row (measured: the
    # benchmark's analytic part 41.9 s -> 10.6 s on one worker, its tables bit for bit)
    for k in range(int(max_iterations) + 1):
        xy, z = sim.observe()
        rows = np.flatnonzero(live)
        zr, xr = z[rows], xy[rows]
        for b, pose in zip(rows, sim.T_w_c[rows], strict=True):
            poses[b].append(pose)
        zmin[rows] = np.minimum(zmin[rows], zr.min(axis=1))
        zmax[rows] = np.maximum(zmax[rows], zr.max(axis=1))
        behind = (zr <= 0).any(axis=1)
        close = ~behind & (zr < MIN_DEPTH).any(axis=1)
        seen = ~(behind | close)  # the rows whose features are recorded
        xs, kept = xr[seen], rows[seen]
        err = ((xs.reshape(len(kept), s_star.size) - s_star) ** 2).sum(axis=1)
        last_err[kept] = err
        for b, x, e in zip(kept, xs, err.tolist(), strict=True):
            xys[b].append(x)
            errors[b].append(e)
        far = (zr[seen] > max_depth).any(axis=1)  # after the error: the features are still defined
        out = np.zeros(len(kept), dtype=bool)
        if camera is not None and (~far).any():
            out[~far] = ~camera.in_view(camera.to_pixels(xs[~far])).all(axis=1)
        reason[rows[behind]], reason[rows[close]] = "behind_camera", "too_close"
        reason[kept[far]], reason[kept[out]] = "too_far", "out_of_view"
        live[rows[behind | close]] = False
        live[kept[far | out]] = False
        if not live.any():
            break
        last_xy[live], last_z[live] = xy[live], z[live]
        twist = controller.control(last_xy, last_z, xy_star, z_star, t=k * sim.dt)
        done = live & (last_err < tol)
        reason[done] = "converged"
        live &= ~done
        if k == max_iterations or not live.any():
            break
        applied = sim.step(np.where(live[:, None], twist, 0.0))
        for b, tw in zip(np.flatnonzero(live), applied[live], strict=True):
            twists[b].append(tw)
    results = []
    for b in range(B):
        centres = np.array([p[:3, 3] for p in poses[b]])
        results.append(
            ServoResult(
                converged=reason[b] == "converged",
                reason=str(reason[b]),
                iterations=len(twists[b]),
                final_error=errors[b][-1] if errors[b] else math.nan,
                errors=np.array(errors[b]),
                poses=np.array(poses[b]),
                twists=np.array(twists[b]).reshape(-1, 6),
                min_depth=float(zmin[b]),
                max_depth=float(zmax[b]),
                path_length=float(np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()),
                straight_line=float(np.linalg.norm(centres[-1] - centres[0])),
                xy=np.array(xys[b]).reshape(-1, sim.object_points.shape[0], 2),
            )
        )
    return results
