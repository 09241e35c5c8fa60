"""Simulators: the kinematic closed loop (numpy/numba, batched)."""

from ibvs_gym.sim.kinematic import KinematicSim, ServoResult, desired_features, run_servo, square_target

__all__ = ["KinematicSim", "ServoResult", "desired_features", "run_servo", "square_target"]
