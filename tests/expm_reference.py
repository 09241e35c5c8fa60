"""The independent reference of the controller oracles: the 4x4 twist matrix that scipy.linalg.expm
integrates (T <- T expm(hat(twist) dt)), written apart from ibvs_gym.geometry."""

import numpy as np


def hat(twist: np.ndarray) -> np.ndarray:
    """The 4x4 se(3) matrix of a twist (vx, vy, vz, wx, wy, wz)."""
    v, w = twist[:3], twist[3:]
    return np.array([[0, -w[2], w[1], v[0]], [w[2], 0, -w[0], v[1]], [-w[1], w[0], 0, v[2]], [0, 0, 0, 0.0]])
