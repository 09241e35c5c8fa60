"""The task of the point-servo envs: success, failure and reward, from the true state only.

``ServoTask`` reads the target points in the camera frames (from the plant) and the true camera:

- the error e: the mean over points of the true pixel distance to the desired pixel (``pixel_error``),
  and the largest one (``pixel_error_max``);
- failure (in order of precedence): ``behind_camera`` (a point at Z <= 0), ``too_close`` (Z < z_min),
  ``too_far`` (Z > z_max), ``out_of_view`` (a point outside the image, pixel centres 0 .. size - 1);
- success: no failure and ``pixel_error_max`` below the tolerance;
- the reward: progress log(1 + e_prev) - log(1 + e), ``success_bonus`` on success, ``-failure_penalty``
  on failure and ``-action_cost ||a||^2`` of the clipped action; each term also in ``info``.

The scenario tiers (initial poses, noise, target motion) are in ``ibvs_gym.envs.scenarios``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ibvs_gym._numba import njit
from ibvs_gym.camera import PinholeCamera

# Failure reasons (0 = none), in order of precedence.
NONE, BEHIND_CAMERA, TOO_CLOSE, TOO_FAR, OUT_OF_VIEW = 0, 1, 2, 3, 4
#: The reward terms, in the order of ``ServoTask.terms``'s columns (``info["reward_<term>"]``).
TERMS = ("progress", "success", "failure", "action")


@dataclass(frozen=True)
class RewardWeights:
    """The weights of the reward terms (see the module docstring).

    Args:
        success_bonus: added on the step that reaches success (>= 0).
        failure_penalty: subtracted on the step that fails (>= 0).
        action_cost: c in -c ||a||^2 (>= 0).
    """

    success_bonus: float = 10.0
    failure_penalty: float = 10.0
    action_cost: float = 0.01

    def __post_init__(self) -> None:
        for name in ("success_bonus", "failure_penalty", "action_cost"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value) and value >= 0)
            ):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
            # a float, as declared: an int beyond int64 (2**64) would make the compiled kernel's weights
            # an object array (found by the random-values test)
            object.__setattr__(self, name, float(value))


@njit
def assess(
    rows: np.ndarray,
    p_c: np.ndarray,
    k_true: np.ndarray,
    uv_star: np.ndarray,
    limits: np.ndarray,
    pixel_error: np.ndarray,
    pixel_error_max: np.ndarray,
    depth: np.ndarray,
    reason: np.ndarray,
) -> None:
    """Errors, largest depth and failure reason of the rows listed in ``rows``.

    p_c: (B, N, 3) points in the camera frames; k_true: fx, fy, cx, cy; uv_star (N, 2); limits: (width,
    height, z_min, z_max). A row with a point behind the camera gets infinite errors.
    """
    n = p_c.shape[1]
    fx, fy, cx, cy = k_true[0], k_true[1], k_true[2], k_true[3]
    width, height, z_min, z_max = limits[0], limits[1], limits[2], limits[3]
    for r in range(rows.shape[0]):
        b = rows[r]
        why = NONE
        err_sum = 0.0
        err_max = 0.0
        zmax_seen = 0.0
        for k in range(n):
            X, Y, Z = p_c[b, k, 0], p_c[b, k, 1], p_c[b, k, 2]
            zmax_seen = max(zmax_seen, Z)
            if Z <= 0.0:
                why = BEHIND_CAMERA
                continue
            if Z < z_min and why != BEHIND_CAMERA:
                why = TOO_CLOSE
            elif Z > z_max and why == NONE:
                why = TOO_FAR
            u = fx * X / Z + cx
            v = fy * Y / Z + cy
            if why == NONE and not (0.0 <= u <= width - 1.0 and 0.0 <= v <= height - 1.0):
                why = OUT_OF_VIEW
            d = math.hypot(u - uv_star[k, 0], v - uv_star[k, 1])
            err_sum += d
            err_max = max(err_max, d)
        reason[b] = why
        depth[b] = zmax_seen
        if why == BEHIND_CAMERA:
            pixel_error[b] = math.inf
            pixel_error_max[b] = math.inf
        else:
            pixel_error[b] = err_sum / n
            pixel_error_max[b] = err_max


@njit
def rewards(
    pixel_error: np.ndarray,
    pixel_error_max: np.ndarray,
    prev_error: np.ndarray,
    reason: np.ndarray,
    prev_action: np.ndarray,
    tolerance: float,
    weights: np.ndarray,
    terminate_on_success: bool,
    terms: np.ndarray,
    reward: np.ndarray,
    success: np.ndarray,
    terminated: np.ndarray,
) -> None:
    """Reward terms per row (weights: success bonus, failure penalty, action cost), their sum, success
    and termination flags; prev_error takes the new error where it is finite."""
    success_bonus, failure_penalty, action_cost = weights[0], weights[1], weights[2]
    for b in range(pixel_error.shape[0]):
        failed = reason[b] != NONE
        ok = (not failed) and pixel_error_max[b] < tolerance
        e = pixel_error[b]
        if math.isfinite(e):
            terms[b, 0] = math.log1p(prev_error[b]) - math.log1p(e)
            prev_error[b] = e
        else:
            terms[b, 0] = 0.0
        terms[b, 1] = success_bonus if ok else 0.0
        terms[b, 2] = -failure_penalty if failed else 0.0
        a2 = 0.0
        for j in range(6):
            a2 += prev_action[b, j] * prev_action[b, j]
        terms[b, 3] = -action_cost * a2
        reward[b] = terms[b, 0] + terms[b, 1] + terms[b, 2] + terms[b, 3]
        success[b] = ok
        terminated[b] = failed or (ok and terminate_on_success)


class ServoTask:
    """B rows of the servo task (see the module docstring).

    Args:
        batch: number of rows B.
        camera: the true camera (pixel errors and the field of view).
        uv_star: (N, 2) desired pixels.
        success_tolerance_px: success when every point is closer than this to its desired pixel.
        z_min, z_max: the depth range outside which an episode fails, m.
        weights: the reward weights.
        terminate_on_success: end the episode on success (False for tracking).
    """

    def __init__(
        self,
        batch: int,
        camera: PinholeCamera,
        uv_star: np.ndarray,
        success_tolerance_px: float,
        z_min: float,
        z_max: float,
        weights: RewardWeights,
        terminate_on_success: bool,
    ) -> None:
        b = int(batch)
        self.k_true = np.array([camera.fx, camera.fy, camera.cx, camera.cy])
        self.uv_star = np.ascontiguousarray(uv_star, dtype=np.float64)
        self.tolerance = float(success_tolerance_px)
        self.weights = weights
        self.terminate_on_success = bool(terminate_on_success)
        self._limits = np.array([float(camera.width), float(camera.height), z_min, z_max])
        self._weights = np.array([weights.success_bonus, weights.failure_penalty, weights.action_cost])
        self.pixel_error = np.zeros(b)
        self.pixel_error_max = np.zeros(b)
        self.depth = np.zeros(b)
        self.reason = np.zeros(b, dtype=np.int64)
        self.prev_error = np.zeros(b)
        self.terms = np.zeros((b, len(TERMS)))
        self.reward = np.zeros(b)
        self.success = np.zeros(b, dtype=bool)
        self.terminated = np.zeros(b, dtype=bool)

    def assess(self, rows: np.ndarray, points_c: np.ndarray) -> None:
        """Errors, depth and failure reason of ``rows`` from their points in the camera frames (B, N, 3)."""
        assess(
            rows,
            points_c,
            self.k_true,
            self.uv_star,
            self._limits,
            self.pixel_error,
            self.pixel_error_max,
            self.depth,
            self.reason,
        )

    def failure_reasons(self, points_c: np.ndarray, reason: np.ndarray) -> None:
        """The failure reason (k,) of k camera-frame point sets (k, N, 3), without touching the rows."""
        k = points_c.shape[0]
        scratch = np.zeros(k)
        assess(
            np.arange(k, dtype=np.int64),
            points_c,
            self.k_true,
            self.uv_star,
            self._limits,
            scratch.copy(),
            scratch.copy(),
            scratch.copy(),
            reason,
        )

    def start_rows(self, rows: np.ndarray) -> None:
        """After ``assess`` at a reset: no reward yet, the error is the progress reference."""
        self.prev_error[rows] = self.pixel_error[rows]
        self.terms[rows] = 0.0
        self.reward[rows] = 0.0
        self.success[rows] = (self.reason[rows] == NONE) & (self.pixel_error_max[rows] < self.tolerance)
        self.terminated[rows] = False

    def score(self, prev_action: np.ndarray) -> None:
        """After ``assess`` of every row at a step: reward terms, reward, success and termination."""
        rewards(
            self.pixel_error,
            self.pixel_error_max,
            self.prev_error,
            self.reason,
            prev_action,
            self.tolerance,
            self._weights,
            self.terminate_on_success,
            self.terms,
            self.reward,
            self.success,
            self.terminated,
        )
