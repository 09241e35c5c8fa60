"""The gymnasium environments: single, natively vectorized, and the scenario tiers."""

from ibvs_gym.envs.point_servo import PointServoEnv, PointServoGoalEnv, PointTrackingEnv
from ibvs_gym.envs.scenarios import NOISY, TIERS, Noise, Tier
from ibvs_gym.envs.vector import PointServoVectorEnv, PointTrackingVectorEnv

__all__ = [
    "NOISY",
    "TIERS",
    "Noise",
    "PointServoEnv",
    "PointServoGoalEnv",
    "PointServoVectorEnv",
    "PointTrackingEnv",
    "PointTrackingVectorEnv",
    "Tier",
]
