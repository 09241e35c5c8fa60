"""Cartesian impedance control of the torque-driven arm at its tool (the probe's tip): the inner loop of the
vision-impedance env (``envs.impedance_servo``), run at every MuJoCo step (2 ms).

The law (Hogan's impedance control, with the inertia shaped by force feedback; Siciliano et al.,
*Robotics*, 2009, section 9.3): with e = (p - p_ref, log(R R_ref^T)) the tool's pose error in the world
frame (position, and the rotation vector of the orientation error), its velocity error
de = J qdot - v_ref, the measured external wrench h_e at the tool and the push h_p = f_push z_ref (a
force along the reference's axis, the tool pressing forward), the torques

    a   = M^-1 (h_e + h_p - D de - K e)
    tau = J^T (Lambda (a - Jdot qdot) - h_e) + qfrc_bias,      Lambda = (J M_q^-1 J^T)^-1

give, where the sensor is exact and the torques are within their limits, the closed loop
M dde + D de + K e = h_e + h_p for the tool: in free space the response of a second-order system of the
chosen diagonal M, D, K (``Impedance``); against a rigid surface a steady force K times the reference's
penetration (plus the push). M_q^-1 J^T is MuJoCo's ``mj_solveM`` on the Jacobian's rows (the joint-space
inertia already factorized by ``mj_step1``), Jdot qdot ``mj_jacDot``, qfrc_bias the gravity, Coriolis
and centrifugal forces of ``mj_rne``. The torques are clipped to the motors' rated torques.

The wrench h_e comes from the flange's F/T sensor (MuJoCo's force and torque sensors at the probe's mount,
site ``ft``: the flange's force on the probe): the environment's force on the probe is minus the sensor's
force minus the probe's weight, its torque moved to the tool point. The probe's own inertia (50 g) is
not compensated (below 0.1 N at the accelerations of the task).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ibvs_gym._checks import as_float
from ibvs_gym._numba import njit
from ibvs_gym.geometry.kernels import so3_log_one

#: Gravity, m/s^2 (the MJCF's default, along the world's -z).
GRAVITY = 9.81


@dataclass(frozen=True)
class Impedance:
    """The tool's desired impedance, diagonal: translation (mass M kg, stiffness K N/m, damping ratio) and
    rotation (inertia kg m^2, stiffness N m/rad, damping ratio); D = 2 ratio sqrt(K M) on each axis."""

    mass: float = 1.0
    stiffness: float = 500.0
    damping_ratio: float = 1.0
    inertia: float = 0.02
    rotational_stiffness: float = 10.0
    rotational_damping_ratio: float = 1.0

    def __post_init__(self) -> None:
        for name, low, high in (
            ("mass", 0.01, 100.0),
            ("stiffness", 1.0, 1e5),
            ("damping_ratio", 0.0, 10.0),
            ("inertia", 1e-4, 10.0),
            ("rotational_stiffness", 0.01, 1e4),
            ("rotational_damping_ratio", 0.0, 10.0),
        ):
            object.__setattr__(self, name, as_float(getattr(self, name), name, low=low, high=high))

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, D, K), each the (6,) diagonal: three translation then three rotation entries."""
        m, k = np.r_[[self.mass] * 3, [self.inertia] * 3], np.r_[[self.stiffness] * 3, [self.rotational_stiffness] * 3]
        ratio = np.r_[[self.damping_ratio] * 3, [self.rotational_damping_ratio] * 3]
        return m, 2.0 * ratio * np.sqrt(k * m), k

    def step_response(self, t: np.ndarray) -> np.ndarray:
        """The translation's closed-form response to a unit step of the reference at t = 0 from rest:
        e(t) / e(0) of M dde + D de + K e = 0 with e(0) = 1, de(0) = 0 (under-, critically or over-damped)."""
        t = np.asarray(t, dtype=np.float64)
        wn, z = math.sqrt(self.stiffness / self.mass), self.damping_ratio
        if abs(z - 1.0) < 1e-9:
            return (1.0 + wn * t) * np.exp(-wn * t)
        if z < 1.0:
            wd = wn * math.sqrt(1.0 - z * z)
            return np.exp(-z * wn * t) * (np.cos(wd * t) + z * wn / wd * np.sin(wd * t))
        r = wn * math.sqrt(z * z - 1.0)
        s1, s2 = -z * wn + r, -z * wn - r
        return (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s2 - s1)


@njit
def external_wrench(
    f_s: np.ndarray, t_s: np.ndarray, R_ft: np.ndarray, p_ft: np.ndarray, p_com: np.ndarray, p_tool: np.ndarray,
    probe_mass: float, out: np.ndarray,
) -> None:  # fmt: skip
    """out (6,) = the environment's wrench on the probe at the tool point, world frame (force, torque), from
    the sensor's force f_s and torque t_s (3,) in the mount's frame R_ft (3, 3) at p_ft, the probe's centre
    of mass p_com and its mass (see the module docstring)."""
    w = probe_mass * GRAVITY
    f = R_ft @ f_s
    t = R_ft @ t_s
    fe = -f
    fe[2] += w  # minus the weight m g, g along -z
    # the torque about the mount: minus the sensor's, minus the weight's moment (c - p) x (0, 0, -w) = (-cy w, cx w, 0)
    cx, cy = p_com[0] - p_ft[0], p_com[1] - p_ft[1]
    te = -t
    te[0] += cy * w
    te[1] -= cx * w
    # moved to the tool: t_tool = t_mount - (p_tool - p_ft) x f
    rx, ry, rz = p_tool[0] - p_ft[0], p_tool[1] - p_ft[1], p_tool[2] - p_ft[2]
    out[0], out[1], out[2] = fe[0], fe[1], fe[2]
    out[3] = te[0] - (ry * fe[2] - rz * fe[1])
    out[4] = te[1] - (rz * fe[0] - rx * fe[2])
    out[5] = te[2] - (rx * fe[1] - ry * fe[0])


@njit
def impedance_torque(
    J: np.ndarray, X: np.ndarray, jdot_qdot: np.ndarray, qvel: np.ndarray, bias: np.ndarray,
    p: np.ndarray, R: np.ndarray, p_ref: np.ndarray, R_ref: np.ndarray, v_ref: np.ndarray, h_e: np.ndarray,
    push: float, M: np.ndarray, D: np.ndarray, K: np.ndarray, limits: np.ndarray, tau: np.ndarray,
) -> None:  # fmt: skip
    """tau (nv,) of the law in the module docstring. J (6, nv) the tool's world Jacobian [jacp; jacr],
    X (6, nv) = (M_q^-1 J^T)^T (``mj_solveM`` of J's rows), jdot_qdot (6,), qvel and bias (nv,), the tool's
    pose (p (3,), R (3, 3)), the reference's (p_ref, R_ref) and twist v_ref (6,, world: the tool point's
    velocity, the angular velocity), the external wrench h_e (6,), the push (N), the diagonals M, D, K (6,)
    and the torque limits (nu,): tau (nu,) is the first nu joints' (the arm's; a later degree of freedom,
    the compliant pad's, is not actuated)."""
    e = np.empty(6)
    for i in range(3):
        e[i] = p[i] - p_ref[i]
    e[3], e[4], e[5] = so3_log_one(R @ R_ref.T)
    xdot = J @ qvel
    a = np.empty(6)
    for i in range(6):
        h = h_e[i]
        if i < 3:
            h += push * R_ref[i, 2]
        a[i] = (h - D[i] * (xdot[i] - v_ref[i]) - K[i] * e[i]) / M[i] - jdot_qdot[i]
    lam_inv = J @ X.T
    F = np.linalg.solve(lam_inv, a) - h_e
    for j in range(tau.shape[0]):
        s = bias[j]
        for i in range(6):
            s += J[i, j] * F[i]
        tau[j] = min(max(s, -limits[j]), limits[j])


@njit
def move_reference(p_ref: np.ndarray, R_ref: np.ndarray, step: np.ndarray) -> None:
    """The reference pose (p_ref, R_ref) times ``step`` (4, 4), a motion in its own frame, in place."""
    R = R_ref.copy()
    for i in range(3):
        for j in range(3):
            p_ref[i] += R[i, j] * step[j, 3]
            acc = 0.0
            for k in range(3):
                acc += R[i, k] * step[k, j]
            R_ref[i, j] = acc


__all__ = ["GRAVITY", "Impedance", "external_wrench", "impedance_torque", "move_reference"]
