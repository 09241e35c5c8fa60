"""Compiled step and observation kernels of the servo environments (private).

One call advances or observes every row of a batch, so the vector env has no per-env Python loop on
its step path and the single env is the same code with B = 1 (the two cannot drift apart).

Per-step noise comes from a counter-based generator: SplitMix64 (Steele, Lea & Flood, "Fast
splittable pseudorandom number generators", OOPSLA 2014) evaluated at position (step, point, draw)
of a stream whose seed is drawn once per episode from the env's ``np_random``. Why not numpy: a
vector env whose rows each own a ``np.random.Generator`` must loop over the rows in Python on every
step (about 1 us a row, 1 ms for 1024 envs, which alone would halve the throughput target), and a
single shared generator would make a vector env's rollouts differ from N single envs'. A counter-
based stream is indexable, so each row's noise depends only on its own seed and step count.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ibvs_gym.geometry.kernels import relative_pose, right_multiply, se3_exp_into

_OPTS = {"cache": True, "nogil": True, "error_model": "numpy"}

# Failure reasons (0 = none), in order of precedence.
NONE, BEHIND_CAMERA, TOO_CLOSE, TOO_FAR, OUT_OF_VIEW = 0, 1, 2, 3, 4
REASONS = ("", "behind_camera", "too_close", "too_far", "out_of_view")
# Reward terms, columns of the `terms` output.
TERMS = ("progress", "success", "failure", "action")
DRAWS_PER_POINT = 4  # pixel noise u, v; depth noise; dropout


@nb.njit(**_OPTS)
def _splitmix64(seed: np.uint64, index: np.uint64) -> np.uint64:
    """Output number ``index`` (0-based) of the SplitMix64 stream started at ``seed``."""
    z = seed + (index + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@nb.njit(**_OPTS)
def _uniform(seed: np.uint64, index: np.uint64) -> float:
    """A uniform double in (0, 1) from the top 53 bits."""
    return (float(_splitmix64(seed, index) >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@nb.njit(**_OPTS)
def _normal(seed: np.uint64, index: np.uint64) -> float:
    """A standard normal by Box-Muller from draws 2 index and 2 index + 1."""
    u1 = _uniform(seed, np.uint64(2) * index)
    u2 = _uniform(seed, np.uint64(2) * index + np.uint64(1))
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@nb.njit(**_OPTS)
def hash_normals(seed: np.uint64, start: int, count: int) -> np.ndarray:
    """``count`` standard normals of the stream (for tests of the generator)."""
    out = np.empty(count)
    for i in range(count):
        out[i] = _normal(seed, np.uint64(start + i))
    return out


@nb.njit(**_OPTS)
def observe(
    rows: np.ndarray,
    t_w_c: np.ndarray,
    t_w_o: np.ndarray,
    p_o: np.ndarray,
    k_true: np.ndarray,
    k_believed: np.ndarray,
    uv_star: np.ndarray,
    xy_star_obs: np.ndarray,
    z_star: np.ndarray,
    seed: np.ndarray,
    step: np.ndarray,
    depth_bias: np.ndarray,
    pixel_noise: float,
    depth_noise: float,
    dropout: float,
    held_xy: np.ndarray,
    held_z: np.ndarray,
    visible: np.ndarray,
    prev_action: np.ndarray,
    width: float,
    height: float,
    z_min: float,
    z_max: float,
    xy_bound: float,
    obs: np.ndarray,
    pixel_error: np.ndarray,
    pixel_error_max: np.ndarray,
    depth: np.ndarray,
    reason: np.ndarray,
) -> None:
    """Observe the rows listed in ``rows``: noise, believed intrinsics, dropout, then the flat obs.

    Observation row layout (float32): held x, y of each point (2N), desired x*, y* (2N), depth
    estimates (N), desired depths (N), visibility flags (N), previous action (6). A dropped point keeps
    its last observed value with flag 0; at step 0 nothing is dropped. Values are clipped to the
    observation space's bounds. True quantities go to pixel_error (mean over points of the pixel
    distance to the desired position), pixel_error_max, depth (largest true depth) and reason.
    """
    n = p_o.shape[0]
    fx, fy, cx, cy = k_true[0], k_true[1], k_true[2], k_true[3]
    rco = np.empty((3, 3))
    tco = np.empty(3)
    for r in range(rows.shape[0]):
        b = rows[r]
        relative_pose(t_w_c[b], t_w_o[b], rco, tco)
        why = NONE
        err_sum = 0.0
        err_max = 0.0
        zmax_seen = 0.0
        fxb, fyb, cxb, cyb = k_believed[b, 0], k_believed[b, 1], k_believed[b, 2], k_believed[b, 3]
        s = seed[b]
        base = np.uint64(step[b]) * np.uint64(n * DRAWS_PER_POINT)
        for k in range(n):
            px, py, pz = p_o[k, 0], p_o[k, 1], p_o[k, 2]
            X = rco[0, 0] * px + rco[0, 1] * py + rco[0, 2] * pz + tco[0]
            Y = rco[1, 0] * px + rco[1, 1] * py + rco[1, 2] * pz + tco[1]
            Z = rco[2, 0] * px + rco[2, 1] * py + rco[2, 2] * pz + tco[2]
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
            idx = base + np.uint64(k * DRAWS_PER_POINT)
            if dropout > 0.0 and step[b] > 0 and _uniform(s, np.uint64(2) * idx + np.uint64(7)) < dropout:
                visible[b, k] = 0.0
                continue
            if pixel_noise > 0.0:
                u += pixel_noise * _normal(s, idx)
                v += pixel_noise * _normal(s, idx + np.uint64(1))
            z_est = Z * (1.0 + depth_bias[b, k])
            if depth_noise > 0.0:
                z_est *= 1.0 + depth_noise * _normal(s, idx + np.uint64(2))
            held_xy[b, k, 0] = min(xy_bound, max(-xy_bound, (u - cxb) / fxb))
            held_xy[b, k, 1] = min(xy_bound, max(-xy_bound, (v - cyb) / fyb))
            held_z[b, k] = min(2.0 * z_max, max(0.0, z_est))
            visible[b, k] = 1.0
        reason[b] = why
        depth[b] = zmax_seen
        if why == BEHIND_CAMERA:
            pixel_error[b] = math.inf
            pixel_error_max[b] = math.inf
        else:
            pixel_error[b] = err_sum / n
            pixel_error_max[b] = err_max
        o = obs[b]
        for k in range(n):
            o[2 * k] = held_xy[b, k, 0]
            o[2 * k + 1] = held_xy[b, k, 1]
            o[2 * n + 2 * k] = xy_star_obs[b, k, 0]
            o[2 * n + 2 * k + 1] = xy_star_obs[b, k, 1]
            o[4 * n + k] = held_z[b, k]
            o[5 * n + k] = z_star[k]
            o[6 * n + k] = visible[b, k]
        for j in range(6):
            o[7 * n + j] = prev_action[b, j]


@nb.njit(**_OPTS)
def advance(
    action: np.ndarray,
    queue: np.ndarray,
    limits: np.ndarray,
    dt: float,
    t_w_c: np.ndarray,
    t_w_o: np.ndarray,
    twist_const: np.ndarray,
    twist_amp: np.ndarray,
    twist_omega: np.ndarray,
    twist_phase: np.ndarray,
    step: np.ndarray,
    prev_action: np.ndarray,
    applied: np.ndarray,
) -> bool:
    """Move every row one dt: clip the action to [-1, 1], delay it through the latency queue, scale it
    to the twist limits, integrate the camera in its frame and the target along its own twist.

    Returns False (and changes nothing) if an action is not finite.
    """
    nb_ = action.shape[0]
    for b in range(nb_):
        for j in range(6):
            if not math.isfinite(action[b, j]):
                return False
    lat = queue.shape[1]
    xi = np.empty(6)
    step_t = np.empty((4, 4))
    tmp = np.empty((4, 4))
    for b in range(nb_):
        for j in range(6):
            a = min(1.0, max(-1.0, action[b, j]))
            prev_action[b, j] = a
            if lat > 0:
                applied[b, j] = queue[b, 0, j]
                for q in range(lat - 1):
                    queue[b, q, j] = queue[b, q + 1, j]
                queue[b, lat - 1, j] = a
            else:
                applied[b, j] = a
            xi[j] = applied[b, j] * limits[j] * dt
        se3_exp_into(xi, step_t)
        right_multiply(t_w_c[b], step_t, tmp)
        moving = twist_omega[b] != 0.0
        for j in range(6):
            moving = moving or twist_const[b, j] != 0.0 or twist_amp[b, j] != 0.0
        if moving:
            phase = twist_omega[b] * step[b] * dt + twist_phase[b]
            for j in range(6):
                xi[j] = (twist_const[b, j] + twist_amp[b, j] * math.sin(phase)) * dt
            se3_exp_into(xi, step_t)
            right_multiply(t_w_o[b], step_t, tmp)
        step[b] += 1
    return True


@nb.njit(**_OPTS)
def rewards(
    pixel_error: np.ndarray,
    pixel_error_max: np.ndarray,
    prev_error: np.ndarray,
    reason: np.ndarray,
    prev_action: np.ndarray,
    tolerance: float,
    success_bonus: float,
    failure_penalty: float,
    action_cost: float,
    terminate_on_success: bool,
    terms: np.ndarray,
    reward: np.ndarray,
    success: np.ndarray,
    terminated: np.ndarray,
) -> None:
    """Reward terms per row: progress = log(1 + e_prev) - log(1 + e) (e: mean pixel error), the success
    bonus, the failure penalty and -action_cost ||a||^2; their sum; success and termination flags."""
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
