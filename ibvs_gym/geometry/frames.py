"""Frame helpers over batches of poses: relative poses and point transforms.

Conventions as in ``se3``: ``T_a_b`` maps points of frame b into frame a (ViSP's ``aMb``); points are
rows (N, 3).
"""

from __future__ import annotations

import numpy as np


def relative_poses(T_w_c: np.ndarray, T_w_o: np.ndarray) -> np.ndarray:
    """T_c_o = T_w_c^-1 T_w_o for (B, 4, 4) camera and object poses, without a general inverse."""
    r = np.swapaxes(T_w_c[:, :3, :3], 1, 2)
    out = np.zeros_like(T_w_c)
    out[:, :3, :3] = r @ T_w_o[:, :3, :3]
    out[:, :3, 3] = np.einsum("bij,bj->bi", r, T_w_o[:, :3, 3] - T_w_c[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, 3) of frame b mapped through (B, 4, 4) transforms T_a_b: (B, N, 3) in frame a."""
    return np.einsum("bij,nj->bni", T[:, :3, :3], points) + T[:, None, :3, 3]
