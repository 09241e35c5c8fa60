"""PhotometricServo-v0: PointServo's task observed as images of a textured plane (direct servoing).

The target plane (its z_o = 0 plane) carries scikit-image's ``camera`` texture on ViSP's 0.6 x 0.43 m
rectangle around the target; the camera, rigidly the servo camera, renders it by homography warping
(``features.photometric.PlaneRenderer``) with ViSP's photometric example's intrinsics scaled to the
image: f = 870 W / 320 px, the principal point at the centre. The plant, the task (success is still
the target points' pixel error in PointServo's camera), the tiers and the action are PointServo-v0's;
the images are noise-free (the tiers' pixel noise, dropout and depth errors are of points: they do not
apply here; the action latency does).

Observation: `Box(0, 255, (H, W, 2), uint8)`, channel-last as SB3's CnnPolicy expects: channel 0 the
current image, channel 1 the desired one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from ibvs_gym._checks import as_int
from ibvs_gym.envs.point_servo import PointServoEnv


class PhotometricServoEnv(PointServoEnv):
    r"""Servo a camera so that its image of a textured plane becomes the desired image (see the module
    docstring, ``ibvs_gym.envs.photometric_servo``).

    ## Arguments
    PointServoEnv's, and `image_width`, `image_height` (int, default 84 x 84, in [16, 640]).

    ## Version History
    - v0: initial release.
    """

    def __init__(self, *args: Any, image_width: int = 84, image_height: int = 84, **kwargs: Any) -> None:
        self.image_size = (as_int(image_width, "image_width", low=16, high=640),
                           as_int(image_height, "image_height", low=16, high=640))  # fmt: skip
        super().__init__(*args, **kwargs)

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        import cv2

        from ibvs_gym.features.photometric import VISP_PLANE_SIZE, PlaneRenderer, camera_texture

        w, h = self.image_size
        f = 870.0 * w / 320.0
        self.K = np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
        # the texture averaged down to about a pixel's footprint at the desired depth (a mipmap level:
        # warping a finer texture into a small image aliases, and the photometric cost loses its basin)
        T = self._config.T_cd_o
        #: the target plane's depth on the desired camera's optical axis, m (the photometric law's Z*)
        self.plane_depth = float((T[:3, 2] @ T[:3, 3]) / T[2, 2])
        footprint = self.plane_depth / f  # m per pixel on the plane
        tex = camera_texture()
        cols = int(np.clip(round(VISP_PLANE_SIZE[0] / footprint), 16, tex.shape[1]))
        rows = int(np.clip(round(VISP_PLANE_SIZE[1] / footprint), 16, tex.shape[0]))
        tex = cv2.resize(tex, (cols, rows), interpolation=cv2.INTER_AREA)
        self.renderer = PlaneRenderer(self.K, w, h, tex)
        self.desired_image = self._image(self._config.T_cd_o)
        return spaces.Box(0, 255, (h, w, 2), dtype=np.uint8)

    def _image(self, T_c_o: np.ndarray) -> np.ndarray:
        return np.clip(np.rint(self.renderer.render(T_c_o)), 0, 255).astype(np.uint8)

    def _obs(self) -> Any:
        return np.stack([self._image(self._core.T_c_o()[0]), self.desired_image], axis=-1)


__all__ = ["PhotometricServoEnv"]
