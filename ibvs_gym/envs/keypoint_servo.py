"""KeypointServo-v0: PointServo's task seen through a keypoint front end (pattern matching).

The target plane (its z_o = 0 plane) carries scikit-image's ``camera`` texture on a 1.2 x 0.9 m rectangle
around the target; MuJoCo renders it (``arm.textured_plane.MujocoPlaneRenderer``, the camera's intrinsics set
exactly) with a 60-degree horizontal field of view, f = 0.866 W px, the principal point at the image's centre
(OpenCV's pixel convention). Each step the current image is matched against the desired view's by
``features.keypoints.KeypointFrontEnd`` (ORB or SIFT, the ratio test, a RANSAC homography): the observation
is the fixed-size set of correspondences it returns, outliers and all, the RANSAC inliers first, then the
surest matches, padded with zeros. The task's camera is the images' (PointServo's ``camera`` argument, built
from ``image_width`` and ``image_height`` when not given): success is PointServo's, the target points' true
pixel error within the tolerance, in these images' pixels (``info["camera_displacement"]`` holds the
camera's distance to its desired pose). The plant, the tiers and the action are PointServo-v0's; the tiers'
point noises do not reach the images (``image_noise`` adds Gaussian gray-level noise, drawn from a generator
seeded from the episode's), the action latency does, and so does PointServo's occluder (``occluder``: its disc
is painted black into the current image). What the images look like besides the pose (``envs.appearance``):
``texture``, the plane's texture or a tuple of textures one of which each episode draws, and ``lighting``, a
change of the current image's lighting drawn per episode. ``scene="steps"`` replaces the plane by a textured
relief that no plane holds (``arm.textured_plane``'s checkerboard of 0.2 m tiles at z_o = +-8 cm, walls and
all), whose tiles carry ``envs.scenarios.relief_target(0.08)``'s corners (the target's points unless
``object_points`` says otherwise): the relief_noisy tier's target, seen through the images. ``model`` is what
the front end's RANSAC fits: the plane's homography, or for the relief the essential matrix (the intrinsics
known). The depth prior Z* stays the z_o = 0 plane's, the tiles' mean depth.

Observation: ``Box(7 M + 2)``, M = ``max_matches``: for each of the M rows, the current point (x, y) and its
match in the desired image (x*, y*) in normalized coordinates, the match's score (1 - the ratio test's
ratio), RANSAC's inlier flag and the row's valid flag; then the number of valid rows over M and the
desired-depth prior Z*, the plane's depth on the desired camera's optical axis (what a controller knows of
the scene's depth, as CNS's classical baseline uses).

``KeypointServoVectorEnv`` is its native vector form (``gym.make_vec``): PointServoVectorEnv's one batched
core, each row's correspondences computed after the step (and, under SAME_STEP autoreset, a finished row's
last ones into ``info["final_obs"]``).

KeypointServoImages-v0 is its image variant (``KeypointServoImagesEnv``, ``KeypointServoImagesVectorEnv``):
the same scene, camera, task and tiers, the observation the images themselves, ``Box(0, 255, (H, W, 2),
uint8)`` channel-last as SB3's CnnPolicy expects (channel 0 the current image with its noise, channel 1 the
desired one), no front end: what the photometric law and a policy learned from pixels read.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from ibvs_gym._checks import as_int
from ibvs_gym.envs.keypoint_views import (
    FOCAL_PER_WIDTH,
    OBSERVATIONS,
    SCENES,
    STEPS_RELIEF,
    STEPS_TILE,
    KeypointViews,
    ViewEpisode,
    check_scene,
)
from ibvs_gym.envs.point_servo import PointServoEnv
from ibvs_gym.envs.vector import PointServoVectorEnv


def keypoint_camera(kwargs: dict[str, Any], width: int, height: int, scene: str = "plane") -> dict[str, Any]:
    """The env's keyword arguments with the images' camera as the task's: ``camera`` if given (then
    ``image_width`` and ``image_height`` must be left at their defaults), else a 60-degree one of that size;
    and for the steps scene, its target's points unless ``object_points`` is given."""
    from ibvs_gym.camera import PinholeCamera
    from ibvs_gym.envs.scenarios import relief_target

    if check_scene(scene) == "steps" and kwargs.get("object_points") is None:
        kwargs = {**kwargs, "object_points": relief_target(STEPS_RELIEF, STEPS_TILE / 2)}

    w = as_int(width, "image_width", low=64, high=640)
    h = as_int(height, "image_height", low=64, high=640)
    if kwargs.get("camera") is not None:
        if (w, h) != (160, 120):
            raise ValueError("give camera or image_width / image_height, not both (the camera has its size)")
        return kwargs
    f = FOCAL_PER_WIDTH * w
    return {**kwargs, "camera": PinholeCamera(f, f, (w - 1) / 2, (h - 1) / 2, w, h)}


def occluder_discs(core: Any) -> np.ndarray:
    """(B, 3) the occluder disc (u, v, radius px) of each row of a ServoCore at its step: the disc that hides
    the points from PointServo's sensor, painted into the keypoint envs' images (radius 0: no occluder)."""
    return core.sensor.occluder_discs(core.plant.step_count)  # type: ignore[no-any-return]


def point_task_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """PointServo-v0's keyword arguments for a keypoint env's task (its tier, plant and the images' camera; the
    image and front-end arguments dropped): the env a privileged teacher's point law is built on."""
    images = ("image_noise", "image_width", "image_height", "texture", "lighting", "scene")
    rest = {k: v for k, v in kwargs.items() if k not in (*_FRONT_END_ARGS, *images)}
    w, h = kwargs.get("image_width", 160), kwargs.get("image_height", 120)
    return keypoint_camera(rest, w, h, kwargs.get("scene", "plane"))


def rows_of(observation: np.ndarray, max_matches: int) -> dict[str, np.ndarray]:
    """The named blocks of KeypointServo observations (..., 7 M + 2): ``current`` and ``desired`` (..., M, 2),
    ``score``, ``inlier``, ``valid`` (..., M), ``count`` and ``depth`` (...,)."""
    obs = np.asarray(observation)
    m = max_matches
    if obs.shape[-1] != 7 * m + 2:
        raise ValueError(f"observation must have 7 * {m} + 2 = {7 * m + 2} entries, got {obs.shape[-1]}")
    r = obs[..., : 7 * m].reshape(*obs.shape[:-1], m, 7)
    return {
        "current": r[..., 0:2],
        "desired": r[..., 2:4],
        "score": r[..., 4],
        "inlier": r[..., 5] > 0.5,
        "valid": r[..., 6] > 0.5,
        "count": np.rint(obs[..., 7 * m] * m).astype(np.int64),
        "depth": obs[..., 7 * m + 1],
    }


class _ViewsAttributes:
    """The keypoint envs' accessors, from ``self.views``."""

    views: KeypointViews

    @property
    def K(self) -> np.ndarray:
        """The camera matrix (3, 3) of the images, pixels."""
        return self.views.K

    @property
    def max_matches(self) -> int:
        """M, the observation's rows of correspondences."""
        return self.views.max_matches

    @property
    def desired_image(self) -> np.ndarray:
        """The desired view's image (H, W), uint8, with no noise."""
        return self.views.desired_image

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the images, px."""
        return self.views.image_size

    @property
    def plane_depth(self) -> float:
        """The plane's depth on the desired camera's optical axis, m (the correspondences' depth prior)."""
        return self.views.plane_depth


class KeypointServoEnv(_ViewsAttributes, PointServoEnv):
    r"""Servo a camera from the keypoint correspondences of its image with the desired one (see the module
    docstring, ``ibvs_gym.envs.keypoint_servo``).

    ## Arguments
    PointServoEnv's (its table), and:

    | Parameter      | Type  | Default | Description |
    |----------------|-------|---------|-------------|
    | `image_width`  | int   | `160`   | image width, px, in [64, 640] (the task's camera when `camera` is None) |
    | `image_height` | int   | `120`   | image height, px, in [64, 640] (the task's camera when `camera` is None) |
    | `detector`     | str   | `"orb"` | the front end's keypoints: `"orb"` or `"sift"` |
    | `max_matches`  | int   | `32`    | M, the observation's rows of correspondences, in [4, 256] |
    | `n_features`   | int   | `500`   | keypoints an image keeps |
    | `image_noise`  | float | `0.0`   | Gaussian image noise sigma, gray levels (>= 0) |
    | `texture`      | str \| tuple[str, ...] | `"camera"` | a texture (appearance.TEXTURES); a tuple: one an episode |
    | `lighting`     | float | `0.0`   | the current image's lighting change, in [0, 1] (``appearance.Lighting``) |
    | `scene`        | str   | `"plane"` | the textured scene: `"plane"` or `"steps"` (a relief; its target's points) |
    | `model`        | str   | `"homography"` | what RANSAC fits: `"homography"`, `"essential"` or `"fundamental"` |

    ## Version History
    - v0: initial release.
    """

    #: what the observation holds (``OBSERVATIONS``): the image variant's subclass says "images"
    _kind = "correspondences"

    def __init__(
        self,
        *args: Any,
        image_width: int = 160,
        image_height: int = 120,
        detector: str = "orb",
        max_matches: int = 32,
        n_features: int = 500,
        image_noise: float = 0.0,
        texture: str | tuple[str, ...] = "camera",
        lighting: float = 0.0,
        scene: str = "plane",
        model: str = "homography",
        **kwargs: Any,
    ) -> None:
        self._view_args = (detector, max_matches, n_features, image_noise, self._kind, texture, lighting, scene, model)
        self._episode = ViewEpisode()
        self._new_episode = False
        super().__init__(*args, **keypoint_camera(kwargs, image_width, image_height, scene))

    def _make_observation_space(self, low: np.ndarray, high: np.ndarray) -> spaces.Space:
        self.views = KeypointViews(self._config, *self._view_args)
        return self.views.space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        self._new_episode = True  # the noise generator is drawn after the start (in _obs), as the vector form
        return super().reset(seed=seed, options=options)

    def _obs(self) -> Any:
        if self._new_episode:
            self._episode, self._new_episode = self.views.episode(self.np_random), False
        return self.views.observation(self._core.T_c_o()[0], self._episode, occluder_discs(self._core)[0])

    def close(self) -> None:
        self.views.close()
        super().close()


class KeypointServoVectorEnv(_ViewsAttributes, PointServoVectorEnv):
    r"""KeypointServo-v0 natively vectorized (see the module docstring).

    ## Arguments
    PointServoVectorEnv's (its table), and:

    | Parameter      | Type  | Default | Description |
    |----------------|-------|---------|-------------|
    | `image_width`  | int   | `160`   | image width, px, in [64, 640] (the task's camera when `camera` is None) |
    | `image_height` | int   | `120`   | image height, px, in [64, 640] (the task's camera when `camera` is None) |
    | `detector`     | str   | `"orb"` | the front end's keypoints: `"orb"` or `"sift"` |
    | `max_matches`  | int   | `32`    | M, the observation's rows of correspondences, in [4, 256] |
    | `n_features`   | int   | `500`   | keypoints an image keeps |
    | `image_noise`  | float | `0.0`   | Gaussian image noise sigma, gray levels (>= 0) |
    | `texture`      | str \| tuple[str, ...] | `"camera"` | a texture (appearance.TEXTURES); a tuple: one an episode |
    | `lighting`     | float | `0.0`   | the current image's lighting change, in [0, 1] (``appearance.Lighting``) |
    | `scene`        | str   | `"plane"` | the textured scene: `"plane"` or `"steps"` (a relief; its target's points) |
    | `model`        | str   | `"homography"` | what RANSAC fits: `"homography"`, `"essential"` or `"fundamental"` |
    """

    _kind = "correspondences"

    def __init__(
        self,
        num_envs: int = 1,
        *args: Any,
        image_width: int = 160,
        image_height: int = 120,
        detector: str = "orb",
        max_matches: int = 32,
        n_features: int = 500,
        image_noise: float = 0.0,
        texture: str | tuple[str, ...] = "camera",
        lighting: float = 0.0,
        scene: str = "plane",
        model: str = "homography",
        **kwargs: Any,
    ) -> None:
        super().__init__(num_envs, *args, **keypoint_camera(kwargs, image_width, image_height, scene))
        view_args = (detector, max_matches, n_features, image_noise, self._kind, texture, lighting, scene, model)
        self.views = KeypointViews(self.config, *view_args)
        self._episode = [ViewEpisode()] * self.num_envs
        self._final_episode = [ViewEpisode()] * self.num_envs
        self._final_T = np.zeros((self.num_envs, 4, 4))
        self._final_disc = np.zeros((self.num_envs, 3))
        self._last_reset = np.zeros(0, dtype=np.int64)
        self._point_obs = np.zeros((self.num_envs, *self.single_observation_space.shape), dtype=np.float32)
        self.single_observation_space = self.views.space
        space = self.single_observation_space
        self._frames = np.zeros((self.num_envs, *space.shape), dtype=space.dtype)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

    def _reset_rows(self, rows: np.ndarray, options: dict[str, Any] | None = None) -> None:
        # a finished row's last pose, occluder and appearance (SAME_STEP)
        self._final_T[rows] = self.core.T_c_o()[rows]
        self._final_disc[rows] = occluder_discs(self.core)[rows]
        super()._reset_rows(rows, options)
        assert self._rngs is not None
        for i in rows:
            self._final_episode[i], self._episode[i] = self._episode[i], self.views.episode(self._rngs[i])
        self._last_reset = rows

    def _views(self, rows: np.ndarray) -> np.ndarray:
        T, discs = self.core.T_c_o(), occluder_discs(self.core)
        for i in rows:
            self._frames[i] = self.views.observation(T[i], self._episode[i], discs[i])
        return self._frames.copy()

    @property
    def point_observation(self) -> np.ndarray:
        """Privileged: (B, 7 n + 6) PointServo-v0's observation of the target's points at the same step (with
        the tier's point noise), never part of this env's observation; what a privileged teacher reads."""
        return self._point_obs.copy()

    def true_points(self) -> np.ndarray:
        """Privileged: (B, n, 3) the target points' true normalized coordinates (x, y) and depths Z, m, in
        the current cameras (a learned front end's labels)."""
        p = self.core.true_state().points_c
        return np.concatenate([p[..., :2] / p[..., 2:3], p[..., 2:3]], axis=-1)

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        self._point_obs[:], infos = super().reset(seed=seed, options=options)
        return self._views(self._last_reset), infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        self._point_obs[:], rewards, terminated, truncated, infos = super().step(actions)
        if "final_obs" in infos:
            final = infos["final_obs"]
            for i in np.flatnonzero(infos["_final_obs"]):
                final[i] = self.views.observation(self._final_T[i], self._final_episode[i], self._final_disc[i])
        return self._views(self._all), rewards, terminated, truncated, infos

    def close(self, **kwargs: Any) -> None:
        self.views.close()
        super().close(**kwargs)


#: The front end's arguments, which the image variant has no use for.
_FRONT_END_ARGS = ("detector", "max_matches", "n_features", "model")


def _no_front_end(kwargs: dict[str, Any]) -> None:
    given = sorted(set(kwargs) & set(_FRONT_END_ARGS))
    if given:
        raise TypeError(f"{', '.join(given)}: KeypointServoImages-v0 observes the images, it has no front end")


class KeypointServoImagesEnv(KeypointServoEnv):
    """KeypointServo-v0's scene and task observed as the current and desired images (see the module
    docstring): ``Box(0, 255, (H, W, 2), uint8)``.

    ## Arguments
    KeypointServoEnv's (its table) except `detector`, `max_matches`, `n_features` and `model`.

    ## Version History
    - v0: initial release.
    """

    _kind = "images"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        _no_front_end(kwargs)
        super().__init__(*args, **kwargs)


class KeypointServoImagesVectorEnv(KeypointServoVectorEnv):
    """KeypointServoImages-v0 natively vectorized (see the module docstring).

    ## Arguments
    KeypointServoVectorEnv's (its table) except `detector`, `max_matches`, `n_features` and `model`.
    """

    _kind = "images"

    def __init__(self, num_envs: int = 1, *args: Any, **kwargs: Any) -> None:
        _no_front_end(kwargs)
        super().__init__(num_envs, *args, **kwargs)


__all__ = [
    "OBSERVATIONS",
    "SCENES",
    "KeypointServoEnv",
    "KeypointServoImagesEnv",
    "KeypointServoImagesVectorEnv",
    "KeypointServoVectorEnv",
    "KeypointViews",
    "point_task_kwargs",
    "rows_of",
]
