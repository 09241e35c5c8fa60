"""Visual features and their interaction matrices."""

from ibvs_gym.features.points import point_interaction_matrix, stack_features

__all__ = ["point_interaction_matrix", "stack_features"]
