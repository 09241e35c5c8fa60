"""PhotometricServo-v0: PointServo's task observed as images of a textured plane (direct servoing).

The target plane (its z_o = 0 plane) carries scikit-image's ``camera`` texture on ViSP's 0.6 x 0.43 m
rectangle around the target; the camera, rigidly the servo camera, renders it with ViSP's photometric
example's intrinsics scaled to the image (f = 870 W / 320 px, the principal point at the centre):
``renderer="opencv"`` (default) by homography warping (``features.photometric.PlaneRenderer``, the
texture averaged down to a pixel's footprint at the desired depth first), ``renderer="mujoco"`` by a
MuJoCo camera looking at a textured plane (``arm.textured_plane.MujocoPlaneRenderer``, the GPU's
mipmapping; the two agree to about 2 gray levels a pixel). The plant, the task (success is still the
target points' pixel error in PointServo's camera), the tiers and the action are PointServo-v0's. The
tiers' pixel noise, dropout and depth errors are of points and do not reach the images; the action
latency does. Image noise is its own argument: ``image_noise`` (gray levels) adds Gaussian noise of
that sigma to every pixel of the current image, drawn from a generator seeded from the episode's at
each reset (so episodes stay exactly reproducible, and a vector env's rows equal single envs).

Observation: `Box(0, 255, (H, W, 2), uint8)`, channel-last as SB3's CnnPolicy expects: channel 0 the
current image, channel 1 the desired one (noise-free).

``PhotometricServoVectorEnv`` is its native vector form (``gym.make_vec``): PointServoVectorEnv's one
batched core, each row's image rendered after the step (and, under SAME_STEP autoreset, a finished
row's last image into ``info["final_obs"]``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from ibvs_gym._checks import as_float, as_int
from ibvs_gym.envs.core import TaskConfig
from ibvs_gym.envs.point_servo import PointServoEnv
from ibvs_gym.envs.vector import PointServoVectorEnv

RENDERERS = ("opencv", "mujoco")


class PlaneImages:
    """The photometric envs' images: the camera (``K``), the renderer, the desired image and the noise.

    Args:
        config: the env's task configuration (its desired pose T_cd_o).
        width, height: the image size, px (in [16, 640]).
        renderer: "opencv" or "mujoco" (the module docstring).
        image_noise: sigma of the Gaussian gray-level noise of the current image (in [0, 100]).
    """

    def __init__(self, config: TaskConfig, width: int, height: int, renderer: str, image_noise: float) -> None:
        import cv2

        from ibvs_gym.features.photometric import VISP_PLANE_SIZE, PlaneRenderer, camera_texture

        w = as_int(width, "image_width", low=16, high=640)
        h = as_int(height, "image_height", low=16, high=640)
        if renderer not in RENDERERS:
            raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
        self.image_size, self.renderer_name = (w, h), renderer
        self.image_noise = as_float(image_noise, "image_noise", low=0.0, high=100.0)
        f = 870.0 * w / 320.0
        self.K = np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
        T = config.T_cd_o
        #: the target plane's depth on the desired camera's optical axis, m (the photometric law's Z*)
        self.plane_depth = float((T[:3, 2] @ T[:3, 3]) / T[2, 2])
        tex = camera_texture()
        if renderer == "mujoco":
            from ibvs_gym.arm.textured_plane import MujocoPlaneRenderer

            self.renderer: Any = MujocoPlaneRenderer(self.K, w, h, tex)
        else:
            # the texture averaged down to about a pixel's footprint at the desired depth (a mipmap
            # level: warping a finer texture into a small image aliases, and the photometric cost
            # loses its basin)
            footprint = self.plane_depth / f  # m per pixel on the plane
            cols = int(np.clip(round(VISP_PLANE_SIZE[0] / footprint), 16, tex.shape[1]))
            rows = int(np.clip(round(VISP_PLANE_SIZE[1] / footprint), 16, tex.shape[0]))
            self.renderer = PlaneRenderer(self.K, w, h, cv2.resize(tex, (cols, rows), interpolation=cv2.INTER_AREA))
        self.desired_image = self.image(T, None)
        self.space = spaces.Box(0, 255, (h, w, 2), dtype=np.uint8)

    def noise_rng(self, episode_rng: np.random.Generator) -> np.random.Generator | None:
        """The image noise's generator of an episode, seeded from the episode's (None without noise:
        the episode's draws are then PointServo's)."""
        return None if self.image_noise == 0 else np.random.default_rng(int(episode_rng.integers(2**63)))

    def image(self, T_c_o: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """uint8 (H, W): the plane seen from T_c_o, with the image noise drawn from ``rng``."""
        img = self.renderer.render(T_c_o)
        if rng is not None:
            img = img + rng.normal(0.0, self.image_noise, img.shape)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def observation(self, T_c_o: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """uint8 (H, W, 2): the current image and the desired one."""
        return np.stack([self.image(T_c_o, rng), self.desired_image], axis=-1)

    def close(self) -> None:
        close = getattr(self.renderer, "close", None)
        if close is not None:
            close()


class _PlaneImagesAttributes:
    """The photometric envs' accessors (what ``PhotometricVSPolicy`` reads), from ``self.images``."""

    images: PlaneImages

    @property
    def K(self) -> np.ndarray:
        """The camera matrix (3, 3), pixels."""
        return self.images.K

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the images, pixels."""
        return self.images.image_size

    @property
    def plane_depth(self) -> float:
        """The textured plane's depth in the desired camera frame, m (0.75 by default)."""
        return self.images.plane_depth

    @property
    def desired_image(self) -> np.ndarray:
        """The desired view's image (H, W), uint8 gray levels, with no noise."""
        return self.images.desired_image

    @property
    def renderer(self) -> Any:
        """The renderer (``features.photometric.PlaneRenderer`` or ``arm.textured_plane.MujocoPlaneRenderer``)."""
        return self.images.renderer


class PhotometricServoEnv(_PlaneImagesAttributes, PointServoEnv):
    r"""Servo a camera so that its image of a textured plane becomes the desired image (see the module
    docstring, ``ibvs_gym.envs.photometric_servo``).

    ## Arguments
    PointServoEnv's (its table), and:

    | Parameter      | Type  | Default    | Description |
    |----------------|-------|------------|-------------|
    | `image_width`  | int   | `84`       | image width, px, in [16, 640] |
    | `image_height` | int   | `84`       | image height, px, in [16, 640] |
    | `renderer`     | str   | `"opencv"` | `"opencv"` (homography warping) or `"mujoco"` (MuJoCo's textured plane) |
    | `image_noise`  | float | `0.0`      | Gaussian image noise sigma, gray levels (>= 0) |

    ## Version History
    - v0: initial release.
    """

    def __init__(
        self,
        *args: Any,
        image_width: int = 84,
        image_height: int = 84,
        renderer: str = "opencv",
        image_noise: float = 0.0,
        **kwargs: Any,
    ) -> None:
        self._image_args = (image_width, image_height, renderer, image_noise)
        self._noise: np.random.Generator | None = None
        self._new_episode = False  # the next observation is an episode's first: draw its noise generator
        super().__init__(*args, **kwargs)

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        self.images = PlaneImages(self._config, *self._image_args)
        return self.images.space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        # the noise generator is drawn after the start (in _obs), as the vector form draws it
        self._new_episode = True
        return super().reset(seed=seed, options=options)

    def _obs(self) -> Any:
        if self._new_episode:
            self._noise, self._new_episode = self.images.noise_rng(self.np_random), False
        return self.images.observation(self._core.T_c_o()[0], self._noise)

    def close(self) -> None:
        self.images.close()
        super().close()


class PhotometricServoVectorEnv(_PlaneImagesAttributes, PointServoVectorEnv):
    """PhotometricServo-v0 natively vectorized (see the module docstring). Arguments: PointServoVectorEnv's
    and PhotometricServoEnv's image arguments.

    ## Arguments
    PointServoVectorEnv's (its table), and:

    | Parameter      | Type  | Default    | Description |
    |----------------|-------|------------|-------------|
    | `image_width`  | int   | `84`       | image width, px, in [16, 640] |
    | `image_height` | int   | `84`       | image height, px, in [16, 640] |
    | `renderer`     | str   | `"opencv"` | `"opencv"` (homography warping) or `"mujoco"` (MuJoCo's textured plane) |
    | `image_noise`  | float | `0.0`      | Gaussian image noise sigma, gray levels (>= 0) |
    """

    def __init__(
        self,
        num_envs: int = 1,
        *args: Any,
        image_width: int = 84,
        image_height: int = 84,
        renderer: str = "opencv",
        image_noise: float = 0.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(num_envs, *args, **kwargs)
        self.images = PlaneImages(self.config, image_width, image_height, renderer, image_noise)
        self._noise: list[np.random.Generator | None] = [None] * self.num_envs
        self._final_noise: list[np.random.Generator | None] = [None] * self.num_envs
        self._final_T = np.zeros((self.num_envs, 4, 4))
        self._last_reset = np.zeros(0, dtype=np.int64)
        self.single_observation_space = self.images.space
        self._frames = np.zeros((self.num_envs, *self.single_observation_space.shape), dtype=np.uint8)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

    def _reset_rows(self, rows: np.ndarray, options: dict[str, Any] | None = None) -> None:
        # a finished row's last pose and noise (SAME_STEP's final_obs)
        self._final_T[rows] = self.core.T_c_o()[rows]
        super()._reset_rows(rows, options)
        assert self._rngs is not None
        for i in rows:
            self._final_noise[i], self._noise[i] = self._noise[i], self.images.noise_rng(self._rngs[i])
        self._last_reset = rows  # the rows reset() renders

    def _images(self, rows: np.ndarray) -> np.ndarray:
        """The observations, the given rows' rendered anew (a partial reset keeps the others': their
        noise streams draw once a step, as a single env's)."""
        T = self.core.T_c_o()
        for i in rows:
            self._frames[i] = self.images.observation(T[i], self._noise[i])
        return self._frames.copy()

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        _, infos = super().reset(seed=seed, options=options)
        return self._images(self._last_reset), infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        _, rewards, terminated, truncated, infos = super().step(actions)
        if "final_obs" in infos:
            final = infos["final_obs"]
            for i in np.flatnonzero(infos["_final_obs"]):
                final[i] = self.images.observation(self._final_T[i], self._final_noise[i])
        return self._images(self._all), rewards, terminated, truncated, infos

    def close(self, **kwargs: Any) -> None:
        self.images.close()
        super().close(**kwargs)


__all__ = ["PhotometricServoEnv", "PhotometricServoVectorEnv", "PlaneImages"]
