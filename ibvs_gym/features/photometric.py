"""Photometric (direct) visual servoing: the luminance of every pixel is the feature (Collewet &
Marchand, IEEE T-RO 27(4), 2011; ViSP's ``vpFeatureLuminance``).

A textured plane is rendered by homography warping (``PlaneRenderer``: the plane z_o = 0 of the target
frame carries the texture on a ``size`` rectangle; OpenCV's ``warpPerspective``, bilinear), in
OpenCV's pixel-index convention (pixel (i, j) at u = j, v = i, as ViSP's images). For a pixel at
normalized (x, y) = ((u - cx)/fx, (v - cy)/fy) on the plane at depth Z, the brightness constancy
I(x(t), t) = I* gives its interaction row

    L_I = -(I_x L_x + I_y L_y),  I_x = fx dI/du,  I_y = fy dI/dv,

L_x, L_y the point rows of ``features.points``; ``luminance_interaction_matrix`` takes the image
gradients (``image_gradients``: central differences) and per-pixel depths. The law of ViSP's
photometric example uses L* at the desired image with the scene depth and Levenberg-Marquardt steps
(``controllers.photometric``).

The texture is scikit-image's ``camera`` image (512 x 512, shipped inside the package: nothing is
downloaded). ``tests/test_photometric.py`` checks L_I against finite differences of an analytically
rendered smooth texture (1e-5) and runs ViSP's reference case (320 x 240, K = (870, 870, 160, 120),
the plane at 1 m, start (0, 0, 1.2 m, theta u (15, -5, 20) deg), lambda = 30, mu = 0.01 then 1e-4
after 90 iterations, stop at SSD < 1e4 or 400 iterations).
"""

from __future__ import annotations

import cv2
import numpy as np

from ibvs_gym._checks import as_array

#: ViSP's photometric example: the texture's rectangle on the plane, m (0.6 x 0.43)
VISP_PLANE_SIZE = (0.6, 0.43)


def camera_texture() -> np.ndarray:
    """scikit-image's ``camera`` image (512, 512) as float64 gray levels in [0, 255] (package data)."""
    try:
        from skimage import data
    except ImportError as exc:  # pragma: no cover - the photometric extra installs it
        raise ImportError("the photometric features need scikit-image (pip install 'ibvs-gym[photometric]')") from exc
    return data.camera().astype(np.float64)  # type: ignore[no-untyped-call]  # scikit-image has no stubs


class PlaneRenderer:
    """Images (H, W) float64 of a textured plane: the target frame's z_o = 0 plane carries ``texture``
    (h, w) on the rectangle [-sx/2, sx/2] x [-sy/2, sy/2] (``size`` = (sx, sy), m); outside it, 0.

    Args:
        K: (3, 3) intrinsics (fx, fy, cx, cy; OpenCV's pixel-index convention).
        width, height: the image size, px.
        texture: (h, w) gray levels (default ``camera_texture()``).
        size: the rectangle (sx, sy), m (default ViSP's 0.6 x 0.43).
    """

    def __init__(
        self,
        K: np.ndarray,
        width: int,
        height: int,
        texture: np.ndarray | None = None,
        size: tuple[float, float] = VISP_PLANE_SIZE,
    ) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.width, self.height = int(width), int(height)
        self.texture = np.ascontiguousarray(camera_texture() if texture is None else texture, dtype=np.float32)
        h, w = self.texture.shape
        sx, sy = size
        # texture pixel (j, i) -> plane point (X_o, Y_o): pixel centres spread over the rectangle
        self.A = np.array([[sx / w, 0.0, -sx / 2 + sx / (2 * w)], [0.0, sy / h, -sy / 2 + sy / (2 * h)], [0, 0, 1.0]])

    def homography(self, T_c_o: np.ndarray) -> np.ndarray:
        """(3, 3) texture pixel -> image pixel for the target pose T_c_o (4, 4)."""
        T = as_array(T_c_o, "T_c_o")
        return self.K @ np.c_[T[:3, 0], T[:3, 1], T[:3, 3]] @ self.A

    def render(self, T_c_o: np.ndarray) -> np.ndarray:
        """The image (height, width) float64 of the plane seen from T_c_o (bilinear warping)."""
        H = self.homography(T_c_o)
        img = cv2.warpPerspective(
            self.texture,
            H,
            (self.width, self.height),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
        return img.astype(np.float64)


def image_gradients(I: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dI/du, dI/dv) (H, W) by central differences (one-sided at the borders)."""
    dv, du = np.gradient(as_array(I, "I"))
    return du, dv


def luminance_interaction_matrix(
    Iu: np.ndarray, Iv: np.ndarray, K: np.ndarray, Z: np.ndarray | float, border: int = 10
) -> np.ndarray:
    """L_I (N, 6) of the pixels at least ``border`` px inside the image, row-major: from the image
    gradients Iu = dI/du, Iv = dI/dv (H, W), the intrinsics K (3, 3) and the depths Z (H, W) or a scalar."""
    du, dv = as_array(Iu, "Iu"), as_array(Iv, "Iv")
    if du.shape != dv.shape or du.ndim != 2:
        raise ValueError(f"Iu and Iv must be images of one shape (H, W), got {du.shape} and {dv.shape}")
    h, w = du.shape
    if not 0 <= border < min(h, w) // 2:
        raise ValueError(f"border must be in [0, {min(h, w) // 2}), got {border!r}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = np.broadcast_to(np.asarray(Z, dtype=np.float64), (h, w))
    if not (z > 0).all():
        raise ValueError("Z: the depths must be positive")
    sl = (slice(border, h - border), slice(border, w - border))
    x, y, zi = ((u[sl] - cx) / fx).ravel(), ((v[sl] - cy) / fy).ravel(), 1.0 / z[sl].ravel()
    Ix, Iy = fx * du[sl].ravel(), fy * dv[sl].ravel()
    return np.stack([Ix * zi, Iy * zi, -(x * Ix + y * Iy) * zi, -Ix * x * y - (1 + y * y) * Iy,
                     (1 + x * x) * Ix + Iy * x * y, Iy * x - Ix * y], axis=-1)  # fmt: skip


def luminance(I: np.ndarray, border: int = 10) -> np.ndarray:
    """The feature s (N,): the gray levels of the pixels at least ``border`` px inside, row-major."""
    a = as_array(I, "I")
    h, w = a.shape
    return a[border : h - border, border : w - border].ravel()
