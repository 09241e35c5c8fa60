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
| `large_rotation_noisy` | as large_rotation |     |                        |      | NOISY | static  |
| `flip_noisy`     | +-0.03       | -0.1 .. +0.2 | +-(175 .. 180)         | +-5  | NOISY | static  |
| `border_roll_noisy` | +-0.35    | -0.1 .. +0.5 | +-(60 .. 150)          | +-10 | NOISY | static  |
| `noisy_correlated` | as nominal |              |                        |      | NOISY_CORRELATED | static |
| `near` (LOCAL_TIERS) | +-0.05   | -0.1 .. +0.2 | +-20                   | +-5  | none  | static  |

`fov_critical` and `border_roll_noisy` keep only starts whose closest point is 5-40 px from the image
border. `near` is the direct (photometric) methods' tier, outside the point benchmark's (TIERS).
NOISY_CORRELATED: NOISY with the per-point depth bias replaced by one depth scale per episode, +-20 %.
The four after `tracking` were built to separate the methods; with the IBVS laws tuned, two did
(large_rotation_noisy: the best tuned IBVS law, mpj, 88 %; flip_noisy: partitioned IBVS 82.5 %) and are
the goal check's tiers (``SEPARATING_TIERS``); border_roll_noisy (mpj 97.5 %) and noisy_correlated
(100 %) did not and stay as robustness tiers. The tuned 2 1/2 D law (``controllers.HybridVS``) solves 100 %
of every static tier, so with it none separates (see the README).

NOISY: pixel noise sigma 1 px, depth bias +-20 % per point and episode, depth noise 2 %, intrinsics
error +-5 % (fx, fy, cx, cy each, per episode), one step of action latency, 2 % feature dropout.
Tracking: a target twist drawn per episode, either constant (|v| <= 0.03 m/s, |w| <= 0.05 rad/s per
axis) or sinusoidal (amplitude up to 0.05 m/s and 0.1 rad/s, period 4-10 s), half of each; the env's
``target_speed`` scales both velocities (the periods and phases stay), 0 leaving the target static.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.geometry import se3, transform_points


@dataclass(frozen=True)
class Noise:
    """Sensor and actuation noise of an episode.

    Args:
        pixel_noise: sigma of the Gaussian pixel noise on each coordinate, px (>= 0).
        depth_bias: the depth estimate of each point is scaled by 1 + b, b ~ U(-depth_bias,
            depth_bias) drawn per point and episode (0 <= depth_bias < 1).
        depth_scale: every depth estimate of an episode is also scaled by one common 1 + c,
            c ~ U(-depth_scale, depth_scale) drawn per episode: a correlated error, as of a wrong
            target size or stereo baseline (0 <= depth_scale < 1).
        depth_noise: relative sigma of the per-step depth noise (>= 0).
        intrinsics_error: the believed fx, fy, cx, cy used to normalize the observation are the true
            ones times 1 + d, d ~ U(-e, e) drawn per parameter and episode (0 <= e < 0.5).
        action_latency: actions take effect this many steps late (int >= 0).
        feature_dropout: probability that a point is not observed at a step (0 <= p < 1); its last
            observed value is held, with visibility flag 0.
        distortion: the true lens has radial distortion x_d = x (1 + k1 r^2), k1 ~ U(-distortion,
            distortion) drawn per episode, which the observation does not undo (no law models it; the
            desired features are seen through it too; 0 <= distortion < 0.5; with the default camera,
            r^2 = 0.25 at the image's corners, where |k1| = 0.25 moves a point by 1/16 of its radius).
        occluder: a disc of this radius (a fraction of the image width) crosses the image in a straight
            line at ``OCCLUDER_SPEED`` of the image width per step, entering at a drawn step; the points
            under it are not observed for the steps it covers them, in bursts (0 <= occluder < 0.5).
        outliers: probability that a point's observed pixel, at a step, is a wrong correspondence: another
            point's pixel or clutter anywhere in the image, half each, with the visibility flag 1 (what a
            front end's mismatch looks like; 0 <= outliers < 1).
        measured_z_star: the desired depths in the observation come from the same sensor as the current
            ones (times the point's depth bias and one depth-noise draw, measured once per episode at the
            desired pose), not the exact ones.
    """

    pixel_noise: float = 0.0
    depth_bias: float = 0.0
    depth_scale: float = 0.0
    depth_noise: float = 0.0
    intrinsics_error: float = 0.0
    action_latency: int = 0
    feature_dropout: float = 0.0
    distortion: float = 0.0
    occluder: float = 0.0
    outliers: float = 0.0
    measured_z_star: bool = False

    def __post_init__(self) -> None:
        checks = {
            "pixel_noise": (0.0, math.inf),
            "depth_bias": (0.0, 1.0),
            "depth_scale": (0.0, 1.0),
            "depth_noise": (0.0, 1.0),
            "intrinsics_error": (0.0, 0.5),
            "feature_dropout": (0.0, 1.0),
            "distortion": (0.0, 0.5),
            "occluder": (0.0, 0.5),
            "outliers": (0.0, 1.0),
        }
        for name, (lo, hi) in checks.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
                raise TypeError(f"{name} must be a real number in [{lo}, {hi}), got {type(value).__name__}")
            if not (math.isfinite(value) and lo <= value < hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}), got {value!r}")
            object.__setattr__(self, name, float(value))
        lat = self.action_latency
        if isinstance(lat, bool) or not isinstance(lat, int | np.integer) or not 0 <= lat <= 1000:
            raise ValueError(f"action_latency must be an integer in [0, 1000] steps, got {lat!r}")
        object.__setattr__(self, "action_latency", int(lat))
        if not isinstance(self.measured_z_star, bool | np.bool_):
            raise TypeError(f"measured_z_star must be a bool, got {type(self.measured_z_star).__name__}")
        object.__setattr__(self, "measured_z_star", bool(self.measured_z_star))


#: How fast the occluder (``Noise.occluder``) crosses the image: this fraction of the image width per step
#: (at dt = 0.04 s, the width in 2 s).
OCCLUDER_SPEED = 0.02

#: The most steps the occluder waits, outside the image, before it starts to cross (drawn per episode).
OCCLUDER_WAIT = 100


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
    #: the target motion's scale on a tracking tier: 1 its own draws, 0 a static target (the env's
    #: ``target_speed``; the assumptions part's severity axis of the moving target)
    target_speed: float = 1.0
    border_px: tuple[float, float] | None = None  # fov_critical: the closest point's distance to the border
    #: the tier's own target (n, 3) in its frame, m (None: the env's, by default ViSP's square)
    object_points: np.ndarray | None = field(default=None, compare=False, repr=False)
    #: the plant's acceleration limits per axis (m/s^2, rad/s^2) when the env's arguments leave them None
    max_linear_accel: float | None = None
    max_angular_accel: float | None = None

    def sample_poses(
        self,
        rngs: list[np.random.Generator],
        camera: PinholeCamera,
        object_points: np.ndarray,
        T_cd_o: np.ndarray,
        margin_px: float,
    ) -> np.ndarray:
        """Draw one T_c_o (4, 4) per generator, by rejection until every point is in view (and the
        tier's border rule holds). Returns (len(rngs), 4, 4).

        Each try takes 7 uniforms from its row's generator (one call), so a row's draws do not depend
        on the other rows: B rows sampled together equal B rows sampled one by one.
        """
        k = len(rngs)
        out = np.empty((k, 4, 4))
        pending = np.arange(k)
        lo_roll, hi_roll = np.radians(self.roll_deg)
        for _ in range(10_000):
            u = np.array([rngs[i].random(7) for i in pending])
            delta = np.empty((pending.size, 6))
            delta[:, :2] = (2 * u[:, :2] - 1) * self.lateral
            delta[:, 2] = self.depth[0] + u[:, 2] * (self.depth[1] - self.depth[0])
            delta[:, 3:5] = (2 * u[:, 3:5] - 1) * math.radians(self.tilt_deg)
            delta[:, 5] = (lo_roll + u[:, 5] * (hi_roll - lo_roll)) * np.where(u[:, 6] < 0.5, -1.0, 1.0)
            # T_c_o = exp(delta) @ T_cd_o: offsets and rotations in the desired camera frame
            T = se3.exp(delta) @ T_cd_o
            P = transform_points(T, object_points)
            z = P[..., 2]
            ok = (z > 0.05).all(axis=1)
            uv = np.where(ok[:, None, None], P[..., :2] / np.where(z > 0.05, z, 1.0)[..., None], -1e9)
            uv = uv * (camera.fx, camera.fy) + (camera.cx, camera.cy)
            border = camera.border_distance(uv).min(axis=1)
            ok &= border >= margin_px
            if self.border_px is not None:
                ok &= (border >= self.border_px[0]) & (border <= self.border_px[1])
            out[pending[ok]] = T[ok]
            pending = pending[~ok]
            if pending.size == 0:
                return out
        raise RuntimeError(f"tier {self.name!r}: no initial pose with the target in view after 10000 draws")

    def motion(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Target motions of rows from their uniforms u (k, MOTION_DRAWS): (constant twist (k, 6),
        sinusoid amplitude (k, 6), angular frequency (k,) rad/s, phase (k,) rad); zero if static."""
        k = u.shape[0]
        zero6, zero = np.zeros((k, 6)), np.zeros(k)
        if not self.tracking:
            return zero6, zero6, zero, zero
        lim = self.target_speed * np.r_[np.full(3, 0.03), np.full(3, 0.05)]
        values = (2 * u[:, 1:7] - 1) * lim
        constant = u[:, 0] < 0.5
        period = 4.0 + 6.0 * u[:, 7]
        return (
            np.where(constant[:, None], values, 0.0),
            np.where(constant[:, None], 0.0, 2 * values),
            np.where(constant, 0.0, 2 * math.pi / period),
            np.where(constant, 0.0, 2 * math.pi * u[:, 8]),
        )


MOTION_DRAWS = 9


#: NOISY with the per-point depth bias replaced by one correlated depth scale of the same bound.
NOISY_CORRELATED = Noise(
    pixel_noise=1.0, depth_scale=0.2, depth_noise=0.02, intrinsics_error=0.05, action_latency=1, feature_dropout=0.02
)


TIERS: dict[str, Tier] = {
    "nominal": Tier("nominal", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0),
    "large_rotation": Tier("large_rotation", 0.03, (-0.1, 0.2), (90.0, 179.0), 5.0),
    "fov_critical": Tier("fov_critical", 0.35, (-0.1, 0.5), (0.0, 30.0), 10.0, border_px=(5.0, 40.0)),
    "noisy": Tier("noisy", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0, noise=NOISY),
    "tracking": Tier("tracking", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0, tracking=True),
    # the separating tiers: where the tuned analytic laws fail in different ways
    "large_rotation_noisy": Tier("large_rotation_noisy", 0.03, (-0.1, 0.2), (90.0, 179.0), 5.0, noise=NOISY),
    "flip_noisy": Tier("flip_noisy", 0.03, (-0.1, 0.2), (175.0, 180.0), 5.0, noise=NOISY),
    "border_roll_noisy": Tier(
        "border_roll_noisy", 0.35, (-0.1, 0.5), (60.0, 150.0), 10.0, noise=NOISY, border_px=(5.0, 40.0)
    ),
    "noisy_correlated": Tier("noisy_correlated", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0, noise=NOISY_CORRELATED),
}

#: The tiers on which the goal check asks a learned policy to beat the tuned analytic baselines: those
#: where the best tuned analytic law stays below 90 % on the tuning episodes (large_rotation_noisy: mpj
#: 88 %; flip_noisy: mean 75.5 %). border_roll_noisy (mpj 97.5 %) and noisy_correlated (every IBVS law
#: 100 %: a common depth scale only rescales the translation gain) were built to separate and do not,
#: once tuned; they stay as robustness tiers.
SEPARATING_TIERS = ("large_rotation_noisy", "flip_noisy")

#: Tiers of the direct (photometric) methods, whose basin is local: starts whose image mostly overlaps the
#: desired one. Not among TIERS (the point benchmark's tiers, which its tables and tuned baselines
#: cover); ``get_tier`` and the envs' ``tier`` argument know them.
LOCAL_TIERS: dict[str, Tier] = {"near": Tier("near", 0.05, (-0.1, 0.2), (0.0, 20.0), 5.0)}


def relief_target(relief: float, half: float = 0.1) -> np.ndarray:
    """ViSP's square (corners at +-half, m) with its corners moved out of the plane, alternately by +relief
    and -relief along z: four points that no plane holds (a target with depth relief)."""
    return np.array([[-half, -half, relief], [half, -half, -relief], [half, half, relief], [-half, half, -relief]])


def cube_target(half: float = 0.1) -> np.ndarray:
    """The eight corners (8, 3) of a cube of half-size ``half`` centred on the target's origin, m."""
    return np.array([[x, y, z] for z in (-half, half) for y in (-half, half) for x in (-half, half)], dtype=float)


#: The tiers that each break one assumption the analytic laws are built on (or the combination that breaks
#: the best of them), at one severity each; the desired depths in their observation come from the same
#: biased sensor as the current ones (``Noise.measured_z_star``), as a real system measures them. Their
#: severity curves are the robustness part's.
_MEASURED = {**NOISY.__dict__, "measured_z_star": True}
NOISY_MEASURED = Noise(**_MEASURED)
ASSUMPTION_TIERS: dict[str, Tier] = {
    # a target no plane holds: the homography laws' model fails
    "relief_noisy": Tier(
        "relief_noisy", 0.03, (-0.1, 0.2), (90.0, 179.0), 5.0, noise=NOISY_MEASURED, object_points=relief_target(0.08)
    ),
    "cube_noisy": Tier(
        "cube_noisy", 0.03, (-0.1, 0.2), (90.0, 179.0), 5.0, noise=NOISY_MEASURED, object_points=cube_target(0.1)
    ),
    # intrinsics 25 % off and a lens distortion no law models
    "miscalibrated_noisy": Tier(
        "miscalibrated_noisy", 0.03, (-0.1, 0.2), (90.0, 179.0), 5.0,
        noise=Noise(**{**_MEASURED, "intrinsics_error": 0.25, "distortion": 0.25}),
    ),
    # points hidden in bursts by a disc crossing the image
    "occluded_noisy": Tier(
        "occluded_noisy", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0, noise=Noise(**{**_MEASURED, "occluder": 0.15})
    ),
    # wrong correspondences, as a front end's mismatches
    "mismatched_noisy": Tier(
        "mismatched_noisy", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0, noise=Noise(**{**_MEASURED, "outliers": 0.05})
    ),
    # a moving target seen through the noisy sensor
    "tracking_noisy": Tier("tracking_noisy", 0.15, (-0.2, 0.6), (0.0, 60.0), 15.0, noise=NOISY_MEASURED, tracking=True),
    # three steps of latency and acceleration limits: a plant that is not first-order
    "sluggish_noisy": Tier(
        "sluggish_noisy", 0.03, (-0.1, 0.2), (90.0, 179.0), 5.0, noise=Noise(**{**_MEASURED, "action_latency": 3}),
        max_linear_accel=2.0, max_angular_accel=4.0,
    ),
    # the combination that breaks the best laws: relief and miscalibration
    "relief_miscalibrated_noisy": Tier(
        "relief_miscalibrated_noisy", 0.03, (-0.1, 0.2), (90.0, 179.0), 5.0,
        noise=Noise(**{**_MEASURED, "intrinsics_error": 0.25}), object_points=relief_target(0.08),
    ),
}  # fmt: skip


def get_tier(name: str) -> Tier:
    """The tier called ``name`` (a key of TIERS, ASSUMPTION_TIERS or LOCAL_TIERS)."""
    known = {**TIERS, **ASSUMPTION_TIERS, **LOCAL_TIERS}
    if not isinstance(name, str) or name not in known:
        raise ValueError(f"tier must be one of {sorted(known)}, got {name!r}")
    return known[name]
