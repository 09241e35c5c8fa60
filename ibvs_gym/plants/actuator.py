"""The actuator every plant stands on: a normalized action becomes the twist in effect.

Per row: clip the action to [-1, 1] per axis, delay it by ``action_latency`` steps (a FIFO per row, zeros
at the start of an episode), and move the twist in effect towards it by at most the acceleration limits
times dt per axis (a camera or an arm that cannot change its velocity at once; no limit by default, and
then the twist is the command exactly). The plant scales it to its twist limits and moves by it: the
free-flying camera (``plants.camera``) in its own frame, the MuJoCo arm (``arm.plant``) through its joints.
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._numba import njit


@njit
def actuate_row(
    b: int,
    action: np.ndarray,
    queue: np.ndarray,
    accel_step: np.ndarray,
    prev_action: np.ndarray,
    applied: np.ndarray,
) -> None:
    """Row b's actuator: clip the action to [-1, 1] (``prev_action``), delay it through the latency queue
    (B, latency, 6), and move the twist in effect (``applied``, normalized) towards it by at most
    ``accel_step`` (6,) per axis (inf: no limit)."""
    lat = queue.shape[1]
    for j in range(6):
        a = min(1.0, max(-1.0, action[b, j]))
        prev_action[b, j] = a
        if lat > 0:
            c = queue[b, 0, j]
            for q in range(lat - 1):
                queue[b, q, j] = queue[b, q + 1, j]
            queue[b, lat - 1, j] = a
        else:
            c = a
        # the command itself when within reach (bitwise, so no limit changes nothing)
        if c - applied[b, j] > accel_step[j]:
            c = applied[b, j] + accel_step[j]
        elif applied[b, j] - c > accel_step[j]:
            c = applied[b, j] - accel_step[j]
        applied[b, j] = c


@njit
def actuate(
    action: np.ndarray,
    queue: np.ndarray,
    accel_step: np.ndarray,
    prev_action: np.ndarray,
    applied: np.ndarray,
    hold: np.ndarray,
) -> None:
    """``actuate_row`` of every row but those held (``hold`` (B,) bool: left as they are): the actuator
    alone, for a plant that moves otherwise (the MuJoCo arm)."""
    for b in range(action.shape[0]):
        if not hold[b]:
            actuate_row(b, action, queue, accel_step, prev_action, applied)
