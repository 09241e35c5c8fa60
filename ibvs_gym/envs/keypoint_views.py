"""The keypoint envs' views (``envs.keypoint_servo``): their camera, renderer, front end and desired images, and
what an episode draws of their appearance; the scene's constants (the module docstring there says what they
are)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from ibvs_gym._checks import as_float, as_int
from ibvs_gym.envs.appearance import Lighting, paint_disc, texture_names
from ibvs_gym.envs.appearance import texture as appearance_texture
from ibvs_gym.envs.core import TaskConfig

#: The textured rectangle, m: larger than the field of view at the desired depth, so the texture fills it.
PLANE_SIZE = (1.2, 0.9)
#: The focal length over the image width: a 60-degree horizontal field of view.
FOCAL_PER_WIDTH = 0.5 / np.tan(np.deg2rad(30.0))
#: The per-row entries of the observation.
ROW = ("x", "y", "x*", "y*", "score", "inlier", "valid")
#: What the observation holds: the front end's correspondences (KeypointServo-v0), or the current and desired
#: images (KeypointServoImages-v0).
OBSERVATIONS = ("correspondences", "images")
#: The scenes: the textured plane, or the textured relief of steps (its tile side and height, m).
SCENES = ("plane", "steps")
STEPS_TILE, STEPS_RELIEF = 0.2, 0.08


@dataclass(frozen=True)
class ViewEpisode:
    """What an episode's images draw besides the poses (``envs.appearance``): the image noise's generator (None
    without noise), the plane's texture (an index into the env's ``texture`` tuple) and the lighting change."""

    noise: np.random.Generator | None = None
    texture: int = 0
    lighting: Lighting | None = None


class KeypointViews:
    """The keypoint envs' camera, renderer, front end and desired views.

    Args:
        config: the env's task configuration (its desired pose T_cd_o, its camera: the images' intrinsics
            and size, at least 64 x 64 and at most 640 x 640).
        detector: the front end's detector ("orb" or "sift").
        max_matches: M, the rows of the observation (in [4, 256]).
        n_features: the keypoints an image keeps.
        image_noise: sigma of the Gaussian gray-level noise of the current image (in [0, 100]).
        observation: "correspondences" or "images" (``OBSERVATIONS``; the images need no front end).
        texture: the plane's texture, a name of ``appearance.TEXTURES`` or a tuple of them (one drawn per episode).
        lighting: the lighting change's level l in [0, 1] (``appearance.Lighting``; 0: none).
        scene: "plane" or "steps" (``SCENES``).
        model: what the front end's RANSAC fits (``features.keypoints.MODELS``).
    """

    def __init__(
        self,
        config: TaskConfig,
        detector: str,
        max_matches: int,
        n_features: int,
        image_noise: float,
        observation: str = "correspondences",
        texture: str | tuple[str, ...] = "camera",
        lighting: float = 0.0,
        scene: str = "plane",
        model: str = "homography",
    ) -> None:
        from ibvs_gym.arm.textured_plane import MujocoPlaneRenderer
        from ibvs_gym.features.keypoints import KeypointFrontEnd

        cam = config.camera
        w = as_int(cam.width, "camera.width", low=64, high=640)
        h = as_int(cam.height, "camera.height", low=64, high=640)
        self.max_matches = as_int(max_matches, "max_matches", low=4, high=256)
        self.image_noise = as_float(image_noise, "image_noise", low=0.0, high=100.0)
        self.lighting = as_float(lighting, "lighting", low=0.0, high=1.0)
        self.textures = texture_names(texture)
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        self.kind = observation
        self.image_size = (w, h)
        self.K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
        f = min(cam.fx, cam.fy)
        T = config.T_cd_o
        #: the plane's depth on the desired camera's optical axis, m: the observation's Z* prior
        self.plane_depth = float((T[:3, 2] @ T[:3, 3]) / T[2, 2])
        first, *more = (appearance_texture(name) for name in self.textures)
        relief = STEPS_RELIEF if check_scene(scene) == "steps" else 0.0
        self.renderer: Any = MujocoPlaneRenderer(self.K, w, h, first, PLANE_SIZE, tuple(more), relief, STEPS_TILE)
        #: the desired view of each texture, uint8 (H, W), with no noise and the desired view's lighting
        self.desired_images = []
        for k in range(len(self.textures)):
            self.renderer.use_texture(k)
            self.desired_images.append(self.renderer.render_gray(T))
        self.desired_image = self.desired_images[0]
        self.front_ends: list[Any] = []
        if observation == "images":
            self.space = spaces.Box(0, 255, (h, w, 2), dtype=np.uint8)
            return
        for img in self.desired_images:
            self.front_ends.append(KeypointFrontEnd(self.K, detector=detector, n_features=n_features, model=model))
            self.front_ends[-1].set_desired(img)
        m = self.max_matches
        bound = max(w, h) / f  # beyond any normalized coordinate of the image
        low = np.concatenate([np.tile([-bound, -bound, -bound, -bound, 0, 0, 0], m), [0.0, 0.0]])
        high = np.concatenate([np.tile([bound, bound, bound, bound, 1, 1, 1], m), [1.0, 10.0]])
        self.space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)

    @property
    def front_end(self) -> Any:
        """The front end matched against the first texture's desired view (None for the images)."""
        return self.front_ends[0] if self.front_ends else None

    def episode(self, episode_rng: np.random.Generator) -> ViewEpisode:
        """An episode's appearance drawn from its generator: the image noise's own generator (seeded from it),
        then the texture and the lighting, each drawn only when the env has more than one texture or a lighting
        level (the other episodes draw what they did before)."""
        noise = None if self.image_noise == 0 else np.random.default_rng(int(episode_rng.integers(2**63)))
        k = int(episode_rng.integers(len(self.textures))) if len(self.textures) > 1 else 0
        light = Lighting.draw(self.lighting, episode_rng) if self.lighting > 0 else None
        return ViewEpisode(noise, k, light)

    def image(self, T_c_o: np.ndarray, episode: ViewEpisode, disc: np.ndarray | None = None) -> np.ndarray:
        """uint8 (H, W): the plane seen from T_c_o with the episode's texture, lighting and image noise, and the
        occluder's ``disc`` (u, v, radius px) painted black."""
        if len(self.textures) > 1:
            self.renderer.use_texture(episode.texture)
        img = self.renderer.render_gray(T_c_o)
        if episode.noise is not None or episode.lighting is not None:
            out = img.astype(np.float64)
            if episode.lighting is not None:
                out = episode.lighting.apply(out, self.K[0, 2], self.K[1, 2])
            if episode.noise is not None:
                out = out + episode.noise.normal(0.0, self.image_noise, out.shape)
            img = np.clip(np.rint(out), 0, 255).astype(np.uint8)
        if disc is not None:
            paint_disc(img, disc[:2], float(disc[2]))
        return img

    def observation(self, T_c_o: np.ndarray, episode: ViewEpisode, disc: np.ndarray | None = None) -> np.ndarray:
        """The observation of the view from T_c_o: the flat correspondences (7 M + 2), or the images (H, W, 2)
        (see the module docstring)."""
        current = self.image(T_c_o, episode, disc)
        if not self.front_ends:
            return np.stack([current, self.desired_images[episode.texture]], axis=-1)
        front_end = self.front_ends[episode.texture]
        p = front_end.padded(front_end.match(current), self.max_matches)
        rows = np.column_stack([p["current"], p["desired"], p["score"], p["inlier"], p["valid"]])
        tail = [float(p["count"]) / self.max_matches, self.plane_depth]
        return np.concatenate([rows.reshape(-1), tail]).astype(np.float32)

    def close(self) -> None:
        self.renderer.close()


def check_scene(scene: object) -> str:
    """``scene`` if it is one of ``SCENES``."""
    if scene not in SCENES:
        raise ValueError(f"scene must be one of {SCENES}, got {scene!r}")
    return str(scene)


__all__ = [
    "FOCAL_PER_WIDTH",
    "OBSERVATIONS",
    "PLANE_SIZE",
    "ROW",
    "SCENES",
    "KeypointViews",
    "ViewEpisode",
    "check_scene",
]
