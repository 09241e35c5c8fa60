"""Marker detection in rendered images: the "rendered" features of the arm envs.

Each marker has its own hue (``marker_rgb``: N hues evenly spaced, full saturation), so that a detected
blob names its point without a correspondence search. ``detect`` keeps the saturated and bright pixels
(the arm, the table and the plate are far less saturated) whose hue (OpenCV's, in [0, 180)) is near a
marker's, and returns the centroid of the largest 8-connected component
(``cv2.connectedComponentsWithStats``) of each marker, in PinholeCamera's continuous pixel coordinates
(pixel index i covers [i, i + 1), so a centroid index c is at c + 0.5). A marker with fewer than
``min_area`` pixels is not found: hidden by the arm, out of the image, or too far to see.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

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


@functools.lru_cache(maxsize=MAX_MARKERS)
def _hue_index(n: int) -> np.ndarray:
    """A lookup table (256,) uint8: the marker whose hue is within ``min(5, 90 // n)`` of an OpenCV hue
    (the hue circle wraps at 180), 255 for none."""
    lut = np.full(256, 255, dtype=np.uint8)
    half = min(5, 90 // n)
    for i, h in enumerate(np.round(180.0 * np.arange(n) / n).astype(int).tolist()):
        lut[[(h + d) % 180 for d in range(-half, half + 1)]] = i
    return lut


def detect(image: np.ndarray, n: int, min_area: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The n markers' centroids (n, 2), px, and whether each was found (n,) in an RGB uint8 image (H, W, 3).

    One pass: the saturated and bright pixels whose hue names a marker (``cv2.inRange`` and a hue lookup
    table), their 8-connected components (one ``cv2.connectedComponentsWithStats``: the markers never
    touch in the image), each component given to the marker most of its pixels name, and the largest
    component of each marker kept. Measured against one threshold and one labelling per marker: the same
    centroids, 1.8x faster at 640x480 (``benchmarks/env_speed.py`` prints the rendered-features rates).
    """
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    index = cv2.LUT(np.ascontiguousarray(hsv[..., 0]), _hue_index(n))
    mask = cv2.inRange(hsv, (0, 150, 60), (179, 255, 255))
    mask[index == 255] = 0
    uv = np.zeros((n, 2))
    found = np.zeros(n, dtype=bool)
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if count < 2:
        return uv, found
    ys, xs = np.nonzero(mask)
    votes = np.bincount(labels[ys, xs] * n + index[ys, xs], minlength=count * n).reshape(count, n)
    owner = votes.argmax(axis=1)
    area = stats[:, cv2.CC_STAT_AREA]
    for i in range(n):
        ks = np.flatnonzero(owner[1:] == i) + 1
        if ks.size:
            k = ks[np.argmax(area[ks])]
            if area[k] >= min_area:
                uv[i] = centroids[k] + 0.5
                found[i] = True
    return uv, found


class RenderedMarkers:
    """The arm's rendered-feature sensor: each asked row's camera image rendered (``render(row)``, the
    plant's ``render_eye``) and its markers detected (``detect``); ``ServoCore`` calls it in place of the
    pinhole projection of the marker sites.

    Args:
        render: row -> (H, W, 3) uint8 image of that row's servo camera.
        batch: rows B.
        n: markers on the target.
    """

    def __init__(self, render: Callable[[int], np.ndarray], batch: int, n: int) -> None:
        self.render, self.n = render, int(n)
        #: the last detection of every row: pixels (B, N, 2) and found flags (B, N)
        self.uv, self.found = np.zeros((int(batch), self.n, 2)), np.zeros((int(batch), self.n), dtype=np.bool_)

    def __call__(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Detect the markers of ``rows``; (pixels (B, N, 2), found (B, N)), the other rows as last seen."""
        for r in np.asarray(rows):
            self.uv[r], self.found[r] = detect(self.render(int(r)), self.n)
        return self.uv, self.found
