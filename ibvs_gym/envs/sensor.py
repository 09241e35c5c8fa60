"""The sensor of the point-servo envs: what the agent (and every baseline) is shown of the true state.

``PointSensor`` turns the target points in the camera frame (from the plant) into the observation:

1. projection with the *true* intrinsics to pixels (u, v), through the true lens's radial distortion
   (``distortion``: x (1 + k1 r^2), k1 drawn per episode) (or, for the arm envs' rendered features,
   the pixels a detector found in the rendered image; a point it did not find is not observed);
2. occlusion: a point under the occluder's disc (``occluder``, on a straight path across the image, out
   of it at step 0) is not observed; dropout: with probability ``feature_dropout`` a point is not
   observed at a step (never at step 0); either way its last observed value is held and its visibility
   flag is 0;
3. wrong correspondences: with probability ``outliers`` a point's pixel at a step is replaced by another
   point's (its projection, as in 1) or by clutter drawn uniformly in the image, half each, the
   visibility flag left at 1; then pixel noise: u, v += sigma N(0, 1) each;
4. depth: Z (1 + b_k) (1 + sigma_z N(0, 1)), with b_k ~ U(-depth_bias, depth_bias) drawn per point and
   episode; with a correlated depth scale, (1 + b_k) becomes (1 + b_k)(1 + c), c ~ U(-depth_scale,
   depth_scale) drawn once per episode;
5. normalization with the *believed* intrinsics fx, fy, cx, cy, each the true one times 1 + d,
   d ~ U(-intrinsics_error, intrinsics_error) per parameter and episode. The desired features are taught by
   showing: the desired pixels as the same lens sees them (distorted by the episode's k1), normalized with
   the same believed intrinsics. The desired depths are exact, or with ``measured_z_star`` measured by the
   same depth sensor, Z* (1 + b_k) (1 + sigma_z N(0, 1)), one draw per point and episode;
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
from ibvs_gym.envs.scenarios import OCCLUDER_SPEED, OCCLUDER_WAIT, Noise

DRAWS_PER_POINT = 4  # pixel noise u, v; depth noise; dropout

#: The streams of the later noise sources are the episode's seed xor these keys, so that adding them left
#: the earlier sources' draws (and every episode of the tiers without them) as they were.
OUTLIER_KEY = np.uint64(0xD1B54A32D192ED03)  # 4 uniforms per point and step: is one, kind, position
Z_STAR_KEY = np.uint64(0x8CB92BA72F3D8DD7)  # one normal per point and episode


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
    lens: np.ndarray,
    occluder: np.ndarray,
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
    seed, step: (B,) noise stream seeds and step counts; depth_bias (B, N); lens (B,): k1; occluder
    (B, 4): the disc's centre at step 0 and its motion per step, px; noise: (pixel sigma px, relative
    depth sigma, dropout probability, outlier probability, occluder radius px, image width, height px);
    bounds: (|x|, |y| bound, depth bound). Writes the held features (B, N, 2), depths (B, N) and
    visibility flags (B, N).
    """
    n = p_c.shape[1]
    fx, fy, cx, cy = k_true[0], k_true[1], k_true[2], k_true[3]
    pixel_noise, depth_noise, dropout, outliers = noise[0], noise[1], noise[2], noise[3]
    radius, width, height = noise[4], noise[5], noise[6]
    xy_bound, z_bound = bounds[0], bounds[1]
    uv = np.empty((n, 2))  # step 1's pixels of a row, so that a wrong correspondence can take another's
    seen = np.empty(n, dtype=np.bool_)
    for r in range(rows.shape[0]):
        b = rows[r]
        fxb, fyb, cxb, cyb = k_believed[b, 0], k_believed[b, 1], k_believed[b, 2], k_believed[b, 3]
        s = seed[b]
        base = np.uint64(step[b]) * np.uint64(n * DRAWS_PER_POINT)
        k1 = lens[b]
        for k in range(n):
            X, Y, Z = p_c[b, k, 0], p_c[b, k, 1], p_c[b, k, 2]
            seen[k] = Z > 0.0 and (not use_measured or found[b, k])
            if not seen[k]:
                continue
            if use_measured:
                uv[k, 0], uv[k, 1] = measured[b, k, 0], measured[b, k, 1]
            elif k1 == 0.0:  # written apart so that the tiers without distortion round as they always did
                uv[k, 0] = fx * X / Z + cx
                uv[k, 1] = fy * Y / Z + cy
            else:
                x, y = X / Z, Y / Z
                f = 1.0 + k1 * (x * x + y * y)
                uv[k, 0] = fx * (x * f) + cx
                uv[k, 1] = fy * (y * f) + cy
        # the occluder's centre at this step
        ox = occluder[b, 0] + step[b] * occluder[b, 2]
        oy = occluder[b, 1] + step[b] * occluder[b, 3]
        for k in range(n):
            Z = p_c[b, k, 2]
            if Z <= 0.0:
                continue
            if not seen[k]:  # not found by the detector
                visible[b, k] = 0.0
                continue
            u, v = uv[k, 0], uv[k, 1]
            if radius > 0.0 and (u - ox) ** 2 + (v - oy) ** 2 < radius * radius:
                visible[b, k] = 0.0
                continue
            idx = base + np.uint64(k * DRAWS_PER_POINT)
            if dropout > 0.0 and step[b] > 0 and uniform(s, np.uint64(2) * idx + np.uint64(7)) < dropout:
                visible[b, k] = 0.0
                continue
            if outliers > 0.0 and uniform(s ^ OUTLIER_KEY, idx) < outliers:
                a = uniform(s ^ OUTLIER_KEY, idx + np.uint64(2))
                other = min(int(a * (n - 1)), n - 2)
                other += other >= k  # one of the other points, uniformly
                if uniform(s ^ OUTLIER_KEY, idx + np.uint64(1)) < 0.5 and seen[other]:
                    u, v = uv[other, 0], uv[other, 1]
                else:  # clutter
                    u = a * width
                    v = uniform(s ^ OUTLIER_KEY, idx + np.uint64(3)) * height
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


@njit
def measured_depths(
    rows: np.ndarray, seed: np.ndarray, z_star: np.ndarray, depth_bias: np.ndarray, sigma: float, out: np.ndarray
) -> None:
    """out[b] (N,) = Z* (1 + b_k) (1 + sigma N(0, 1)) of the rows listed: the desired depths measured by
    the episode's depth sensor (``Noise.measured_z_star``), from the stream keyed Z_STAR_KEY."""
    for r in range(rows.shape[0]):
        b = rows[r]
        for k in range(z_star.shape[0]):
            noise = sigma * normal(seed[b] ^ Z_STAR_KEY, np.uint64(k)) if sigma > 0.0 else 0.0
            out[b, k] = z_star[k] * (1.0 + depth_bias[b, k]) * (1.0 + noise)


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
        self._noise = np.array(
            [
                noise.pixel_noise,
                noise.depth_noise,
                noise.feature_dropout,
                noise.outliers,
                noise.occluder * camera.width,
                camera.width,
                camera.height,
            ]
        )
        self._image = (float(camera.width), float(camera.height))
        self._bounds = np.array([xy_bound, 2.0 * z_max])
        self._offsets = layout.offsets
        self.k_believed = np.tile(self.k_true, (b, 1))
        self.depth_bias = np.zeros((b, n))
        self.seed = np.zeros(b, dtype=np.uint64)
        self.xy_star_obs = np.tile((self.uv_star - self.k_true[2:]) / self.k_true[:2], (b, 1, 1))
        self.z_star_obs = np.tile(self.z_star, (b, 1))
        self.lens = np.zeros(b)
        # the occluder's centre at step 0 and its motion per step, px (far outside the image: none)
        self.occluder = np.zeros((b, 4))
        self.held_xy = np.zeros((b, n, 2))
        self.held_z = np.zeros((b, n))
        self.visible = np.ones((b, n))
        self._no_uv, self._no_found = np.zeros((1, n, 2)), np.zeros((1, n), dtype=np.bool_)

    @property
    def draws(self) -> int:
        """Uniforms a reset takes per row: 4 intrinsics factors, one depth bias per point, then the
        correlated depth scale, the lens's k1 and the occluder's path (3) each only when it is used (so the
        other tiers' episodes are unchanged)."""
        z = self.noise
        return 4 + self.layout.n + (z.depth_scale > 0) + (z.distortion > 0) + 3 * (z.occluder > 0)

    def reset_rows(self, rows: np.ndarray, u: np.ndarray, seeds: np.ndarray) -> None:
        """Draw the rows' episode constants from uniforms u (k, draws) and their noise-stream seeds."""
        e = self.noise.intrinsics_error
        self.k_believed[rows] = self.k_true * (1.0 + e * (2 * u[:, :4] - 1))
        n = self.layout.n
        self.depth_bias[rows] = self.noise.depth_bias * (2 * u[:, 4 : 4 + n] - 1)
        if self.noise.depth_scale > 0:
            common = self.noise.depth_scale * (2 * u[:, 4 + n] - 1)
            self.depth_bias[rows] = (1.0 + self.depth_bias[rows]) * (1.0 + common[:, None]) - 1.0
        at = 4 + n + (self.noise.depth_scale > 0)
        if self.noise.distortion > 0:
            self.lens[rows] = self.noise.distortion * (2 * u[:, at] - 1)
            at += 1
        if self.noise.occluder > 0:
            self.occluder[rows] = self._occluder_paths(u[:, at : at + 3])
        self.seed[rows] = seeds
        kb = self.k_believed[rows]
        uv_star = self.uv_star[None]
        if self.noise.distortion > 0:  # taught through the same lens
            x = (uv_star - self.k_true[2:]) / self.k_true[:2]
            f = 1.0 + self.lens[rows, None, None] * (x**2).sum(axis=-1, keepdims=True)
            uv_star = self.k_true[:2] * (x * f) + self.k_true[2:]
        self.xy_star_obs[rows] = (uv_star - kb[:, None, 2:]) / kb[:, None, :2]
        if self.noise.measured_z_star:
            measured_depths(rows, self.seed, self.z_star, self.depth_bias, self.noise.depth_noise, self.z_star_obs)
        self.visible[rows] = 1.0

    def occluder_discs(self, step: np.ndarray) -> np.ndarray:
        """(B, 3) each row's occluder disc at its ``step`` (B,): centre (u, v) and radius, px (radius 0: none),
        the disc that hides the points (``observe``)."""
        out = np.zeros((self.occluder.shape[0], 3))
        out[:, :2] = self.occluder[:, :2] + np.asarray(step)[:, None] * self.occluder[:, 2:4]
        out[:, 2] = self._noise[4]
        return out

    def _occluder_paths(self, u: np.ndarray) -> np.ndarray:
        """(k, 4) occluder paths from uniforms (k, 3): a direction theta ~ U(0, 2 pi), an offset of the line
        from the image's centre ~ U(-1/4, 1/4) of its height, and a wait ~ U(0, OCCLUDER_WAIT) steps before
        the disc's edge reaches the circle around the image (at step 0 it covers no pixel of it)."""
        w, h = self._image
        radius, speed = self.noise.occluder * w, OCCLUDER_SPEED * w
        theta = 2 * np.pi * u[:, 0]
        d = np.c_[np.cos(theta), np.sin(theta)]
        normal_ = np.c_[-d[:, 1], d[:, 0]]
        offset = (u[:, 1] - 0.5) * 0.5 * h
        lead = 0.5 * math.hypot(w, h) + radius + u[:, 2] * OCCLUDER_WAIT * speed
        start = np.array([0.5 * w, 0.5 * h]) + offset[:, None] * normal_ - lead[:, None] * d
        return np.c_[start, speed * d]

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
            self.lens,
            self.occluder,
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
            self.z_star_obs,
            self.visible,
            prev_action,
            obs,
        )
