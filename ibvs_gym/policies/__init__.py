"""The analytic controllers as policies with stable-baselines3's ``predict`` signature.

They read only the observation (the same array an agent gets: noisy, held-when-dropped features
normalized with the believed intrinsics, depth estimates, desired features and depths) and their
twist goes through the same action scaling as the agent's: action = twist / limits, scaled by one
common factor into [-1, 1] so the direction is kept, after which the env's per-axis clip is a no-op.
Nothing privileged is used; PBVS uses the target's geometry, which any PBVS implementation needs.

Anything with ``predict`` works with SB3's ``evaluate_policy`` and the ibvs-gym benchmark, IBVS and
PPO alike. The package: ``base`` (the shared bases and the env accessors every policy reads its env
through), ``points`` (the point laws), ``features`` (the other features' laws), ``photometric``,
``keypoints`` (the laws on a keypoint front end's correspondences).
"""

from ibvs_gym.envs.layout import ObservationLayout
from ibvs_gym.policies.base import DEPTH_FLOOR, accel_limits_of, env_config, env_spaces, eye_to_hand_of
from ibvs_gym.policies.features import EllipseIBVSPolicy, LineIBVSPolicy, MomentIBVSPolicy, StereoIBVSPolicy
from ibvs_gym.policies.keypoints import KeypointEssentialPolicy, KeypointHomographyPolicy, KeypointIBVSPolicy
from ibvs_gym.policies.photometric import PhotometricVSPolicy
from ibvs_gym.policies.points import (
    BoundaryIBVSPolicy,
    ConstrainedIBVSPolicy,
    HomographyVSPolicy,
    HybridVSPolicy,
    IBVSPolicy,
    ObservedDepthIBVSPolicy,
    PartitionedIBVSPolicy,
    PBVSPolicy,
    SecondOrderIBVSPolicy,
    TrackingIBVSPolicy,
)

__all__ = [
    "DEPTH_FLOOR",
    "BoundaryIBVSPolicy",
    "ConstrainedIBVSPolicy",
    "EllipseIBVSPolicy",
    "HomographyVSPolicy",
    "HybridVSPolicy",
    "IBVSPolicy",
    "KeypointEssentialPolicy",
    "KeypointHomographyPolicy",
    "KeypointIBVSPolicy",
    "LineIBVSPolicy",
    "MomentIBVSPolicy",
    "ObservationLayout",
    "ObservedDepthIBVSPolicy",
    "PBVSPolicy",
    "PartitionedIBVSPolicy",
    "PhotometricVSPolicy",
    "SecondOrderIBVSPolicy",
    "StereoIBVSPolicy",
    "TrackingIBVSPolicy",
    "accel_limits_of",
    "env_config",
    "env_spaces",
    "eye_to_hand_of",
]
