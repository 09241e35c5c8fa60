"""The sensor of the point-servo envs: what the agent (and every baseline) is shown of the true state.

``PointSensor`` turns the target points in the camera frame (from the plant) into the observation:

1. projection with the *true* intrinsics to pixels (u, v) (or, for the arm envs' rendered features,
   the pixels a detector found in the rendered image; a point it did not find is not observed);
2. dropout: with probability ``feature_dropout`` a point is not observed at a step (never at step 0);
   its last observed value is held and its visibility flag is 0;
3. pixel noise: u, v += sigma N(0, 1) each;
4. depth: Z (1 + b_k) (1 + sigma_z N(0, 1)), with b_k ~ U(-depth_bias, depth_bias) drawn per point and
   episode; with a correlated depth scale, (1 + b_k) becomes (1 + b_k)(1 + c), c ~ U(-depth_scale,
   depth_scale) drawn once per episode;
5. normalization with the *believed* intrinsics fx, fy, cx, cy, each the true one times 1 + d,
   d ~ U(-intrinsics_error, intrinsics_error) per parameter and episode (the desired features too);
6. the values are clipped into the observation space and written through the ``ObservationLayout``.

A point behind the camera (Z <= 0) is not observed (it holds its last value). The action latency is
the plant's (its actuator delays the action), not the sensor's.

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

import numpy as np

from ibvs_gym._numba import njit
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.envs.layout import ObservationLayout, write_observation
from ibvs_gym.envs.scenarios import Noise

DRAWS_PER_POINT = 4  # pixel noise u, v; depth noise; dropout


@njit
def _splitmix64(seed: np.uint64, index: np.uint64) -> np.uint64:
    """Output number ``index`` (0-based) of the SplitMix64 stream started at ``seed``."""
    z = seed + (index + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit
def uniform(seed: np.uint64, index: np.uint64) -> float:
    """A uniform double in (0, 1) from the top 53 bits."""
    return (float(_splitmix64(seed, index) >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@njit
def normal(seed: np.uint64, index: np.uint64) -> float:
    """A standard normal by Box-Muller from draws 2 index and 2 index + 1."""
    u1 = uniform(seed, np.uint64(2) * index)
    u2 = uniform(seed, np.uint64(2) * index + np.uint64(1))
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit
def hash_normals(seed: np.uint64, start: int, count: int) -> np.ndarray:
    """``count`` standard normals of the stream from position ``start`` (for tests of the generator)."""
    out = np.empty(count)
    for i in range(count):
        out[i] = normal(seed, np.uint64(start + i))
    return out


@njit
def sense(
    rows: np.ndarray,
    p_c: np.ndarray,
    k_true: np.ndarray,
    k_believed: np.ndarray,
    seed: np.ndarray,
    step: np.ndarray,
    depth_bias: np.ndarray,
    noise: np.ndarray,
    bounds: np.ndarray,
    held_xy: np.ndarray,
    held_z: np.ndarray,
    visible: np.ndarray,
    measured: np.ndarray,
    found: np.ndarray,
    use_measured: bool,
) -> None:
    """Steps 1-5 of the module docstring for the rows listed in ``rows``; with ``use_measured``, step 1's
    pixels are ``measured`` (B, N, 2) where ``found`` (B, N) and the point is not observed elsewhere (a
    detector's output: the rendered features of the arm envs).

    p_c: (B, N, 3) points in the camera frames; k_true (4,) and k_believed (B, 4): fx, fy, cx, cy;
    seed, step: (B,) noise stream seeds and step counts; depth_bias (B, N); noise: (pixel sigma px,
    relative depth sigma, dropout probability); bounds: (|x|, |y| bound, depth bound). Writes the held
    features (B, N, 2), depths (B, N) and visibility flags (B, N).
    """
    n = p_c.shape[1]
    fx, fy, cx, cy = k_true[0], k_true[1], k_true[2], k_true[3]
    pixel_noise, depth_noise, dropout = noise[0], noise[1], noise[2]
    xy_bound, z_bound = bounds[0], bounds[1]
    for r in range(rows.shape[0]):
        b = rows[r]
        fxb, fyb, cxb, cyb = k_believed[b, 0], k_believed[b, 1], k_believed[b, 2], k_believed[b, 3]
        s = seed[b]
        base = np.uint64(step[b]) * np.uint64(n * DRAWS_PER_POINT)
        for k in range(n):
            X, Y, Z = p_c[b, k, 0], p_c[b, k, 1], p_c[b, k, 2]
            if Z <= 0.0:
                continue
            if use_measured:
                if not found[b, k]:
                    visible[b, k] = 0.0
                    continue
                u, v = measured[b, k, 0], measured[b, k, 1]
            else:
                u = fx * X / Z + cx
                v = fy * Y / Z + cy
            idx = base + np.uint64(k * DRAWS_PER_POINT)
            if dropout > 0.0 and step[b] > 0 and uniform(s, np.uint64(2) * idx + np.uint64(7)) < dropout:
                visible[b, k] = 0.0
                continue
            if pixel_noise > 0.0:
                u += pixel_noise * normal(s, idx)
                v += pixel_noise * normal(s, idx + np.uint64(1))
            z_est = Z * (1.0 + depth_bias[b, k])
            if depth_noise > 0.0:
                z_est *= 1.0 + depth_noise * normal(s, idx + np.uint64(2))
            held_xy[b, k, 0] = min(xy_bound, max(-xy_bound, (u - cxb) / fxb))
            held_xy[b, k, 1] = min(xy_bound, max(-xy_bound, (v - cyb) / fyb))
            held_z[b, k] = min(z_bound, max(0.0, z_est))
            visible[b, k] = 1.0


class PointSensor:
    """B rows of the point sensor (see the module docstring) and their per-episode draws.

    Args:
        batch: number of rows B.
        camera: the true camera.
        noise: the sensor noise (pixel, depth, intrinsics, dropout; the latency is the plant's).
        layout: the observation layout it writes.
        xy_bound: clip of the normalized features; z_max: depths are clipped to [0, 2 z_max].
        uv_star: (N, 2) desired pixels; z_star: (N,) desired depths, m.
    """

    def __init__(
        self,
        batch: int,
        camera: PinholeCamera,
        noise: Noise,
        layout: ObservationLayout,
        xy_bound: float,
        z_max: float,
        uv_star: np.ndarray,
        z_star: np.ndarray,
    ) -> None:
        b, n = int(batch), layout.n
        self.layout = layout
        self.noise = noise
        self.k_true = np.array([camera.fx, camera.fy, camera.cx, camera.cy])
        self.uv_star = np.ascontiguousarray(uv_star, dtype=np.float64)
        self.z_star = np.ascontiguousarray(z_star, dtype=np.float64)
        self._noise = np.array([noise.pixel_noise, noise.depth_noise, noise.feature_dropout])
        self._bounds = np.array([xy_bound, 2.0 * z_max])
        self._offsets = layout.offsets
        self.k_believed = np.tile(self.k_true, (b, 1))
        self.depth_bias = np.zeros((b, n))
        self.seed = np.zeros(b, dtype=np.uint64)
        self.xy_star_obs = np.tile((self.uv_star - self.k_true[2:]) / self.k_true[:2], (b, 1, 1))
        self.held_xy = np.zeros((b, n, 2))
        self.held_z = np.zeros((b, n))
        self.visible = np.ones((b, n))
        self._no_uv, self._no_found = np.zeros((1, n, 2)), np.zeros((1, n), dtype=np.bool_)

    @property
    def draws(self) -> int:
        """Uniforms a reset takes per row: 4 intrinsics factors, one depth bias per point, then the
        correlated depth scale only when it is used (so the other tiers' episodes are unchanged)."""
        return 4 + self.layout.n + (1 if self.noise.depth_scale > 0 else 0)

    def reset_rows(self, rows: np.ndarray, u: np.ndarray, seeds: np.ndarray) -> None:
        """Draw the rows' episode constants from uniforms u (k, draws) and their noise-stream seeds."""
        e = self.noise.intrinsics_error
        self.k_believed[rows] = self.k_true * (1.0 + e * (2 * u[:, :4] - 1))
        n = self.layout.n
        self.depth_bias[rows] = self.noise.depth_bias * (2 * u[:, 4 : 4 + n] - 1)
        if self.noise.depth_scale > 0:
            common = self.noise.depth_scale * (2 * u[:, 4 + n] - 1)
            self.depth_bias[rows] = (1.0 + self.depth_bias[rows]) * (1.0 + common[:, None]) - 1.0
        self.seed[rows] = seeds
        kb = self.k_believed[rows]
        self.xy_star_obs[rows] = (self.uv_star[None] - kb[:, None, 2:]) / kb[:, None, :2]
        self.visible[rows] = 1.0

    def observe(
        self,
        rows: np.ndarray,
        points_c: np.ndarray,
        step: np.ndarray,
        prev_action: np.ndarray,
        obs: np.ndarray,
        measured: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Sense the rows' points (B, N, 3) at their step counts and write their observations (B, dim);
        ``measured``: detected pixels (B, N, 2) and found flags (B, N) replacing the projection."""
        uv, found = (self._no_uv, self._no_found) if measured is None else measured
        sense(
            rows,
            points_c,
            self.k_true,
            self.k_believed,
            self.seed,
            step,
            self.depth_bias,
            self._noise,
            self._bounds,
            self.held_xy,
            self.held_z,
            self.visible,
            uv,
            found,
            measured is not None,
        )
        write_observation(
            rows,
            self._offsets,
            self.held_xy,
            self.xy_star_obs,
            self.held_z,
            self.z_star,
            self.visible,
            prev_action,
            obs,
        )
