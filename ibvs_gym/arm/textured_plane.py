"""A textured plane rendered by MuJoCo: the photometric features' images (and binary images of a planar
region, for the image moments) from a MuJoCo camera instead of OpenCV's homography warping.

``MujocoPlaneRenderer`` has ``features.photometric.PlaneRenderer``'s interface and conventions: the
target frame's z_o = 0 plane carries ``texture`` (h, w) on the ``size`` rectangle centred on it, pixel
(j, i) of the texture at X_o = -sx/2 + sx (j + 1/2) / w, Y_o = -sy/2 + sy (i + 1/2) / h, seen from the
camera side z_o < 0; the image's pixel (i, j) is at u = j, v = i (OpenCV's pixel-index convention,
ViSP's). The scene (built with ``mujoco.MjSpec``, nothing read from a file) is a plane geom of that size
on a mocap body and a camera at the world's origin whose OpenCV frame is the world's, so a render puts
the body at T_c_o. The camera's intrinsics are set exactly (``resolution``, ``focal_pixel``,
``sensor_size`` and ``principal_pixel`` = (W/2 - cx - 1/2, H/2 - cy - 1/2): MuJoCo's principal point
is in continuous pixel coordinates, half a pixel from the index convention's). The material is emissive
and the headlight off, so a pixel's gray level is the texture's, filtered by the GPU's trilinear
mipmapping (no aliasing, where the warping needs a texture averaged down first); shadows and
multisampling are off. Outside the rectangle the image is 0 (no skybox).

``tests/test_photometric_mujoco.py`` compares its images with the warping's (mean absolute difference
below 3 gray levels from three poses; half a pixel of principal-point error gives 8) and servoes ViSP's
photometric case on them.
"""

from __future__ import annotations

import numpy as np

from ibvs_gym.arm.scene import _PIXEL_PITCH, _quat, make_renderer, mujoco
from ibvs_gym.features.photometric import VISP_PLANE_SIZE, camera_texture


class MujocoPlaneRenderer:
    """Images (H, W) float64 of a textured plane rendered by MuJoCo (see the module docstring).

    Args:
        K: (3, 3) intrinsics (fx, fy, cx, cy; OpenCV's pixel-index convention).
        width, height: the image size, px (at most 4096).
        texture: (h, w) gray levels in [0, 255] (default ``features.photometric.camera_texture()``).
        size: the rectangle (sx, sy), m (default ViSP's 0.6 x 0.43).
        more_textures: other textures (h, w) the plane may carry instead (``use_texture``), each uploaded once.

    Call ``close()`` to free the OpenGL context (the envs do in their ``close``).
    """

    def __init__(
        self,
        K: np.ndarray,
        width: int,
        height: int,
        texture: np.ndarray | None = None,
        size: tuple[float, float] = VISP_PLANE_SIZE,
        more_textures: tuple[np.ndarray, ...] = (),
    ) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.width, self.height = int(width), int(height)
        if not (1 <= self.width <= 4096 and 1 <= self.height <= 4096):
            raise ValueError(f"width, height must be in [1, 4096], got {width!r}, {height!r}")
        textures = [np.asarray(camera_texture() if texture is None else texture, dtype=np.float64)]
        textures += [np.asarray(t, dtype=np.float64) for t in more_textures]
        for tex in textures:
            if tex.ndim != 2 or min(tex.shape) < 1 or not np.isfinite(tex).all():
                raise ValueError(f"texture must be a finite (h, w) gray image, got shape {tex.shape}")
        sx, sy = (float(v) for v in size)
        if not (sx > 0 and sy > 0):
            raise ValueError(f"size must be two positive lengths, got {size!r}")
        spec = mujoco.MjSpec()
        spec.visual.quality.shadowsize, spec.visual.quality.offsamples = 0, 0
        for name in ("ambient", "diffuse", "specular"):
            setattr(spec.visual.headlight, name, [0.0, 0.0, 0.0])
        spec.visual.global_.offwidth, spec.visual.global_.offheight = self.width, self.height
        for k, tex in enumerate(textures):  # a material each: use_texture switches the plane's (all are uploaded)
            texture_spec = spec.add_texture(
                name=f"texture{k}", type=mujoco.mjtTexture.mjTEXTURE_2D, width=tex.shape[1], height=tex.shape[0],
                nchannel=3,
            )  # fmt: skip
            gray = np.clip(np.rint(tex), 0, 255).astype(np.uint8)
            texture_spec.data = np.repeat(gray[..., None], 3, axis=-1).tobytes()  # row 0 first, as the texture
            material = spec.add_material(name=f"plane{k}", emission=1.0, specular=0.0, shininess=0.0, rgba=[1, 1, 1, 1])
            material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"texture{k}"
            material.texrepeat, material.texuniform = [1.0, 1.0], False  # the texture once over the rectangle
        body = spec.worldbody.add_body(name="target", mocap=True)
        # the plane geom faces its +z: turned by pi about x, it faces the target frame's -z (the camera)
        body.add_geom(
            name="plane",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[sx / 2, sy / 2, 0.01],
            material="plane0",
            quat=[0.0, 1.0, 0.0, 0.0],
            contype=0,
            conaffinity=0,
        )
        # MuJoCo's camera looks along its -z with y up: the OpenCV frame turned by pi about x
        camera = spec.worldbody.add_camera(name="eye", quat=[0.0, 1.0, 0.0, 0.0])
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        camera.resolution = [self.width, self.height]
        camera.sensor_size = [self.width * _PIXEL_PITCH, self.height * _PIXEL_PITCH]
        camera.focal_pixel = [fx, fy]
        camera.principal_pixel = [self.width / 2 - cx - 0.5, self.height / 2 - cy - 0.5]
        self.model = spec.compile()
        self.model.vis.map.znear = 0.001  # m, relative to the extent: a plane a few cm away stays drawn
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)  # the camera's pose (mj_camlight), fixed from now on
        self._renderer: mujoco.Renderer | None = make_renderer(self.model, self.height, self.width)
        self._plane = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "plane")
        self._materials = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_MATERIAL, f"plane{k}") for k in
                           range(len(textures))]  # fmt: skip

    @property
    def n_textures(self) -> int:
        """How many textures the plane can carry (``texture`` and ``more_textures``)."""
        return len(self._materials)

    def use_texture(self, k: int) -> None:
        """Render the plane with texture k from now on (0: ``texture``, 1..: ``more_textures``)."""
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= k < len(self._materials):
            raise ValueError(f"k must be an integer in [0, {len(self._materials)}), got {k!r}")
        self.model.geom_matid[self._plane] = self._materials[int(k)]

    def render(self, T_c_o: np.ndarray) -> np.ndarray:
        """The image (height, width) float64 of the plane seen from T_c_o (4, 4)."""
        return self.render_rgb(T_c_o)[..., 0].astype(np.float64)

    def render_gray(self, T_c_o: np.ndarray) -> np.ndarray:
        """The image (height, width) uint8 of the plane seen from T_c_o (4, 4): ``render``'s gray levels as the
        GPU wrote them, for a front end that reads bytes (no float conversion and back)."""
        return self.render_rgb(T_c_o)[..., 0].copy()

    def render_rgb(self, T_c_o: np.ndarray) -> np.ndarray:
        """The renderer's own (height, width, 3) uint8 image of the plane seen from T_c_o (4, 4)."""
        if self._renderer is None:
            raise RuntimeError("the renderer is closed")
        T = np.asarray(T_c_o, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"T_c_o must be a finite (4, 4) pose, got shape {T.shape}")
        self.data.mocap_pos[0] = T[:3, 3]
        self.data.mocap_quat[0] = _quat(T[:3, :3])
        mujoco.mj_kinematics(self.model, self.data)
        self._renderer.update_scene(self.data, camera=0)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def region_renderer(K: np.ndarray, width: int, height: int, size: tuple[float, float]) -> MujocoPlaneRenderer:
    """A renderer of the binary image of the ``size`` rectangle (white, 255) on black: the region of the
    image moments (``features.moments.image_moments(render(T) > 127, K, order)``)."""
    return MujocoPlaneRenderer(K, width, height, np.full((2, 2), 255.0), size)


__all__ = ["MujocoPlaneRenderer", "region_renderer"]
