"""Robustness curves: success and final error of a policy against one noise level at a time.

Each axis varies one of the env's noise arguments (``PointServoVectorEnv(pixel_noise=...)``, ...) over
a few levels with every other noise at zero, on a tier's start poses (``nominal`` by default): the
curve shows where a method breaks, which one noisy tier cannot. Episode i of every level and policy is
seeded ``seed + i``, so the start poses are the same along an axis and across policies; only the noise
changes. The rotation axis needs no env argument: it is the initial rotation about the optical axis of
the tiers' own episodes, binned (``ibvs_gym.report.success_vs_rotation``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ibvs_gym._checks import as_int
from ibvs_gym.envs.scenarios import Noise, get_tier, relief_target
from ibvs_gym.evaluation import Episode, Predictor, evaluate_job, stateless


@dataclass(frozen=True)
class Axis:
    """One argument of the env and the levels it takes: a noise argument (``kwarg`` at each level), or,
    with ``build``, the env arguments a level stands for (the relief axis: the target's points). ``tier``:
    the noise-free tier whose starts the axis runs on, when not the sweep's (the moving target's axis runs
    on ``tracking``, nominal's starts with the target moving)."""

    kwarg: str
    label: str
    levels: tuple[float, ...]
    build: Callable[[float], dict[str, Any]] | None = None
    tier: str | None = None

    def env_kwargs(self, level: float) -> dict[str, Any]:
        """The env's keyword arguments at ``level``."""
        return {self.kwarg: level} if self.build is None else self.build(level)


def relief_points(relief: float) -> dict[str, Any]:
    """The relief axis's env arguments: ViSP's square with its corners alternately ``relief`` m in front
    of and behind its plane (``scenarios.relief_target``, the relief tiers' target at 0.08 m)."""
    return {"object_points": relief_target(relief)}


def acceleration_limits(seconds: float) -> dict[str, Any]:
    """The plant axis's env arguments: acceleration limits that take ``seconds`` to bring the twist from rest
    to 1 m/s and 2 rad/s (the sluggish tiers' 2 m/s^2 and 4 rad/s^2 at 0.5 s); 0: no limit."""
    if seconds == 0:
        return {}
    return {"max_linear_accel": 1.0 / seconds, "max_angular_accel": 2.0 / seconds}


#: The noise axes (the levels of the ``noisy`` tier, NOISY, lie inside each range).
AXES: dict[str, Axis] = {
    "pixel_noise": Axis("pixel_noise", "pixel noise sigma (px)", (0.0, 0.5, 1.0, 2.0, 4.0)),
    "depth_bias": Axis("depth_bias", "per-point depth error, +- fraction of Z", (0.0, 0.1, 0.2, 0.4, 0.6)),
    "depth_scale": Axis("depth_scale", "common depth error, +- fraction of Z", (0.0, 0.1, 0.2, 0.4, 0.6)),
    "action_latency": Axis("action_latency", "action latency (steps of 0.04 s)", (0, 1, 2, 3, 4)),
}

#: The severity axes of the assumptions the analytic laws make (the benchmark's assumptions part; the
#: levels of ``ASSUMPTION_TIERS`` lie inside each range).
SEVERITY_AXES: dict[str, Axis] = {
    "intrinsics_error": Axis("intrinsics_error", "intrinsics error, +- fraction", (0.0, 0.1, 0.2, 0.3, 0.4)),
    "distortion": Axis("distortion", "lens distortion, k1 within +-", (0.0, 0.1, 0.2, 0.3, 0.4)),
    "occluder": Axis("occluder", "occluder radius, fraction of the image width", (0.0, 0.05, 0.1, 0.15, 0.25)),
    "outliers": Axis("outliers", "wrong correspondences, probability per point and step", (0.0, 0.01, 0.02, 0.05, 0.1)),
    "relief": Axis(
        "relief", "depth relief of the target, corners +- m off its plane", (0.0, 0.01, 0.02, 0.04, 0.08), relief_points
    ),
    "target_speed": Axis(
        "target_speed", "target speed, fraction of the tracking tiers' motion", (0.0, 0.25, 0.5, 1.0, 2.0),
        tier="tracking",
    ),
    "acceleration": Axis(
        "accel_time", "acceleration limit, s from rest to 1 m/s and 2 rad/s", (0.0, 0.125, 0.25, 0.5, 1.0),
        acceleration_limits,
    ),
}  # fmt: skip

#: Every axis ``sweep`` knows.
ALL_AXES: dict[str, Axis] = {**AXES, **SEVERITY_AXES}


def sweep(
    policies: dict[str, Predictor],
    episodes: int,
    seed: int,
    axes: list[str] | None = None,
    tier: str = "nominal",
    max_episode_steps: int = 250,
    live_only: bool = False,
    run: Callable[..., list[Any]] | None = None,
    desc: str = "robustness part",
) -> dict[str, dict[str, list[list[Episode]]]]:
    """Evaluate every policy at every level of every axis.

    ``run``: how the per-policy batches are run, with the signature of the benchmark Runner's
    ``map(fn, jobs, desc, labels)`` (which runs them side by side); default: here, one after the other.

    Returns:
        {axis: {policy: [records of level 0, records of level 1, ...]}}, the records tagged with the
        tier name ``"<tier> <kwarg>=<level>"``. ``live_only``: as ``evaluate_batch``'s (for stateless
        predictors only).

    Raises:
        ValueError: naming the axis, the tier or ``episodes`` when unknown or out of range.
    """
    episodes = as_int(episodes, "episodes", low=1, high=100_000)
    base = get_tier(tier)
    axes = list(AXES) if axes is None else axes
    for name in axes:
        if name not in ALL_AXES:
            raise ValueError(f"axes: unknown axis {name!r}; known: {sorted(ALL_AXES)}")
    if base.noise != Noise():
        raise ValueError(f"tier: {tier!r} has noise of its own; the axes vary one noise from a noise-free tier")
    runs = [(name, level) for name in axes for level in ALL_AXES[name].levels]
    on = {name: ALL_AXES[name].tier or tier for name in axes}  # each axis's tier: its own, else the sweep's
    for name in axes:  # an axis's own tier, noise-free as the sweep's
        own = ALL_AXES[name].tier
        if own is not None and get_tier(own).noise != Noise():
            raise ValueError(f"axes: {name!r} runs on tier {own!r}, which has noise of its own")
    env_runs: list[tuple[str, dict[str, Any] | None]] = [(on[n], ALL_AXES[n].env_kwargs(lv)) for n, lv in runs]
    out: dict[str, dict[str, list[list[Episode]]]] = {name: {p: [] for p in policies} for name in axes}
    jobs = [
        (policy, label, env_runs, episodes, seed, live_only and stateless(policy), None, max_episode_steps)
        for label, policy in policies.items()
    ]  # every level of every axis in one batch (evaluate_batch) per policy
    if run is None:
        batches = [evaluate_job(*job) for job in jobs]
    else:
        batches = run(evaluate_job, jobs, desc, list(policies))
    for label, batch in zip(policies, batches, strict=True):
        for (name, level), recs in zip(runs, batch, strict=True):
            for r in recs:
                r.tier = f"{on[name]} {ALL_AXES[name].kwarg}={level:g}"
            out[name][label].append(recs)
    return out


def steps_to_success(levels: list[list[Episode]]) -> np.ndarray:
    """The median steps to success over each level's successful episodes (NaN where none succeeded)."""
    return np.array([float(np.median([r.steps for r in recs if r.success])) if any(r.success for r in recs)
                     else np.nan for recs in levels])  # fmt: skip


def curve(levels: list[list[Episode]]) -> tuple[np.ndarray, np.ndarray]:
    """(success rate, median final pixel error over episodes that ended in front of the camera) per level."""
    success = np.array([np.mean([r.success for r in recs]) for recs in levels])
    error = []
    for recs in levels:
        finite = [r.final_pixel_error for r in recs if np.isfinite(r.final_pixel_error)]
        error.append(float(np.median(finite)) if finite else np.nan)
    return success, np.array(error)
