"""What the keypoint envs' images look like besides the pose: the plane's texture, the lighting, an occluder.

Pattern matching is judged where appearance changes (issue 25's tiers): the textures a learner trained on and
others it has not seen, the lighting at the desired view against the lighting now, and something that hides
part of the scene. Each is drawn per episode from the episode's generator, and only when it is asked for (the
default episodes draw nothing more, so they are those of before).

- **Texture**: the plane carries one of scikit-image's data images (shipped in its wheel, nothing downloaded),
  turned gray (``skimage.color.rgb2gray``) and stretched over the rectangle; ``texture`` names one, or a tuple
  of them from which each episode draws one uniformly. The desired image is the plane with that texture.
  ``TRAINING_TEXTURES`` are what the shipped learners trained on (the ``camera`` image alone) and the
  benchmark's ``HELD_OUT_TEXTURES`` none of them saw.
- **Lighting**: the current image's gray levels change as I' = a I + b + g ((u - cx) cos t + (v - cy) sin t) / W
  (a gain, an offset and a linear ramp across the image: the affine-plus-gradient illumination model of the
  photometric servoing literature, Collewet & Marchand 2011's section on lighting variations), drawn per
  episode with ``lighting`` = l in [0, 1]: a ~ U(1 - l/2, 1 + l/2), b ~ U(-40 l, 40 l), g ~ U(0, 80 l) gray
  levels, t ~ U(0, 2 pi); the desired image keeps the lighting it was taken in.
- **Occluder**: PointServo's occluder (``occluder``, a disc of that radius over the image width crossing the
  image on a straight path, ``envs.sensor``), painted black into the current image where the points' sensor
  hides the points under it: the same disc, the same path.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

#: The textures a keypoint env's plane may carry: scikit-image's data images of natural scenes (its loaders).
TEXTURES = ("camera", "astronaut", "coffee", "chelsea", "rocket", "coins", "moon", "motorcycle")
#: What the shipped learners of the keypoint envs trained on.
TRAINING_TEXTURES = ("camera",)
#: The textures no shipped learner saw: the benchmark's unseen-texture tier.
HELD_OUT_TEXTURES = ("astronaut", "coins", "motorcycle")
#: The lighting's largest offset and ramp, gray levels, at lighting = 1.
LIGHT_OFFSET, LIGHT_RAMP = 40.0, 80.0


@lru_cache(maxsize=len(TEXTURES))
def texture(name: str) -> np.ndarray:
    """scikit-image's data image ``name`` (one of TEXTURES) as float64 gray levels (h, w) in [0, 255]."""
    if name not in TEXTURES:
        raise ValueError(f"texture must be one of {TEXTURES}, got {name!r}")
    from skimage import color, data

    img = data.stereo_motorcycle()[0] if name == "motorcycle" else getattr(data, name)()  # type: ignore[no-untyped-call]
    img = np.asarray(img, dtype=np.float64)
    if img.ndim == 3:
        img = color.rgb2gray(img[..., :3] / 255.0) * 255.0  # type: ignore[no-untyped-call]
    out = np.asarray(img, dtype=np.float64)
    out.setflags(write=False)
    return out


def texture_names(value: object) -> tuple[str, ...]:
    """A ``texture`` argument as a tuple of names (one name, or a non-empty tuple or list of them)."""
    names = (value,) if isinstance(value, str) else tuple(value) if isinstance(value, tuple | list) else None
    if not names or not all(isinstance(n, str) and n in TEXTURES for n in names):
        raise ValueError(f"texture must be one of {TEXTURES} or a non-empty tuple of them, got {value!r}")
    return names


@dataclass(frozen=True)
class Lighting:
    """One episode's lighting change (see the module docstring): gain, offset, ramp (gray levels) and its angle."""

    gain: float = 1.0
    offset: float = 0.0
    ramp: float = 0.0
    angle: float = 0.0

    @classmethod
    def draw(cls, level: float, rng: np.random.Generator) -> Lighting:
        a, b, g, t = rng.random(4)
        return cls(1.0 + level * (a - 0.5), LIGHT_OFFSET * level * (2 * b - 1), LIGHT_RAMP * level * g, 2 * np.pi * t)

    def apply(self, image: np.ndarray, cx: float, cy: float) -> np.ndarray:
        """The image (H, W) float64 under this lighting (not clipped)."""
        h, w = image.shape
        u, v = np.arange(w)[None, :] - cx, np.arange(h)[:, None] - cy
        ramp = self.ramp * (u * np.cos(self.angle) + v * np.sin(self.angle)) / w
        return self.gain * image + self.offset + ramp


def paint_disc(image: np.ndarray, centre: np.ndarray, radius: float) -> None:
    """Paint the pixels whose centres lie within ``radius`` of ``centre`` (u, v) black, in place."""
    if radius <= 0:
        return
    h, w = image.shape
    u0, v0 = float(centre[0]), float(centre[1])
    i0, i1 = max(int(np.floor(v0 - radius)), 0), min(int(np.ceil(v0 + radius)) + 1, h)
    j0, j1 = max(int(np.floor(u0 - radius)), 0), min(int(np.ceil(u0 + radius)) + 1, w)
    if i0 >= i1 or j0 >= j1:
        return
    v, u = np.mgrid[i0:i1, j0:j1]
    image[i0:i1, j0:j1][(u - u0) ** 2 + (v - v0) ** 2 < radius * radius] = 0


__all__ = [
    "HELD_OUT_TEXTURES",
    "TEXTURES",
    "TRAINING_TEXTURES",
    "Lighting",
    "paint_disc",
    "texture",
    "texture_names",
]
