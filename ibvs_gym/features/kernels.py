"""Compiled kernels of the point features: projection of object points and the interaction matrix.

The numpy-facing API is ``ibvs_gym.features.points``; the controllers' fused IBVS kernel and the
simulator call these from compiled code. Flat batches, float64, C-contiguous.

References:
    Chaumette & Hutchinson, "Visual servo control, Part I: Basic approaches", IEEE RAM 2006, eq. 11.
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._numba import njit
from ibvs_gym.geometry.kernels import relative_pose


@njit
def project_points(t_w_c: np.ndarray, t_w_o: np.ndarray, p_o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized coordinates and depths of object points seen from the camera.

    t_w_c, t_w_o: (B, 4, 4); p_o: (B, N, 3). Returns xy (B, N, 2) and Z (B, N), with
    T_c_o = T_w_c^-1 T_w_o as ViSP's simulator computes it. Z <= 0 yields non-finite xy for the
    caller to reject.
    """
    nb_, n = p_o.shape[0], p_o.shape[1]
    xy = np.empty((nb_, n, 2))
    z = np.empty((nb_, n))
    project_points_into(t_w_c, t_w_o, p_o, xy, z)
    return xy, z


@njit
def project_points_into(t_w_c: np.ndarray, t_w_o: np.ndarray, p_o: np.ndarray, xy: np.ndarray, z: np.ndarray) -> None:
    """``project_points`` into the caller's xy (B, N, 2) and z (B, N) (the B = 1 loop: an array handed out by
    a kernel costs more to box than to make beforehand)."""
    nb_, n = p_o.shape[0], p_o.shape[1]
    rco = np.empty((3, 3))
    tco = np.empty(3)
    for b in range(nb_):
        relative_pose(t_w_c[b], t_w_o[b], rco, tco)
        for k in range(n):
            px, py, pz = p_o[b, k, 0], p_o[b, k, 1], p_o[b, k, 2]
            cx = rco[0, 0] * px + rco[0, 1] * py + rco[0, 2] * pz + tco[0]
            cy = rco[1, 0] * px + rco[1, 1] * py + rco[1, 2] * pz + tco[1]
            cz = rco[2, 0] * px + rco[2, 1] * py + rco[2, 2] * pz + tco[2]
            z[b, k] = cz
            xy[b, k, 0] = cx / cz
            xy[b, k, 1] = cy / cz


@njit
def interaction_into(xy: np.ndarray, z: np.ndarray, out: np.ndarray, scale: float, add: bool) -> None:
    """out (2N, 6) (+)= scale * L(xy (N, 2), Z (N,))."""
    for k in range(xy.shape[0]):
        x, y = xy[k, 0], xy[k, 1]
        iz = 1.0 / z[k]
        r0 = 2 * k
        r1 = r0 + 1
        vals0 = (-iz, 0.0, x * iz, x * y, -(1.0 + x * x), y)
        vals1 = (0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x)
        for j in range(6):
            if add:
                out[r0, j] += scale * vals0[j]
                out[r1, j] += scale * vals1[j]
            else:
                out[r0, j] = scale * vals0[j]
                out[r1, j] = scale * vals1[j]


@njit
def interaction_matrix(xy: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(B, N, 2), (B, N) -> (B, 2N, 6) stacked point interaction matrices."""
    out = np.empty((xy.shape[0], 2 * xy.shape[1], 6))
    for b in range(xy.shape[0]):
        interaction_into(xy[b], z[b], out[b], 1.0, False)
    return out
