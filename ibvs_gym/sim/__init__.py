"""Simulators: the kinematic closed loop (numpy/numba, batched)."""

from ibvs_gym.sim.kinematic import (
    KinematicSim,
    ServoResult,
    desired_features,
    run_servo,
    run_servo_batch,
    square_target,
)

__all__ = ["KinematicSim", "ServoResult", "desired_features", "run_servo", "run_servo_batch", "square_target"]
