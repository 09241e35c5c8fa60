"""The free-flying camera, the plant of PointServo: what moves (the camera and the target), how an action moves it.

``KinematicPlant``: B independent rows, each a camera pose ``T_w_c`` and a target pose ``T_w_o``. Its
actuator (``plants.actuator``: clip, latency, acceleration limits) gives the normalized twist in effect,
scaled to the twist limits; the camera then moves in its own frame, ``T_w_c <- T_w_c @ se3.exp(twist *
dt)``, and the target along its own twist ``const + amp sin(omega t + phase)`` (zero unless the tier
tracks). Both move by ``ibvs_gym.geometry.kernels.move_in_body_frame``, the kernel ``ibvs_gym.sim.KinematicSim``
integrates with too (``tests/test_plant.py`` checks that the two agree).

A plant hands the sensor and the task the target points in the camera frames (``camera_points``) and
the true poses (``T_c_o``); a MuJoCo arm is another plant with the same three methods.
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym._numba import njit
from ibvs_gym.geometry import relative_poses
from ibvs_gym.geometry.kernels import move_in_body_frame, relative_pose
from ibvs_gym.plants.actuator import actuate_row


@njit
def advance(
    action: np.ndarray,
    queue: np.ndarray,
    limits: np.ndarray,
    accel_step: np.ndarray,
    dt: float,
    t_w_c: np.ndarray,
    t_w_o: np.ndarray,
    twist_const: np.ndarray,
    twist_amp: np.ndarray,
    twist_omega: np.ndarray,
    twist_phase: np.ndarray,
    step: np.ndarray,
    prev_action: np.ndarray,
    applied: np.ndarray,
    hold: np.ndarray,
) -> bool:
    """Move every row but those held (``hold`` (B,) bool: left as they are) one dt: clip the action to
    [-1, 1], delay it through the latency queue, move the twist in effect (``applied``) towards it by at
    most ``accel_step`` (6,) per axis (normalized units per step; inf: no limit), scale it to the twist
    limits, integrate the camera in its frame and the target along its own twist.

    Returns False (and changes nothing) if an action is not finite.
    """
    nb_ = action.shape[0]
    for b in range(nb_):
        for j in range(6):
            if not math.isfinite(action[b, j]):
                return False
    xi = np.empty(6)
    step_t = np.empty((4, 4))
    tmp = np.empty((4, 4))
    for b in range(nb_):
        if hold[b]:
            continue
        actuate_row(b, action, queue, accel_step, prev_action, applied)
        for j in range(6):
            xi[j] = applied[b, j] * limits[j] * dt
        move_in_body_frame(t_w_c[b], xi, step_t, tmp)
        moving = twist_omega[b] != 0.0
        for j in range(6):
            moving = moving or twist_const[b, j] != 0.0 or twist_amp[b, j] != 0.0
        if moving:
            phase = twist_omega[b] * step[b] * dt + twist_phase[b]
            for j in range(6):
                xi[j] = (twist_const[b, j] + twist_amp[b, j] * math.sin(phase)) * dt
            move_in_body_frame(t_w_o[b], xi, step_t, tmp)
        step[b] += 1
    return True


@njit
def camera_points(rows: np.ndarray, t_w_c: np.ndarray, t_w_o: np.ndarray, p_o: np.ndarray, out: np.ndarray) -> None:
    """out[b] (N, 3) = T_c_o p_o of the rows listed in ``rows``, with T_c_o = T_w_c^-1 T_w_o."""
    rco = np.empty((3, 3))
    tco = np.empty(3)
    for r in range(rows.shape[0]):
        b = rows[r]
        relative_pose(t_w_c[b], t_w_o[b], rco, tco)
        for k in range(p_o.shape[0]):
            px, py, pz = p_o[k, 0], p_o[k, 1], p_o[k, 2]
            out[b, k, 0] = rco[0, 0] * px + rco[0, 1] * py + rco[0, 2] * pz + tco[0]
            out[b, k, 1] = rco[1, 0] * px + rco[1, 1] * py + rco[1, 2] * pz + tco[1]
            out[b, k, 2] = rco[2, 0] * px + rco[2, 1] * py + rco[2, 2] * pz + tco[2]


class KinematicPlant:
    """B free-flying cameras and their targets (see the module docstring).

    Args:
        batch: number of rows B.
        object_points: (N, 3) target points in the target frame, m.
        limits: (6,) twist per unit action (max_linear x3 in m/s, max_angular x3 in rad/s).
        dt: control period, s.
        action_latency: steps between an action and its effect (>= 0).
        accel_limits: (6,) the largest change of each twist axis per second (m/s^2 x3, rad/s^2 x3; inf: no
            limit); default none.
    """

    def __init__(
        self,
        batch: int,
        object_points: np.ndarray,
        limits: np.ndarray,
        dt: float,
        action_latency: int,
        accel_limits: np.ndarray | None = None,
    ) -> None:
        b = int(batch)
        self.object_points = np.ascontiguousarray(object_points, dtype=np.float64)
        self.limits = np.ascontiguousarray(limits, dtype=np.float64)
        self.dt = float(dt)
        accel = np.full(6, np.inf) if accel_limits is None else np.asarray(accel_limits, dtype=np.float64)
        #: the largest change of the normalized twist per step, (6,)
        self.accel_step = np.ascontiguousarray(accel * self.dt / self.limits)
        self.T_w_c = np.tile(np.eye(4), (b, 1, 1))
        self.T_w_o = np.tile(np.eye(4), (b, 1, 1))
        self.twist_const = np.zeros((b, 6))
        self.twist_amp = np.zeros((b, 6))
        self.twist_omega = np.zeros(b)
        self.twist_phase = np.zeros(b)
        self.step_count = np.zeros(b, dtype=np.int64)
        self.queue = np.zeros((b, int(action_latency), 6))
        #: the last action after clipping, (B, 6) (before the latency queue)
        self.prev_action = np.zeros((b, 6))
        #: the normalized twist in effect over the last step, (B, 6) in [-1, 1]
        self.applied = np.zeros((b, 6))
        self.points_c = np.zeros((b, self.object_points.shape[0], 3))
        self._no_hold = np.zeros(b, dtype=np.bool_)

    #: ``advance`` can leave rows as they are (``hold``): the vector env holds the sub-envs whose episode
    #: ended under DISABLED autoreset until they are reset
    holds = True

    def reset_rows(
        self, rows: np.ndarray, T_c_o: np.ndarray, motion: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    ) -> None:
        """Start rows with the camera at the world origin, the target at T_c_o (k, 4, 4), the target
        motion (constant twist (k, 6), amplitude (k, 6), omega (k,), phase (k,)), an empty queue, at rest."""
        self.T_w_c[rows] = np.eye(4)
        self.T_w_o[rows] = T_c_o
        self.twist_const[rows], self.twist_amp[rows], self.twist_omega[rows], self.twist_phase[rows] = motion
        self.step_count[rows] = 0
        self.queue[rows] = 0.0
        self.prev_action[rows] = 0.0
        self.applied[rows] = 0.0

    def advance(self, action: np.ndarray, hold: np.ndarray | None = None) -> bool:
        """Apply (B, 6) C-contiguous float64 actions for one dt; False (nothing moved) if one is not finite.
        ``hold`` (B,) bool: rows left as they are (their actions ignored, their step count kept)."""
        return bool(
            advance(
                action,
                self.queue,
                self.limits,
                self.accel_step,
                self.dt,
                self.T_w_c,
                self.T_w_o,
                self.twist_const,
                self.twist_amp,
                self.twist_omega,
                self.twist_phase,
                self.step_count,
                self.prev_action,
                self.applied,
                self._no_hold if hold is None else np.ascontiguousarray(hold, dtype=np.bool_),
            )
        )

    def camera_points(self, rows: np.ndarray) -> np.ndarray:
        """The target points in the camera frames, (B, N, 3) (only ``rows`` are brought up to date)."""
        camera_points(rows, self.T_w_c, self.T_w_o, self.object_points, self.points_c)
        return self.points_c

    def T_c_o(self) -> np.ndarray:
        """(B, 4, 4) true target poses in the camera frames."""
        return relative_poses(self.T_w_c, self.T_w_o)
