"""A small raster of the image plane: desired features, current features and their trails.

Plain numpy on a uint8 canvas (no plotting library on the step path): a frame costs tens of
microseconds, so gymnasium's RecordVideo can record every step.
"""

from __future__ import annotations

import numpy as np

BACKGROUND = (245, 245, 245)
DESIRED = (30, 160, 60)
CURRENT = (200, 40, 40)
TRAIL = (120, 120, 200)


def new_canvas(width: int, height: int) -> np.ndarray:
    canvas = np.empty((height, width, 3), dtype=np.uint8)
    canvas[:] = BACKGROUND
    return canvas


def draw_points(canvas: np.ndarray, uv: np.ndarray, color: tuple[int, int, int], radius: int) -> None:
    """Filled squares of half-side ``radius`` at pixels uv (..., 2); points outside are skipped."""
    h, w = canvas.shape[:2]
    pts = np.rint(np.asarray(uv).reshape(-1, 2)).astype(np.int64)
    finite = np.isfinite(np.asarray(uv).reshape(-1, 2)).all(axis=1)
    for u, v in pts[finite]:
        u0, u1 = max(u - radius, 0), min(u + radius + 1, w)
        v0, v1 = max(v - radius, 0), min(v + radius + 1, h)
        if u0 < u1 and v0 < v1:
            canvas[v0:v1, u0:u1] = color


def draw_cross(canvas: np.ndarray, uv: np.ndarray, color: tuple[int, int, int], size: int) -> None:
    """Plus-shaped markers at pixels uv (..., 2)."""
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    for du in range(-size, size + 1):
        draw_points(canvas, pts + np.array([du, 0.0]), color, 0)
        draw_points(canvas, pts + np.array([0.0, du]), color, 0)


def frame(
    width: int,
    height: int,
    scale: float,
    uv_star: np.ndarray,
    uv: np.ndarray,
    trail: list[np.ndarray],
) -> np.ndarray:
    """An RGB frame (round(height * scale), round(width * scale), 3) of the image plane.

    Args:
        width, height: the camera image size, px.
        scale: the frame's size relative to the camera image.
        uv_star: (N, 2) desired pixels; uv: (N, 2) current pixels; trail: earlier (N, 2) pixels.
    """
    w, h = max(1, round(width * scale)), max(1, round(height * scale))
    canvas = new_canvas(w, h)
    if trail:
        draw_points(canvas, np.concatenate(trail) * scale, TRAIL, 0)
    draw_cross(canvas, uv_star * scale, DESIRED, 4)
    draw_points(canvas, uv * scale, CURRENT, 2)
    return canvas
