"""The pinhole camera: pixels (u, v) <-> normalized coordinates (x, y) and projection of 3-D points.

Conventions: x = (u - cx) / fx, y = (v - cy) / fy; a point (X, Y, Z) in the camera frame (Z along the
optical axis, x right, y down, as in ViSP and OpenCV) projects to x = X / Z, y = Y / Z. Pixel (0, 0) is
the centre of the top-left pixel, so a point is in view when 0 <= u <= width - 1 and
0 <= v <= height - 1 (ViSP's convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibvs_gym._checks import MAX_METRIC, MAX_XY, MIN_DEPTH, as_float, as_int, check_depth, check_last

__all__ = ["MIN_DEPTH", "PinholeCamera", "check_depth"]


@dataclass(frozen=True)
class PinholeCamera:
    """An undistorted pinhole camera.

    Args:
        fx: focal length along u, pixels, in [1, 1e7].
        fy: focal length along v, pixels, in [1, 1e7].
        cx: principal point u, pixels (finite, |cx| <= 1e7).
        cy: principal point v, pixels (finite, |cy| <= 1e7).
        width: image width, pixels, an integer in [1, 100000].
        height: image height, pixels, an integer in [1, 100000].
    """

    fx: float = 800.0
    fy: float = 800.0
    cx: float = 320.0
    cy: float = 240.0
    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            object.__setattr__(self, name, as_float(getattr(self, name), name, low=1.0, high=1e7, unit="pixels"))
        for name in ("cx", "cy"):
            object.__setattr__(self, name, as_float(getattr(self, name), name, low=-1e7, high=1e7, unit="pixels"))
        for name in ("width", "height"):
            object.__setattr__(self, name, as_int(getattr(self, name), name, low=1, high=100_000))

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def normalize(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> normalized coordinates (..., 2)."""
        uv = check_last(uv, 2, "uv")
        return (uv - (self.cx, self.cy)) / (self.fx, self.fy)

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Normalized coordinates (..., 2), within +-MAX_XY, -> pixels (..., 2)."""
        xy = check_last(xy, 2, "xy", MAX_XY, "(normalized coordinates)")
        return xy * (self.fx, self.fy) + (self.cx, self.cy)

    def project(self, P_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project points given in the camera frame.

        Args:
            P_c: (..., N, 3) points in the camera frame, m, within +-MAX_METRIC.

        Returns:
            xy (..., N, 2) normalized coordinates and Z (..., N) depths, m.

        Raises:
            ValueError: if a point is behind the camera (Z <= 0), closer than MIN_DEPTH, or farther than
                MAX_METRIC along an axis.
        """
        p = check_last(P_c, 3, "P_c", MAX_METRIC, "m")
        z = p[..., 2]
        check_depth(z, "P_c")
        return p[..., :2] / z[..., None], z.copy()

    def border_distance(self, uv: np.ndarray) -> np.ndarray:
        """Distance (..., N) of pixels (..., N, 2) to the nearest image border, px (< 0 outside the image);
        no validation (for hot paths given pixels this package computed)."""
        u, v = uv[..., 0], uv[..., 1]
        return np.minimum(np.minimum(u, self.width - 1 - u), np.minimum(v, self.height - 1 - v))

    def in_view(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether pixels (..., 2) lie in the image, at least ``margin`` pixels from its border."""
        uv = check_last(uv, 2, "uv")
        margin = as_float(margin, "margin", low=-1e7, high=1e7, unit="px")
        u, v = uv[..., 0], uv[..., 1]
        return (u >= margin) & (u <= self.width - 1 - margin) & (v >= margin) & (v <= self.height - 1 - margin)
