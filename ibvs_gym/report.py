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
#: matplotlib's tab20, Dark2, Set1, Set2 and tab20b: 65 distinct colours, for the registry's laws, the learned
#: algorithms (44 policies in all) and the labels a process's other plots add
PALETTE = ("tab20", "Dark2", "Set1", "Set2", "tab20b")
#: Colours alone do not keep 45 policies apart (tab20's blue and Set1's are alike): each policy also has a
#: marker (the next of MARKERS, with its colour) and the learned ones a dashed line (``colour_order``'s
#: ``learned``), so that two policies of like colour still differ in a plot.
MARKERS = "osD^vPX"
_DASHED: set[str] = set()
#: what a policy's label may carry that is not the policy: its tuning note, its training seed
_NOTES = re.compile(r"( \(tuned( on [^)]*)?\)| seed \d+)$")


def _colour_key(name: str) -> str:
    """A policy's name without its tuning note or seed: "IBVS mean (tuned on noisy)" is "IBVS mean", "PPO
    seed 0" is "PPO", in every plot."""
    while (bare := _NOTES.sub("", name)) != name:
        name = bare
    return name


def colour_order(names: Sequence[str], learned: Sequence[str] = ()) -> None:
    """Give ``names`` their colours now, in this order (those already given keep theirs); ``learned``: the
    names among them drawn with dashed lines (the learned policies)."""
    with PLOT_LOCK:
        for name in [*names, *learned]:
            _COLOURS.setdefault(_colour_key(name), len(_COLOURS))
        _DASHED.update(_colour_key(n) for n in learned)


def style(name: str, marker: bool = True) -> dict[str, Any]:
    """The line of policy ``name`` in every plot: its ``colour``, its marker (``marker``: for plots of points)
    and its line style (dashed for a learned policy), as matplotlib's keyword arguments."""
    with PLOT_LOCK:
        key = _colour_key(name)
        k = _COLOURS.setdefault(key, len(_COLOURS))
        dashed = key in _DASHED
    out = {"color": colour(name), "linestyle": "--" if dashed else "-"}
    return {**out, "marker": MARKERS[k % len(MARKERS)]} if marker else out


def _dodge(i: int, n: int, spacing: float) -> float:
    """The sideways shift of the ``i``-th of ``n`` lines on an axis whose points are ``spacing`` apart: the
    lines spread over a third of it, so that equal values (every policy at 100 %) stay visible one by one."""
    return 0.0 if n < 2 else (i - (n - 1) / 2) * spacing / (3 * (n - 1))


def _solved_until(curves: Sequence[np.ndarray]) -> int:
    """The last step at which any of the time-to-success ``curves`` still rises (0 when none does)."""
    rises = [np.flatnonzero(np.diff(np.asarray(c))) for c in curves]
    return max((int(r[-1]) + 1 for r in rises if r.size), default=0)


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
def success_vs_rotation(
    records: list[Episode], policies: list[str], path: Path, bin_deg: float = 15.0, tiers: str = ""
) -> None:
    """Success rate and median final pixel error against the initial rotation about the optical axis
    (bins of ``bin_deg``), one line per policy: the rotation axis of the robustness curves. ``tiers``: the
    tiers the records come from, in the title. The success points are shifted sideways a little per policy
    (``_dodge``): policies at the same success stay visible."""
    plt = _plt()
    edges = np.arange(0.0, 180.0 + bin_deg, bin_deg)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    drawn = [name for name in policies if any(r.policy == name for r in records)]
    for i, name in enumerate(drawn):
        rs = [r for r in records if r.policy == name]
        rot = np.array([r.initial_rotation_deg for r in rs])
        ok = np.array([r.success for r in rs])
        err = np.array([r.final_pixel_error for r in rs])
        idx = np.clip(np.digitize(rot, edges) - 1, 0, len(edges) - 2)
        rate = [ok[idx == k].mean() if (idx == k).any() else np.nan for k in range(len(edges) - 1)]
        bins = [err[(idx == k) & np.isfinite(err)] for k in range(len(edges) - 1)]
        med = [np.median(e) if e.size else np.nan for e in bins]
        centres = 0.5 * (edges[1:] + edges[:-1])
        ax.plot(centres + _dodge(i, len(drawn), bin_deg), 100 * np.array(rate), label=name, **style(name))
        ax2.semilogy(centres, med, label=name, **style(name))
    for a in (ax, ax2):
        a.set_xlabel("initial rotation about the optical axis (deg)")
        a.grid(alpha=0.3, which="both")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-2, 102)
    ax2.set_ylabel("final pixel error, median (px)")
    if tiers:
        fig.suptitle(f"tiers {tiers}", fontsize=9)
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
        ax.semilogy(steps, med, label=name, **style(name, marker=False))
        ax.fill_between(steps, lo, hi, alpha=0.2, color=colour(name))
    ax.set_xlabel("step (dt = 0.04 s)")
    ax.set_ylabel("mean pixel error (px)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    _save(fig, path)


@_one_at_a_time
def time_to_success_curves(curves: dict[str, np.ndarray], tier: str, path: Path) -> None:
    """The fraction of episodes solved by step t, one line per policy (failures never count); the steps
    shown end a little after the last episode solved (each curve is flat from there to the step limit,
    which the axis label gives), all of them when none is."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (name, curve) in enumerate(curves.items()):
        # the first lines widest: a curve that coincides with a later one shows around it
        width = 1.2 + 2.0 * (len(curves) - 1 - i) / max(1, len(curves) - 1)
        ax.step(
            np.arange(len(curve)),
            100 * np.asarray(curve),
            where="post",
            label=name,
            lw=width,
            **style(name, marker=False),
        )
    limit = max((len(c) - 1 for c in curves.values()), default=0)
    end = _solved_until(list(curves.values()))
    right = limit if end == 0 else min(limit, max(10, int(1.15 * end) + 1))
    ax.set_xlim(0, right)
    flat = f"; every curve flat from here to the {limit}-step limit" if right < limit else ""
    ax.set_xlabel(f"step (dt = 0.04 s{flat})")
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
        label = f"{name} ({t.outcome})"
        ax.plot(t.camera[:, 0], t.camera[:, 1], t.camera[:, 2], label=label, **style(name, marker=False))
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
    curves: dict[str, tuple[np.ndarray, np.ndarray]],
    levels: Sequence[float],
    label: str,
    path: Path,
    steps: dict[str, np.ndarray] | None = None,
) -> None:
    """Success and median final pixel error against one noise level, one line per policy
    (``curves[name] = (success per level, error per level)``, from ``ibvs_gym.robustness.curve``); with
    ``steps`` (``robustness.steps_to_success`` per policy), a third panel of the median steps to success."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3 if steps else 2, figsize=(15 if steps else 10, 3.8))
    a1, a2 = axes[0], axes[1]
    x = np.asarray(levels, dtype=float)
    spacing = float(np.min(np.diff(np.sort(x)))) if x.size > 1 else 1.0
    for i, (name, (success, error)) in enumerate(curves.items()):
        # the success points shifted sideways a little per policy: policies at the same success stay visible
        a1.plot(x + _dodge(i, len(curves), spacing), 100 * np.asarray(success), label=name, **style(name))
        a2.semilogy(x, np.asarray(error), label=name, **style(name))
        if steps:
            axes[2].plot(x, np.asarray(steps[name]), label=name, **style(name))
    a1.set_ylabel("success (%)")
    a1.set_ylim(-2, 102)
    a2.set_ylabel("final pixel error, median (px)")
    if steps:
        axes[2].set_ylabel("steps to success, median of the successes")
    for ax in axes:
        ax.set_xlabel(label)
        ax.grid(alpha=0.3, which="both")
    a1.legend(fontsize=7)
    _save(fig, path)
