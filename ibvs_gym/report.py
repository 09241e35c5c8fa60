"""The benchmark's plots (matplotlib, Agg)."""

from __future__ import annotations

import functools
import math
import re
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ibvs_gym._io import write_atomic
from ibvs_gym.evaluation import Episode, Trajectory

#: pyplot is one state per process: the benchmark's parts, which may run side by side in threads
#: (``benchmark.cli``), draw one figure at a time.
PLOT_LOCK = threading.RLock()

#: The colour of each policy in every plot of a process: the first plot to draw a policy gives it the next
#: colour of PALETTE, which it keeps (``colour``); the benchmark names every policy first
#: (``colour_order``), so that a run's plots agree with each other and with another run's.
_COLOURS: dict[str, int] = {}
#: matplotlib's tab20, Dark2, Set1 and Set2: 45 colours, for the registry's laws and the learned algorithms
PALETTE = ("tab20", "Dark2", "Set1", "Set2")
_TUNED = re.compile(r" \(tuned( on [^)]*)?\)$")


def _colour_key(name: str) -> str:
    """A policy's name without its tuning note: "IBVS mean (tuned on noisy)" is "IBVS mean" in every plot."""
    return _TUNED.sub("", name)


def colour_order(names: Sequence[str]) -> None:
    """Give ``names`` their colours now, in this order (those already given keep theirs)."""
    with PLOT_LOCK:
        for name in names:
            _COLOURS.setdefault(_colour_key(name), len(_COLOURS))


def colour(name: str) -> Any:
    """The RGBA colour of policy ``name`` in every plot of this process (see ``_COLOURS``)."""
    import matplotlib

    with PLOT_LOCK:
        k = _COLOURS.setdefault(_colour_key(name), len(_COLOURS))
    colours = [c for cmap in PALETTE for c in matplotlib.colormaps[cmap].colors]
    return colours[k % len(colours)]


F = TypeVar("F", bound=Callable[..., Any])


def _one_at_a_time(fn: F) -> F:
    @functools.wraps(fn)
    def locked(*args: Any, **kwargs: Any) -> Any:
        with PLOT_LOCK:
            return fn(*args, **kwargs)

    return locked  # type: ignore[return-value]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    """Save atomically (a failed write leaves no partial image) and close the figure."""
    fig.tight_layout()
    try:
        write_atomic(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format=Path(path).suffix.lstrip(".")))
    finally:
        _plt().close(fig)


@_one_at_a_time
def success_vs_rotation(records: list[Episode], policies: list[str], path: Path, bin_deg: float = 15.0) -> None:
    """Success rate and median final pixel error against the initial rotation about the optical axis
    (bins of ``bin_deg``), one line per policy: the rotation axis of the robustness curves."""
    plt = _plt()
    edges = np.arange(0.0, 180.0 + bin_deg, bin_deg)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for name in policies:
        rs = [r for r in records if r.policy == name]
        if not rs:
            continue
        rot = np.array([r.initial_rotation_deg for r in rs])
        ok = np.array([r.success for r in rs])
        err = np.array([r.final_pixel_error for r in rs])
        idx = np.clip(np.digitize(rot, edges) - 1, 0, len(edges) - 2)
        rate = [ok[idx == k].mean() if (idx == k).any() else np.nan for k in range(len(edges) - 1)]
        bins = [err[(idx == k) & np.isfinite(err)] for k in range(len(edges) - 1)]
        med = [np.median(e) if e.size else np.nan for e in bins]
        centres = 0.5 * (edges[1:] + edges[:-1])
        ax.plot(centres, 100 * np.array(rate), marker="o", label=name, color=colour(name))
        ax2.semilogy(centres, med, marker="o", label=name, color=colour(name))
    for a in (ax, ax2):
        a.set_xlabel("initial rotation about the optical axis (deg)")
        a.grid(alpha=0.3, which="both")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-2, 102)
    ax2.set_ylabel("final pixel error, median (px)")
    ax.legend(fontsize=8)
    _save(fig, path)


@_one_at_a_time
def image_trajectories(trajs: dict[str, Trajectory], width: int, height: int, path: Path) -> None:
    """The image-plane paths of the points under each policy on the same episode."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(trajs), figsize=(4.2 * len(trajs), 3.6), squeeze=False)
    for ax, (name, t) in zip(axes[0], trajs.items(), strict=True):
        for k in range(t.uv.shape[1]):
            ax.plot(t.uv[:, k, 0], t.uv[:, k, 1], lw=1)
            ax.plot(*t.uv[0, k], "o", color="k", ms=3)
        ax.plot(t.uv_star[:, 0], t.uv_star[:, 1], "+", color="g", ms=10, mew=2)
        ax.set_xlim(0, width - 1)
        ax.set_ylim(height - 1, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{name}: {t.outcome}", fontsize=9)
    _save(fig, path)


@_one_at_a_time
def error_curves(curves: dict[str, list[np.ndarray]], path: Path) -> None:
    """Median (and interquartile band) of the mean pixel error against the step, per policy."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, runs in curves.items():
        n = max(len(r) for r in runs)
        padded = np.full((len(runs), n), np.nan)
        for i, r in enumerate(runs):
            padded[i, : len(r)] = r
            padded[i, len(r) :] = r[-1] if math.isfinite(r[-1]) else np.nan  # an ended episode keeps its error
        med = np.nanmedian(padded, axis=0)
        lo, hi = np.nanpercentile(padded, 25, axis=0), np.nanpercentile(padded, 75, axis=0)
        steps = np.arange(n)
        ax.semilogy(steps, med, label=name, color=colour(name))
        ax.fill_between(steps, lo, hi, alpha=0.2, color=colour(name))
    ax.set_xlabel("step (dt = 0.04 s)")
    ax.set_ylabel("mean pixel error (px)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    _save(fig, path)


@_one_at_a_time
def time_to_success_curves(curves: dict[str, np.ndarray], tier: str, path: Path) -> None:
    """The fraction of episodes solved by step t, one line per policy (failures never count)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, curve in curves.items():
        ax.step(np.arange(len(curve)), 100 * np.asarray(curve), where="post", label=name, color=colour(name))
    ax.set_xlabel("step (dt = 0.04 s)")
    ax.set_ylabel("episodes solved (%)")
    ax.set_title(f"time to success, {tier}", fontsize=9)
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


@_one_at_a_time
def camera_paths(trajs: dict[str, Trajectory], path: Path) -> None:
    """3-D camera-centre paths of each policy on the same episode (world = initial camera frame)."""
    plt = _plt()
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    for name, t in trajs.items():
        ax.plot(t.camera[:, 0], t.camera[:, 1], t.camera[:, 2], label=f"{name} ({t.outcome})", color=colour(name))
    ax.scatter([0], [0], [0], color="k", s=10)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize=8)
    _save(fig, path)


@_one_at_a_time
def learning_curves(curves: dict[str, list[list[dict[str, str]]]], path: Path, against: str = "timesteps") -> None:
    """Validation success against training steps (``against="timesteps"``) or training wall time
    (``"wall_s"``), one thin line per seed and the mean per algorithm (at the slowest seed's time)."""
    if against not in ("timesteps", "wall_s"):
        raise ValueError(f"against must be 'timesteps' or 'wall_s', got {against!r}")
    plt = _plt()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 4))
    for algo, runs in curves.items():
        color = colour(algo)
        for run in runs:
            ax.plot([float(r[against]) for r in run], [100 * float(r["success"]) for r in run], color=color, alpha=0.3)
        n = min(len(r) for r in runs)
        steps = [max(float(run[k][against]) for run in runs) for k in range(n)]
        mean = [100 * np.mean([float(run[k]["success"]) for run in runs]) for k in range(n)]
        ax.plot(steps, mean, color=color, lw=2, marker="o", label=f"{algo} (mean of {len(runs)} seeds)")
    ax.axhline(95, color="k", ls=":", lw=1, label="95 % target")
    ax.set_xlabel("environment steps" if against == "timesteps" else "training wall time, s (evaluations included)")
    if against == "wall_s":
        ax.set_xscale("log")
    ax.set_ylabel("validation success on the validation tier (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


@_one_at_a_time
def robustness_curves(
    curves: dict[str, tuple[np.ndarray, np.ndarray]], levels: Sequence[float], label: str, path: Path
) -> None:
    """Success and median final pixel error against one noise level, one line per policy
    (``curves[name] = (success per level, error per level)``, from ``ibvs_gym.robustness.curve``)."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    x = np.asarray(levels, dtype=float)
    for name, (success, error) in curves.items():
        a1.plot(x, 100 * np.asarray(success), marker="o", label=name, color=colour(name))
        a2.semilogy(x, np.asarray(error), marker="o", label=name, color=colour(name))
    a1.set_ylabel("success (%)")
    a1.set_ylim(-2, 102)
    a2.set_ylabel("final pixel error, median (px)")
    for ax in (a1, a2):
        ax.set_xlabel(label)
        ax.grid(alpha=0.3, which="both")
    a1.legend(fontsize=7)
    _save(fig, path)
