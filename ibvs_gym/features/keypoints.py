"""A keypoint front end: the point features of pattern matching, from images instead of a simulator.

``KeypointFrontEnd`` detects keypoints in the desired image once (``set_desired``) and in each current
image (``match``), matches their descriptors with Lowe's ratio test (the nearest of the desired image's
descriptors against the second nearest), keeps one match per desired keypoint (the closest), and fits a
model to the matches with RANSAC: a homography for a planar scene, the essential matrix (the camera's
intrinsics known) or the fundamental matrix for the others. What it returns (``Correspondences``) are the
matched pixels of both images with their ratio, RANSAC's inlier flag and the model, outliers included: what
a real front end gives a controller, wrong correspondences and all. ``padded`` turns them into the fixed
size arrays an observation holds (normalized coordinates, score, inlier flag, valid mask, count).

Everything is OpenCV's (ORB, SIFT, the brute-force matcher, ``findHomography``, ``findEssentialMat``,
``findFundamentalMat``); RANSAC draws from OpenCV's generator, seeded before every fit with the front end's
``seed``, so equal images give equal correspondences. Pixel coordinates follow OpenCV's convention (the
centre of pixel (i, j) at u = j, v = i), the one the MuJoCo renderers' intrinsics are set in.
``tests/test_keypoints.py`` checks the correspondences on rendered images against the true projection.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ibvs_gym._checks import as_int

#: The detectors (OpenCV's main module: ORB's binary descriptors, SIFT's float ones).
DETECTORS = ("orb", "sift")
#: The models RANSAC fits: a plane's homography, the essential matrix (K known), the fundamental matrix.
MODELS = ("homography", "essential", "fundamental")
#: The fewest matches each model's fit needs.
MIN_MATCHES = {"homography": 4, "essential": 5, "fundamental": 8}


def _cv2() -> Any:
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - the photometric extra installs OpenCV
        raise ImportError("the keypoint front end needs OpenCV (pip install 'ibvs-gym[photometric]')") from exc
    return cv2


@dataclass(frozen=True)
class Correspondences:
    """The matches of one current image against the desired one (M of them, outliers included).

    Attributes:
        current: (M, 2) pixels (u, v) of the matched keypoints in the current image.
        desired: (M, 2) pixels of their matches in the desired image.
        ratio: (M,) the ratio test's distance ratio (nearest / second nearest, in [0, 1); lower is surer).
        inlier: (M,) RANSAC's verdict against ``model``.
        model: the fitted (3, 3) model mapping desired to current (a homography: current ~ H desired;
            the essential or fundamental matrix: current^T F desired = 0), or None when too few matched.
        keypoints: (desired, current) keypoint counts.
    """

    current: np.ndarray
    desired: np.ndarray
    ratio: np.ndarray
    inlier: np.ndarray
    model: np.ndarray | None
    keypoints: tuple[int, int]

    def __len__(self) -> int:
        return len(self.current)


class KeypointFrontEnd:
    """Keypoints, ratio-test matching and RANSAC (see the module docstring).

    Args:
        K: (3, 3) intrinsics of both images (fx, fy, cx, cy; OpenCV's pixel convention).
        detector: "orb" or "sift".
        n_features: the most keypoints an image keeps (the detector's strongest).
        ratio: Lowe's ratio test: a match is kept when its distance is below ``ratio`` times the second's.
        model: "homography", "essential" or "fundamental" (what RANSAC fits).
        ransac_px: RANSAC's inlier threshold, px (for the essential matrix, OpenCV's pixel threshold too).
        confidence: RANSAC's confidence.
        max_iters: RANSAC's most iterations (homography and fundamental; the essential fit has its own).
        seed: OpenCV's generator is seeded with it before every fit.
    """

    def __init__(
        self,
        K: np.ndarray,
        detector: str = "orb",
        n_features: int = 1000,
        ratio: float = 0.8,
        model: str = "homography",
        ransac_px: float = 2.0,
        confidence: float = 0.999,
        max_iters: int = 2000,
        seed: int = 0,
    ) -> None:
        cv2 = _cv2()
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, got {K!r}")
        if detector not in DETECTORS:
            raise ValueError(f"detector must be one of {DETECTORS}, got {detector!r}")
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        self.n_features = as_int(n_features, "n_features", low=8, high=100_000)
        for name, value, low, high in (("ratio", ratio, 0.0, 1.0), ("confidence", confidence, 0.0, 1.0)):
            if isinstance(value, bool) or not (isinstance(value, int | float) and low < value <= high):
                raise ValueError(f"{name} must be a number in ({low:g}, {high:g}], got {value!r}")
        if isinstance(ransac_px, bool) or not (isinstance(ransac_px, int | float) and 0 < ransac_px < 1e3):
            raise ValueError(f"ransac_px must be a number in (0, 1000) px, got {ransac_px!r}")
        self.K, self.detector, self.model = K, detector, model
        self.ratio, self.ransac_px, self.confidence = float(ratio), float(ransac_px), float(confidence)
        self.max_iters = as_int(max_iters, "max_iters", low=1, high=10**6)
        self.seed = as_int(seed, "seed", low=0, high=2**31 - 1)
        if detector == "orb":
            self._detect = cv2.ORB_create(nfeatures=self.n_features)
            self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        else:
            self._detect = cv2.SIFT_create(nfeatures=self.n_features)
            self._matcher = cv2.BFMatcher(cv2.NORM_L2)
        self._desired: tuple[np.ndarray, np.ndarray] | None = None

    def _keypoints(self, image: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray | None]:
        img = np.asarray(image)
        if img.ndim != 2 or min(img.shape) < 16:
            raise ValueError(f"{name} must be a gray image (H, W) of at least 16 x 16, got shape {img.shape}")
        if img.dtype != np.uint8:
            if not np.isfinite(img).all():
                raise ValueError(f"{name} must be finite")
            img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        kps, desc = self._detect.detectAndCompute(np.ascontiguousarray(img), None)
        pts = np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2)
        return pts, desc

    def set_desired(self, image: np.ndarray) -> int:
        """Detect the desired image's keypoints; returns their count."""
        pts, desc = self._keypoints(image, "image")
        self._desired = (pts, desc if desc is not None else np.zeros((0, 32), np.uint8))
        return len(pts)

    def match(self, image: np.ndarray) -> Correspondences:
        """The correspondences of ``image`` against the desired image (``set_desired`` first)."""
        if self._desired is None:
            raise RuntimeError("set_desired(image) first")
        c_pts, c_desc = self._keypoints(image, "image")
        current, desired, ratio = self.pairs(c_pts, c_desc)
        inlier, model = self.fit(desired, current)
        return Correspondences(current, desired, ratio, inlier, model, (len(self._desired[0]), len(c_pts)))

    def pairs(self, c_pts: np.ndarray, c_desc: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The current keypoints (``c_pts`` with descriptors ``c_desc``) matched to the desired ones: the two
        nearest desired descriptors of each, kept when the nearest passes the ratio test, and one match per
        desired keypoint (its closest). Returns the current and desired pixels (M, 2) and the ratios (M,)."""
        assert self._desired is not None
        d_pts, d_desc = self._desired
        if c_desc is None or len(c_pts) < 2 or len(d_pts) < 2:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
        best: dict[int, tuple[float, int, float]] = {}  # desired index -> (distance, current index, ratio)
        for pair in self._matcher.knnMatch(c_desc, d_desc, k=2):
            if len(pair) < 2:
                continue
            m, second = pair
            if second.distance <= 0 or m.distance >= self.ratio * second.distance:
                continue
            if m.trainIdx not in best or m.distance < best[m.trainIdx][0]:
                best[m.trainIdx] = (m.distance, m.queryIdx, m.distance / second.distance)
        order = sorted(best)
        current = c_pts[[best[i][1] for i in order]].reshape(-1, 2)
        return current, d_pts[order].reshape(-1, 2), np.array([best[i][2] for i in order])

    def fit(self, desired: np.ndarray, current: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """RANSAC's model of the matches (desired -> current) and its inlier flags; no model (all flags
        False) with fewer matches than the model needs or when the fit fails."""
        cv2 = _cv2()
        inlier = np.zeros(len(desired), dtype=bool)
        if len(desired) < MIN_MATCHES[self.model]:
            return inlier, None
        cv2.setRNGSeed(self.seed)
        src, dst = desired.astype(np.float32), current.astype(np.float32)
        try:
            if self.model == "homography":
                model, mask = cv2.findHomography(
                    src, dst, cv2.RANSAC, self.ransac_px, None, self.max_iters, self.confidence
                )
            elif self.model == "essential":  # USAC: RANSAC with a local optimisation (controllers.essential)
                model, mask = cv2.findEssentialMat(src, dst, self.K, cv2.USAC_ACCURATE, self.confidence, self.ransac_px)
            else:
                model, mask = cv2.findFundamentalMat(
                    src, dst, cv2.FM_RANSAC, self.ransac_px, self.confidence, self.max_iters
                )
        except cv2.error:  # a degenerate sample OpenCV's solvers assert on (seen: the five-point's solvePoly)
            return inlier, None
        if model is None or mask is None:
            return inlier, None
        # the essential and fundamental fits may stack several solutions: the first (its mask is theirs)
        return mask.reshape(-1).astype(bool), np.asarray(model[:3], dtype=np.float64)

    def padded(self, c: Correspondences, size: int) -> dict[str, np.ndarray]:
        """Fixed-size arrays of ``c`` for an observation: the inliers first, then the surest matches (lowest
        ratio), cut or padded with zeros to ``size`` rows.

        Returns:
            ``current`` and ``desired`` (size, 2) normalized coordinates x = (u - cx) / fx, y = (v - cy) / fy,
            ``score`` (size,) 1 - ratio, ``inlier`` (size,) 0/1, ``valid`` (size,) 0/1, ``count`` the number
            of valid rows; float32 arrays.
        """
        size = as_int(size, "size", low=1, high=100_000)
        keep = np.lexsort((c.ratio, ~c.inlier))[:size]
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        out = {
            "current": np.zeros((size, 2), np.float32),
            "desired": np.zeros((size, 2), np.float32),
            "score": np.zeros(size, np.float32),
            "inlier": np.zeros(size, np.float32),
            "valid": np.zeros(size, np.float32),
        }
        k = len(keep)
        for name, px in (("current", c.current), ("desired", c.desired)):
            out[name][:k] = (px[keep] - (cx, cy)) / (fx, fy)
        out["score"][:k] = 1.0 - c.ratio[keep]
        out["inlier"][:k] = c.inlier[keep]
        out["valid"][:k] = 1.0
        out["count"] = np.array(k, np.float32)
        return out


__all__ = ["DETECTORS", "MODELS", "Correspondences", "KeypointFrontEnd"]
