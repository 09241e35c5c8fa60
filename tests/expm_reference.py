"""The independent reference of the controller oracles: the 4x4 twist matrix that scipy.linalg.expm
integrates (T <- T expm(hat(twist) dt)), and poses from a rotation vector, written apart from
ibvs_gym.geometry."""

import numpy as np
from scipy.spatial.transform import Rotation


def pose(rotvec_deg=(0, 0, 0), t=(0, 0, 0)) -> np.ndarray:
    """The 4x4 pose of rotation vector ``rotvec_deg`` (theta u, deg) and translation ``t`` (m)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


def hat(twist: np.ndarray) -> np.ndarray:
    """The 4x4 se(3) matrix of a twist (vx, vy, vz, wx, wy, wz)."""
    v, w = twist[:3], twist[3:]
    return np.array([[0, -w[2], w[1], v[0]], [w[2], 0, -w[0], v[1]], [-w[1], w[0], 0, v[2]], [0, 0, 0, 0.0]])
