"""The gymnasium environments: single, natively vectorized, and the scenario tiers.

Each env is assembled from a plant (``plant``), a sensor (``sensor``) and a task (``task``) in
``core.ServoCore``; the observation's layout is ``layout.ObservationLayout``.
"""

from ibvs_gym.envs.core import TrueState
from ibvs_gym.envs.layout import ObservationLayout
from ibvs_gym.envs.point_servo import PointServoEnv, PointServoGoalEnv, PointTrackingEnv
from ibvs_gym.envs.scenarios import LOCAL_TIERS, NOISY, TIERS, Noise, Tier
from ibvs_gym.envs.task import RewardWeights
from ibvs_gym.envs.vector import PointServoVectorEnv, PointTrackingVectorEnv

__all__ = [
    "LOCAL_TIERS",
    "NOISY",
    "TIERS",
    "Noise",
    "ObservationLayout",
    "PointServoEnv",
    "PointServoGoalEnv",
    "PointServoVectorEnv",
    "PointTrackingEnv",
    "PointTrackingVectorEnv",
    "RewardWeights",
    "Tier",
    "TrueState",
]
