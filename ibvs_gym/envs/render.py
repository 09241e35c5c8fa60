"""The rendered image plane: desired features, current features, their correspondences and trails.

Drawn with OpenCV (anti-aliased, at 1/16 px precision through cv2's ``shift``): a desired point is a
green cross, a current point a red disc joined to its desired point by a grey line, each point's past
positions an anti-aliased blue polyline; an overlay gives the step, the true pixel error and how the
episode ends (``converged`` or the failure reason). A 320x240 frame costs about 0.5 ms, so gymnasium's
RecordVideo can record every step. ``grid`` tiles the vector env's frames into one image.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from ibvs_gym.envs.core import ServoCore

BACKGROUND = (245, 245, 245)
BORDER = (170, 170, 170)
DESIRED = (30, 160, 60)
CURRENT = (200, 40, 40)
TRAIL = (90, 110, 210)
LINK = (150, 150, 150)
TEXT = (40, 40, 40)
#: The past positions kept for a point's trail, steps.
MAX_TRAIL = 400
_SHIFT = 4  # cv2's fractional bits: coordinates in 1/16 px
_ONE = 1 << _SHIFT
#: |coordinate| beyond which a pixel is not drawn: behind the camera (core.py puts it at -1e9), or too
#: far for cv2's int32 fixed-point coordinates. Nothing that far reaches the frame through a line clip.
_FAR = 2.0e7


class Trails:
    """The last ``length`` true pixel positions of the points of ``rows`` episodes (a ring buffer).

    Args:
        rows: episodes (1 for the single env, num_envs for the vector env).
        n: points an episode.
        length: positions kept, steps.
    """

    def __init__(self, rows: int, n: int, length: int = MAX_TRAIL) -> None:
        self._uv = np.zeros((length, rows, n, 2))
        self._count = np.zeros(rows, dtype=np.int64)
        self._next = 0

    def clear(self, rows: np.ndarray | slice) -> None:
        self._count[rows] = 0

    def push(self, uv: np.ndarray) -> None:
        """Append (rows, n, 2) pixels, one position of every episode."""
        self._uv[self._next] = uv
        self._next = (self._next + 1) % len(self._uv)
        np.minimum(self._count + 1, len(self._uv), out=self._count)

    def of(self, row: int) -> np.ndarray:
        """(k, n, 2) positions of ``row``'s points, oldest first."""
        k = int(self._count[row])
        idx = (self._next - k + np.arange(k)) % len(self._uv)
        return self._uv[idx, row]


def _fixed(uv: np.ndarray) -> np.ndarray:
    return np.rint(uv * _ONE).astype(np.int32)


def _valid(uv: np.ndarray) -> np.ndarray:
    return np.isfinite(uv).all(axis=-1) & (np.abs(uv) < _FAR).all(axis=-1)


def _polylines(path: np.ndarray) -> list[np.ndarray]:
    """The runs of drawable positions of one point's (k, 2) path, in cv2's fixed point."""
    ok = _valid(path)
    breaks = np.flatnonzero(np.diff(ok.astype(np.int8)) != 0) + 1
    return [
        _fixed(run)
        for run, good in zip(np.split(path, breaks), np.split(ok, breaks), strict=True)
        if good[0] and len(run) > 1
    ]


def frame(
    width: int,
    height: int,
    scale: float,
    uv_star: np.ndarray,
    uv: np.ndarray,
    trail: np.ndarray,
    *,
    step: int | None = None,
    pixel_error: float | None = None,
    status: str = "",
) -> np.ndarray:
    """An RGB uint8 frame (round(height * scale), round(width * scale), 3) of the image plane.

    Args:
        width, height: the camera image size, px.
        scale: the frame's size relative to the camera image.
        uv_star: (N, 2) desired pixels; uv: (N, 2) current pixels; trail: (k, N, 2) earlier pixels,
            oldest first. Points behind the camera (or non-finite) are left out.
        step, pixel_error: the overlay's step and true mean pixel error, px (left out when None).
        status: the overlay's second line ("converged", a failure reason), left out when empty.
    """
    w, h = max(1, round(width * scale)), max(1, round(height * scale))
    canvas = np.empty((h, w, 3), dtype=np.uint8)
    canvas[:] = BACKGROUND
    cv2.rectangle(canvas, (0, 0), (w - 1, h - 1), BORDER, 1)
    uv_star, uv = np.asarray(uv_star) * scale, np.asarray(uv) * scale
    paths = np.concatenate([np.asarray(trail).reshape(-1, *uv.shape) * scale, uv[None]])
    lines = [run for j in range(uv.shape[0]) for run in _polylines(paths[:, j])]
    if lines:
        cv2.polylines(canvas, lines, False, TRAIL, 1, cv2.LINE_AA, _SHIFT)
    ok, ok_star = _valid(uv), _valid(uv_star)
    p_fix, q_fix = _fixed(np.where(ok[:, None], uv, 0.0)), _fixed(np.where(ok_star[:, None], uv_star, 0.0))
    for p, q, good in zip(p_fix, q_fix, ok & ok_star, strict=True):
        if good:
            cv2.line(canvas, tuple(p.tolist()), tuple(q.tolist()), LINK, 1, cv2.LINE_AA, _SHIFT)
    arm = max(3, round(8 * scale))
    for q, good in zip(np.rint(uv_star).astype(np.int64), ok_star, strict=True):
        if good:
            cv2.drawMarker(canvas, tuple(q.tolist()), DESIRED, cv2.MARKER_CROSS, 2 * arm + 1, 1, cv2.LINE_AA)
    radius = max(2, round(6 * scale)) * _ONE
    for p, good in zip(p_fix, ok, strict=True):
        if good:
            cv2.circle(canvas, tuple(p.tolist()), radius, CURRENT, -1, cv2.LINE_AA, _SHIFT)
    _overlay(canvas, step, pixel_error, status)
    return canvas


def episode_frame(core: ServoCore, row: int, trails: Trails, scale: float) -> np.ndarray:
    """The frame of episode ``row`` of an env's core: true pixels, its trail and its overlay."""
    from ibvs_gym.plants import REASONS

    task, cam = core.task, core.cfg.camera
    status = "converged" if task.success[row] else REASONS[task.reason[row]].replace("_", " ")
    step, error = int(core.plant.step_count[row]), float(task.pixel_error[row])
    return frame(
        cam.width,
        cam.height,
        scale,
        core.uv_star,
        core.true_pixels(row),
        trails.of(row),
        step=step,
        pixel_error=error,
        status=status,
    )


def _overlay(canvas: np.ndarray, step: int | None, pixel_error: float | None, status: str) -> None:
    h = canvas.shape[0]
    font_scale = max(0.3, h / 600)
    line_h = max(10, round(28 * font_scale))
    parts = ([] if step is None else [f"step {step}"]) + (
        [] if pixel_error is None or not math.isfinite(pixel_error) else [f"error {pixel_error:.1f} px"]
    )
    rows = [(" ".join(parts), TEXT)] if parts else []
    if status:
        rows.append((status, DESIRED if status == "converged" else CURRENT))
    for k, (text, color) in enumerate(rows):
        cv2.putText(
            canvas,
            text,
            (6, 4 + line_h * (k + 1) - line_h // 4),
            cv2.FONT_HERSHEY_SIMPLEX,
            font_scale,
            color,
            1,
            cv2.LINE_AA,
        )


def grid(frames: Sequence[np.ndarray], columns: int | None = None, gap: int = 2) -> np.ndarray:
    """One RGB image of equal-size frames in a grid (``columns`` default: about square), ``gap`` px apart.

    Raises:
        ValueError: if there are no frames, their shapes differ, or ``columns`` is not >= 1.
    """
    if len(frames) == 0:
        raise ValueError("frames: nothing to tile")
    shape = frames[0].shape
    if any(f.shape != shape for f in frames):
        raise ValueError(f"frames: all must have the shape {shape}")
    cols = math.ceil(math.sqrt(len(frames))) if columns is None else columns
    if isinstance(cols, bool) or not isinstance(cols, int) or cols < 1:
        raise ValueError(f"columns must be an integer >= 1 or None, got {columns!r}")
    rows = math.ceil(len(frames) / cols)
    h, w = shape[:2]
    out = np.full((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, shape[2]), 255, dtype=np.uint8)
    for k, f in enumerate(frames):
        r, c = divmod(k, cols)
        out[r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = f
    return out
