"""Scenario tiers: named initial-pose distributions, noise settings and target motions.

Every tier starts the camera so that all target points are in the image, at least ``margin_px``
from its border, and servos to the desired view (by default the ViSP tutorial's, 0.75 m in front of
the square). Offsets are relative to the desired pose T_cd_o: the initial object pose in the camera
frame is T_c_o = exp(delta) @ T_cd_o with delta drawn as below (translation in m, rotations in deg).

| tier             | lateral x, y | depth change | about the optical axis | tilt | noise | target  |
|------------------|--------------|--------------|------------------------|------|-------|---------|
| `nominal`        | +-0.15       | -0.2 .. +0.6 | +-60                   | +-15 | none  | static  |
| `large_rotation` | +-0.03       | -0.1 .. +0.2 | +-(90 .. 179)          | +-5  | none  | static  |
| `fov_critical`   | +-0.35       | -0.1 .. +0.5 | +-30                   | +-10 | none  | static  |
| `noisy`          | as nominal   |              |                        |      | NOISY | static  |
| `tracking`       | as nominal   |              |                        |      | none  | moving  |

`fov_critical` keeps only starts whose closest point is 5-40 px from the image border.

NOISY: pixel noise sigma 1 px, depth bias +-20 % per point and episode, depth noise 2 %, intrinsics
error +-5 % (fx, fy, cx, cy each, per episode), one step of action latency, 2 % feature dropout.
Tracking: a target twist drawn per episode, either constant (|v| <= 0.03 m/s, |w| <= 0.05 rad/s per
axis) or sinusoidal (amplitude up to 0.05 m/s and 0.1 rad/s, period 4-10 s), half of each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.geometry import se3


@dataclass(frozen=True)
class Noise:
    """Sensor and actuation noise of an episode.

    Args:
        pixel_noise: sigma of the Gaussian pixel noise on each coordinate, px (>= 0).
        depth_bias: the depth estimate of each point is scaled by 1 + b, b ~ U(-depth_bias,
            depth_bias) drawn per point and episode (0 <= depth_bias < 1).
        depth_noise: relative sigma of the per-step depth noise (>= 0).
        intrinsics_error: the believed fx, fy, cx, cy used to normalize the observation are the true
            ones times 1 + d, d ~ U(-e, e) drawn per parameter and episode (0 <= e < 0.5).
        action_latency: actions take effect this many steps late (int >= 0).
        feature_dropout: probability that a point is not observed at a step (0 <= p < 1); its last
            observed value is held, with visibility flag 0.
    """

    pixel_noise: float = 0.0
    depth_bias: float = 0.0
    depth_noise: float = 0.0
    intrinsics_error: float = 0.0
    action_latency: int = 0
    feature_dropout: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            "pixel_noise": (0.0, math.inf),
            "depth_bias": (0.0, 1.0),
            "depth_noise": (0.0, 1.0),
            "intrinsics_error": (0.0, 0.5),
            "feature_dropout": (0.0, 1.0),
        }
        for name, (lo, hi) in checks.items():
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and lo <= value < hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}), got {value!r}")
        lat = self.action_latency
        if isinstance(lat, bool) or not isinstance(lat, int | np.integer) or lat < 0:
            raise ValueError(f"action_latency must be an integer >= 0 steps, got {lat!r}")


NOISY = Noise(
    pixel_noise=1.0, depth_bias=0.2, depth_noise=0.02, intrinsics_error=0.05, action_latency=1, feature_dropout=0.02
)


@dataclass(frozen=True)
class Tier:
    """A named initial-pose distribution with its noise and target motion (see the module table)."""

    name: str
    lateral: float
    depth: tuple[float, float]
    roll_deg: tuple[float, float]  # |rotation about the optical axis| range, sign drawn
    tilt_deg: float
    noise: Noise = field(default_factory=Noise)
    tracking: bool = False
    border_px: tuple[float, float] | None = None  # fov_critical: the closest point's distance to the border

    def sample_pose(
        self,
        rng: np.random.Generator,
        camera: PinholeCamera,
        object_points: np.ndarray,
        T_cd_o: np.ndarray,
        margin_px: float,
    ) -> np.ndarray:
        """Draw T_c_o (4, 4) by rejection until every point is in view (and the tier's border rule holds)."""
        for _ in range(10_000):
            t = np.array([rng.uniform(-self.lateral, self.lateral), rng.uniform(-self.lateral, self.lateral), 0.0])
            t[2] = rng.uniform(*self.depth)
            roll = math.radians(rng.uniform(*self.roll_deg)) * rng.choice((-1.0, 1.0))
            tilt = np.radians(rng.uniform(-self.tilt_deg, self.tilt_deg, 2))
            # rotate about the target centre as seen from the desired pose, then offset
            delta = np.r_[t, tilt, roll]
            T_c_o = se3.exp(delta) @ T_cd_o
            P_c = object_points @ T_c_o[:3, :3].T + T_c_o[:3, 3]
            if (P_c[:, 2] <= 0.05).any():
                continue
            uv = camera.to_pixels(P_c[:, :2] / P_c[:, 2:])
            if not camera.in_view(uv, margin=margin_px).all():
                continue
            if self.border_px is not None:
                border = np.min(np.c_[uv, camera.width - 1 - uv[:, 0], camera.height - 1 - uv[:, 1]])
                if not (self.border_px[0] <= border <= self.border_px[1]):
                    continue
            return T_c_o
        raise RuntimeError(f"tier {self.name!r}: no initial pose with the target in view after 10000 draws")

    def sample_motion(self, rng: np.random.Generator, dt: float) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(constant twist, sinusoid amplitude, angular frequency rad/step-time, phase) of the target."""
        zero = np.zeros(6)
        if not self.tracking:
            return zero, zero, 0.0, 0.0
        lim = np.r_[np.full(3, 0.03), np.full(3, 0.05)]
        if rng.uniform() < 0.5:
            return rng.uniform(-lim, lim), zero, 0.0, 0.0
        amp = rng.uniform(-2 * lim, 2 * lim)
        period = rng.uniform(4.0, 10.0)
        return zero, amp, 2 * math.pi / period, rng.uniform(0, 2 * math.pi)


TIERS: dict[str, Tier] = {
    "nominal": Tier("nominal", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0),
    "large_rotation": Tier("large_rotation", 0.03, (-0.1, 0.2), (90.0, 179.0), 5.0),
    "fov_critical": Tier("fov_critical", 0.35, (-0.1, 0.5), (0.0, 30.0), 10.0, border_px=(5.0, 40.0)),
    "noisy": Tier("noisy", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0, noise=NOISY),
    "tracking": Tier("tracking", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0, tracking=True),
}


def get_tier(name: str) -> Tier:
    if name not in TIERS:
        raise ValueError(f"tier must be one of {sorted(TIERS)}, got {name!r}")
    return TIERS[name]
