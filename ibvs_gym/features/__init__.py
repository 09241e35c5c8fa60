"""Visual features and their interaction matrices."""

from ibvs_gym.features.lines import line_error, line_features, line_interaction_matrix
from ibvs_gym.features.points import point_interaction_matrix, stack_features

__all__ = ["line_error", "line_features", "line_interaction_matrix", "point_interaction_matrix", "stack_features"]
