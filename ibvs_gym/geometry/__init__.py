"""Lie groups SO(3) and SE(3), batched over leading axes."""

from ibvs_gym.geometry import se3, so3

__all__ = ["se3", "so3"]
