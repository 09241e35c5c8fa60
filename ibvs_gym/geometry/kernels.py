"""Compiled SO(3)/SE(3) kernels behind ``so3`` and ``se3`` (flat batches, float64, C-contiguous).

The numpy-facing API is ``ibvs_gym.geometry.so3`` / ``se3``; these are the compiled bodies, public so
that the kernels of other layers (the simulator, the env's plant and sensor) call the same math from
compiled code. ``*_into`` functions write one result into a preallocated array.

References:
    Barfoot, "State Estimation for Robotics", 2017, sec. 7.1.3 (eqs. 7.14, 7.85-7.86).
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym._numba import njit

# Below this rotation angle the trigonometric coefficients use their Taylor series (error < 1e-21).
SMALL_ANGLE = 1e-2


@njit
def exp_coefficients(theta2: float) -> tuple[float, float, float]:
    """A = sin(t)/t, B = (1 - cos t)/t^2, C = (t - sin t)/t^3 for t^2 = theta2."""
    theta = math.sqrt(theta2)
    if theta < SMALL_ANGLE:
        t4 = theta2 * theta2
        t6 = t4 * theta2
        a = 1.0 - theta2 / 6.0 + t4 / 120.0 - t6 / 5040.0
        b = 0.5 - theta2 / 24.0 + t4 / 720.0 - t6 / 40320.0
        c = 1.0 / 6.0 - theta2 / 120.0 + t4 / 5040.0 - t6 / 362880.0
    else:
        s = math.sin(theta)
        h = math.sin(0.5 * theta)
        a = s / theta
        b = 2.0 * h * h / theta2  # 1 - cos t = 2 sin^2(t/2), free of cancellation
        c = (theta - s) / (theta2 * theta)
    return a, b, c


@njit
def rodrigues(wx: float, wy: float, wz: float, a: float, b: float, out: np.ndarray) -> None:
    """out[:3, :3] = I + a [w]x + b [w]x^2."""
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    xy, xz, yz = wx * wy, wx * wz, wy * wz
    out[0, 0] = 1.0 - b * (yy + zz)
    out[0, 1] = b * xy - a * wz
    out[0, 2] = b * xz + a * wy
    out[1, 0] = b * xy + a * wz
    out[1, 1] = 1.0 - b * (xx + zz)
    out[1, 2] = b * yz - a * wx
    out[2, 0] = b * xz - a * wy
    out[2, 1] = b * yz + a * wx
    out[2, 2] = 1.0 - b * (xx + yy)


@njit
def so3_exp(w: np.ndarray) -> np.ndarray:
    """(B, 3) rotation vectors -> (B, 3, 3) rotation matrices."""
    out = np.empty((w.shape[0], 3, 3))
    for i in range(w.shape[0]):
        wx, wy, wz = w[i, 0], w[i, 1], w[i, 2]
        a, b, _ = exp_coefficients(wx * wx + wy * wy + wz * wz)
        rodrigues(wx, wy, wz, a, b, out[i])
    return out


@njit
def so3_log_one(r: np.ndarray) -> tuple[float, float, float]:
    """Rotation vector of one rotation matrix, accurate near 0 and near pi."""
    c = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    vx = r[2, 1] - r[1, 2]
    vy = r[0, 2] - r[2, 0]
    vz = r[1, 0] - r[0, 1]
    s = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)  # sin(theta)
    theta = math.atan2(s, c)
    if c > -0.9:
        # w = theta / (2 sin theta) * vee(R - R^T)
        if theta < SMALL_ANGLE:
            t2 = theta * theta
            f = 0.5 * (1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0)
        else:
            f = 0.5 * theta / s
        return f * vx, f * vy, f * vz
    # Near pi, vee(R - R^T) vanishes: read the axis off the symmetric part instead,
    # (R + R^T)/2 - cos(theta) I = (1 - cos theta) u u^T, using its largest diagonal entry.
    one_minus_c = 1.0 - c
    b00 = r[0, 0] - c
    b11 = r[1, 1] - c
    b22 = r[2, 2] - c
    if b00 >= b11 and b00 >= b22:
        d = math.sqrt(b00 * one_minus_c)
        ux, uy, uz = b00 / d, 0.5 * (r[0, 1] + r[1, 0]) / d, 0.5 * (r[0, 2] + r[2, 0]) / d
    elif b11 >= b22:
        d = math.sqrt(b11 * one_minus_c)
        ux, uy, uz = 0.5 * (r[0, 1] + r[1, 0]) / d, b11 / d, 0.5 * (r[1, 2] + r[2, 1]) / d
    else:
        d = math.sqrt(b22 * one_minus_c)
        ux, uy, uz = 0.5 * (r[0, 2] + r[2, 0]) / d, 0.5 * (r[1, 2] + r[2, 1]) / d, b22 / d
    if ux * vx + uy * vy + uz * vz < 0.0:  # vee(R - R^T) = 2 sin(theta) u fixes the sign
        ux, uy, uz = -ux, -uy, -uz
    return theta * ux, theta * uy, theta * uz


@njit
def so3_log(r: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotation matrices -> (B, 3) rotation vectors with norm in [0, pi]."""
    out = np.empty((r.shape[0], 3))
    for i in range(r.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = so3_log_one(r[i])
    return out


@njit
def se3_exp_into(xi: np.ndarray, out: np.ndarray) -> None:
    """out (4, 4) = exp of the twist xi = (v, w), the closed form with V = I + B[w]x + C[w]x^2."""
    vx, vy, vz, wx, wy, wz = xi[0], xi[1], xi[2], xi[3], xi[4], xi[5]
    a, b, c = exp_coefficients(wx * wx + wy * wy + wz * wz)
    rodrigues(wx, wy, wz, a, b, out)
    # V v = v + b (w x v) + c (w x (w x v))
    cx = wy * vz - wz * vy
    cy = wz * vx - wx * vz
    cz = wx * vy - wy * vx
    ccx = wy * cz - wz * cy
    ccy = wz * cx - wx * cz
    ccz = wx * cy - wy * cx
    out[0, 3] = vx + b * cx + c * ccx
    out[1, 3] = vy + b * cy + c * ccy
    out[2, 3] = vz + b * cz + c * ccz
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@njit
def se3_exp_checked(xi: np.ndarray, max_metric: float, max_angle: float) -> tuple[np.ndarray, int]:
    """(B, 6) twists (v, w) -> (B, 4, 4) homogeneous transforms, with the input checks in the same pass:
    (transforms, 0), or (unfinished, status) with status 1 for a value that is not finite, 2 for a
    translation beyond +-max_metric, 3 for a rotation component beyond +-max_angle (``se3.exp`` words the
    errors)."""
    out = np.empty((xi.shape[0], 4, 4))
    for i in range(xi.shape[0]):
        for j in range(6):
            v = xi[i, j]
            if not math.isfinite(v):
                return out, 1
            if abs(v) > (max_metric if j < 3 else max_angle):
                return out, 2 if j < 3 else 3
        se3_exp_into(xi[i], out[i])
    return out, 0


@njit
def se3_log(t: np.ndarray) -> np.ndarray:
    """(B, 4, 4) homogeneous transforms -> (B, 6) twists (v, w)."""
    out = np.empty((t.shape[0], 6))
    for i in range(t.shape[0]):
        wx, wy, wz = so3_log_one(t[i, :3, :3])
        theta2 = wx * wx + wy * wy + wz * wz
        theta = math.sqrt(theta2)
        # V^-1 = I - 1/2 [w]x + d [w]x^2, d = (1 - (t/2) cot(t/2)) / t^2
        if theta < SMALL_ANGLE:
            d = 1.0 / 12.0 + theta2 / 720.0 + theta2 * theta2 / 30240.0
        else:
            half = 0.5 * theta
            d = (1.0 - half * math.cos(half) / math.sin(half)) / theta2
        px, py, pz = t[i, 0, 3], t[i, 1, 3], t[i, 2, 3]
        cx = wy * pz - wz * py
        cy = wz * px - wx * pz
        cz = wx * py - wy * px
        ccx = wy * cz - wz * cy
        ccy = wz * cx - wx * cz
        ccz = wx * cy - wy * cx
        out[i, 0] = px - 0.5 * cx + d * ccx
        out[i, 1] = py - 0.5 * cy + d * ccy
        out[i, 2] = pz - 0.5 * cz + d * ccz
        out[i, 3], out[i, 4], out[i, 5] = wx, wy, wz
    return out


@njit
def relative_pose(wc: np.ndarray, wo: np.ndarray, rco: np.ndarray, tco: np.ndarray) -> None:
    """R_c_o = R_w_c^T R_w_o and t_c_o = R_w_c^T (t_w_o - t_w_c) of two (4, 4) poses, into rco, tco."""
    for i in range(3):
        for j in range(3):
            rco[i, j] = wc[0, i] * wo[0, j] + wc[1, i] * wo[1, j] + wc[2, i] * wo[2, j]
        tco[i] = wc[0, i] * (wo[0, 3] - wc[0, 3]) + wc[1, i] * (wo[1, 3] - wc[1, 3]) + wc[2, i] * (wo[2, 3] - wc[2, 3])


@njit
def right_multiply(a: np.ndarray, b: np.ndarray, tmp: np.ndarray) -> None:
    """a <- a @ b for 4x4 homogeneous matrices."""
    for i in range(4):
        for j in range(4):
            tmp[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j] + a[i, 3] * b[3, j]
    for i in range(4):
        for j in range(4):
            a[i, j] = tmp[i, j]


@njit
def move_in_body_frame(t: np.ndarray, xi: np.ndarray, step: np.ndarray, tmp: np.ndarray) -> None:
    """t <- t @ exp(xi) for a 4x4 pose and a twist times dt xi (6,) (``step``, ``tmp``: 4x4 scratch): the
    one integration step of every camera and target (the simulator's and the envs' plants)."""
    se3_exp_into(xi, step)
    right_multiply(t, step, tmp)


@njit
def integrate_body(t_w_c: np.ndarray, twist: np.ndarray, dt: float) -> np.ndarray:
    """(B, 4, 4) poses moved in their own frame: T_w_c @ exp(twist * dt)."""
    out = np.empty_like(t_w_c)
    integrate_body_into(t_w_c, twist, dt, out)
    return out


@njit
def integrate_body_into(t_w_c: np.ndarray, twist: np.ndarray, dt: float, out: np.ndarray) -> None:
    """``integrate_body`` into the caller's out (B, 4, 4) (which may be t_w_c itself)."""
    step = np.empty((4, 4))
    tmp = np.empty((4, 4))
    xi = np.empty(6)
    for b in range(t_w_c.shape[0]):
        for j in range(6):
            xi[j] = twist[b, j] * dt
        for i in range(4):  # element by element: a row copy compiles numpy's shape-mismatch message
            for j in range(4):
                out[b, i, j] = t_w_c[b, i, j]
        move_in_body_frame(out[b], xi, step, tmp)
