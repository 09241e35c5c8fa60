"""Lie groups SO(3) and SE(3), batched over leading axes, and frame helpers."""

from ibvs_gym.geometry import se3, so3
from ibvs_gym.geometry.frames import relative_poses, transform_points

__all__ = ["relative_poses", "se3", "so3", "transform_points"]
