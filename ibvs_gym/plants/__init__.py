"""The plants of the servo envs: what moves, and how an action moves it.

A plant holds B rows and moves them by the normalized actions: the free-flying camera of PointServo
(``camera.KinematicPlant``) and the MuJoCo arm (``ibvs_gym.arm.plant.ArmPlant``) both stand on the same
actuator (``actuator``: clip, latency, acceleration limits) and end episodes through the same reasons
(``REASONS``). The sensor, the task and the env (``ibvs_gym.envs.core.ServoCore``) talk to any plant
through ``Plant``. This floor lies below the arm and the envs: neither imports back up.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

#: The failure reasons (index 0: none), in order of precedence: the task's (behind the camera, too close,
#: too far, out of view: ``ibvs_gym.envs.task``), then the arm plant's (a joint at its limit, a singular
#: Jacobian, a contact: ``ibvs_gym.arm.plant``).
REASONS = ("", "behind_camera", "too_close", "too_far", "out_of_view", "joint_limit", "singular", "collision")


@runtime_checkable
class Plant(Protocol):
    """What the env asks of a plant of B rows.

    Attributes:
        T_w_c, T_w_o: (B, 4, 4) the camera's and the target's poses in the plant's world frame.
        prev_action: (B, 6) the last action after clipping (the observation's previous action).
        applied: (B, 6) the normalized twist in effect over the last step.
        step_count: (B,) steps since each row's reset.
    """

    T_w_c: np.ndarray
    T_w_o: np.ndarray
    prev_action: np.ndarray
    applied: np.ndarray
    step_count: np.ndarray

    def reset_rows(self, rows: np.ndarray, T_c_o: np.ndarray, motion: tuple[np.ndarray, ...]) -> None:
        """Start ``rows`` with the target at ``T_c_o`` (k, 4, 4) in the camera frame and its motion."""

    def advance(self, action: np.ndarray, hold: np.ndarray | None = None) -> bool:
        """Apply (B, 6) actions for one control period; False (nothing moved) if one is not finite. A plant
        whose ``holds`` attribute is true leaves the rows in ``hold`` (B,) bool as they are."""

    def camera_points(self, rows: np.ndarray) -> np.ndarray:
        """The target points in the camera frames, (B, N, 3) (``rows`` brought up to date)."""

    def T_c_o(self) -> np.ndarray:
        """(B, 4, 4) the true target poses in the camera frames."""


__all__ = ["REASONS", "Plant"]
