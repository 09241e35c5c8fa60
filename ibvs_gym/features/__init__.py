"""Visual features and their interaction matrices."""

from ibvs_gym.features.ellipses import circle_ellipse, ellipse_interaction_matrix, ellipse_moments
from ibvs_gym.features.lines import line_error, line_features, line_interaction_matrix
from ibvs_gym.features.moments import (
    feature_interaction_matrix,
    moment_features,
    moment_features_interaction_matrix,
    moment_interaction_matrix,
    normalized_features,
    polygon_moments,
)
from ibvs_gym.features.points import point_interaction_matrix, stack_features
from ibvs_gym.features.stereo import stacked_interaction_matrix, stereo_depth

__all__ = [
    "circle_ellipse",
    "ellipse_interaction_matrix",
    "ellipse_moments",
    "feature_interaction_matrix",
    "line_error",
    "line_features",
    "line_interaction_matrix",
    "moment_features",
    "moment_features_interaction_matrix",
    "moment_interaction_matrix",
    "normalized_features",
    "point_interaction_matrix",
    "polygon_moments",
    "stack_features",
    "stacked_interaction_matrix",
    "stereo_depth",
]
