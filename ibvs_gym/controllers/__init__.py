"""Analytic visual-servo controllers (pure math: numpy, numba, OpenCV for PnP; no gym)."""

from ibvs_gym.controllers.boundary import BoundaryIBVS
from ibvs_gym.controllers.depth import DepthObserver, ObservedDepthIBVS
from ibvs_gym.controllers.gains import AdaptiveGain
from ibvs_gym.controllers.hybrid import HybridVS
from ibvs_gym.controllers.ibvs import IBVS
from ibvs_gym.controllers.law import lstsq, saturate_twist, servo_law
from ibvs_gym.controllers.partitioned import PartitionedIBVS
from ibvs_gym.controllers.pbvs import PBVS, estimate_pose, estimate_poses
from ibvs_gym.controllers.photometric import PhotometricVS, photometric_twist
from ibvs_gym.controllers.qp import ConstrainedIBVS
from ibvs_gym.controllers.second_order import SecondOrderIBVS
from ibvs_gym.controllers.tracking import TrackingIBVS

__all__ = [
    "IBVS",
    "PBVS",
    "AdaptiveGain",
    "BoundaryIBVS",
    "ConstrainedIBVS",
    "DepthObserver",
    "HybridVS",
    "ObservedDepthIBVS",
    "PartitionedIBVS",
    "PhotometricVS",
    "SecondOrderIBVS",
    "TrackingIBVS",
    "estimate_pose",
    "estimate_poses",
    "lstsq",
    "photometric_twist",
    "saturate_twist",
    "servo_law",
]
