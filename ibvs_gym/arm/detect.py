"""Marker detection in rendered images: the "rendered" features of the arm envs.

Each marker has its own hue (``marker_rgb``: N hues evenly spaced, full saturation), so that a detected
blob names its point without a correspondence search. ``detect`` thresholds the image in HSV (OpenCV's
hue in [0, 180)) around each marker's hue, keeps saturated and bright pixels (the arm, the table and the
plate are far less saturated), and returns the centroid of the largest 8-connected component
(``cv2.connectedComponentsWithStats``) of each marker, in PinholeCamera's continuous pixel coordinates
(pixel index i covers [i, i + 1), so a centroid index c is at c + 0.5). A marker with fewer than
``min_area`` pixels is not found: hidden by the arm, out of the image, or too far to see.
"""

from __future__ import annotations

import cv2
import numpy as np

#: The largest number of markers the hues tell apart (15 hue units apart, each matched within 5).
MAX_MARKERS = 12


def marker_rgb(n: int) -> np.ndarray:
    """(n, 3) RGB in [0, 1] of n markers: hues 180 i / n (OpenCV units), full saturation and value."""
    if not 1 <= n <= MAX_MARKERS:
        raise ValueError(f"object_points: rendered features tell at most {MAX_MARKERS} markers apart, got {n}")
    hsv = np.zeros((1, n, 3), dtype=np.uint8)
    hsv[0, :, 0] = np.round(180.0 * np.arange(n) / n).astype(np.uint8)
    hsv[0, :, 1:] = 255
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0].astype(np.float64) / 255.0


def detect(image: np.ndarray, n: int, min_area: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The n markers' centroids (n, 2), px, and whether each was found (n,) in an RGB uint8 image (H, W, 3)."""
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    uv = np.zeros((n, 2))
    found = np.zeros(n, dtype=bool)
    half = min(5, 90 // n)
    for i, h in enumerate(np.round(180.0 * np.arange(n) / n).astype(int).tolist()):
        # saturated and bright pixels within `half` of the marker's hue (cv2.inRange: 10x numpy's masks),
        # the hue circle's wrap at 0/180 taken as a second range
        lo, hi = h - half, h + half
        mask = cv2.inRange(hsv, (max(lo, 0), 150, 60), (min(hi, 179), 255, 255))
        if lo < 0:
            mask |= cv2.inRange(hsv, (180 + lo, 150, 60), (179, 255, 255))
        if hi > 179:
            mask |= cv2.inRange(hsv, (0, 150, 60), (hi - 180, 255, 255))
        count, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if count < 2:
            continue
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[k, cv2.CC_STAT_AREA] >= min_area:
            uv[i] = centroids[k] + 0.5
            found[i] = True
    return uv, found
