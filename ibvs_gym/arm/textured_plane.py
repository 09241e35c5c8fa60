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

With ``relief`` > 0 the rectangle is a textured relief instead of a plane (``steps_mesh``): square tiles of
side ``tile`` (edges at the multiples of ``tile``, cut at the rectangle's border), tile (i, j) at
z_o = relief (-1)^(i + j) (i, j = floor(X_o / tile), floor(Y_o / tile)), so the tiles around the origin are a
checkerboard of steps and ``envs.scenarios.relief_target(relief, tile / 2)``'s corners sit at the centres of the
four tiles around it. The texture keeps its place in (X_o, Y_o) on the tiles' tops; the vertical walls between
two tiles carry the texture too, the band of it across their edge as wide as the wall is high (no smear). Both
sides of each face are drawn. ``tests/test_keypoints.py`` checks its images against a ray cast written there.
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import as_float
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
        relief: the tiles' heights, m (0: a plane; see the module docstring), below 1 m.
        tile: the tiles' side, m (with relief > 0), in (0, the rectangle's shorter side].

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
        relief: float = 0.0,
        tile: float = 0.2,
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
        relief = as_float(relief, "relief", low=0.0, high=1.0, unit="m")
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
        if relief == 0:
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
        else:
            tile = as_float(tile, "tile", low=1e-3, high=min(sx, sy), unit="m")
            vertices, faces, texcoords = steps_mesh((sx, sy), tile, relief)
            mesh = spec.add_mesh(name="steps", inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
            mesh.uservert, mesh.userface = vertices.ravel().tolist(), faces.ravel().tolist()
            mesh.usertexcoord = texcoords.ravel().tolist()
            body.add_geom(name="plane", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="steps", material="plane0",
                          contype=0, conaffinity=0)  # fmt: skip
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


def steps_heights(x: np.ndarray, y: np.ndarray, tile: float, relief: float) -> np.ndarray:
    """z_o (...) of the relief's tile holding (x, y), m: relief (-1)^(floor(x / tile) + floor(y / tile))."""
    parity = np.floor(np.asarray(x) / tile) + np.floor(np.asarray(y) / tile)
    return relief * (1.0 - 2.0 * (parity % 2))


def _edges(half: float, tile: float) -> np.ndarray:
    inner = np.arange(np.ceil(-half / tile), np.floor(half / tile) + 1) * tile
    return np.unique(np.r_[-half, inner[(inner > -half + 1e-9) & (inner < half - 1e-9)], half])


def steps_mesh(size: tuple[float, float], tile: float, relief: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The relief of the module docstring as a mesh in the target frame: (vertices (V, 3) m, faces (F, 3)
    vertex indices, texcoords (V, 2)), each face listed with both windings (drawn from both sides).

    A texture coordinate is ((X_o + sx/2) / sx, (Y_o + sy/2) / sy), the plane geom's own mapping (the same
    image to 3e-4 gray levels at zero relief: checked); a wall's vertex at height z on the edge x = x0 takes
    X_o = x0 + (z - z_mid) (and likewise for an edge y = y0), so the wall shows the texture's band across its
    edge, z_mid the wall's mid-height."""
    sx, sy = size
    xs, ys = _edges(sx / 2, tile), _edges(sy / 2, tile)
    verts: list[list[float]] = []
    tex: list[list[float]] = []
    quads: list[int] = []  # each quad's first vertex

    def quad(corners: list[tuple[float, float, float]], texture_xy: list[tuple[float, float]]) -> None:
        base = len(verts)
        verts.extend([list(c) for c in corners])
        tex.extend([[(u + sx / 2) / sx, (v + sy / 2) / sy] for u, v in texture_xy])
        quads.append(base)

    cx, cy = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
    h = steps_heights(cx[:, None], cy[None, :], tile, relief)  # (nx, ny)
    for i in range(len(cx)):
        for j in range(len(cy)):
            x0, x1, y0, y1, z = xs[i], xs[i + 1], ys[j], ys[j + 1], float(h[i, j])
            quad([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
            if i + 1 < len(cx) and h[i + 1, j] != z:  # the wall on the edge x = x1
                za, zb = z, float(h[i + 1, j])
                m = (za + zb) / 2
                quad([(x1, y0, za), (x1, y1, za), (x1, y1, zb), (x1, y0, zb)],
                     [(x1 + za - m, y0), (x1 + za - m, y1), (x1 + zb - m, y1), (x1 + zb - m, y0)])  # fmt: skip
            if j + 1 < len(cy) and h[i, j + 1] != z:  # the wall on the edge y = y1
                za, zb = z, float(h[i, j + 1])
                m = (za + zb) / 2
                quad([(x0, y1, za), (x1, y1, za), (x1, y1, zb), (x0, y1, zb)],
                     [(x0, y1 + za - m), (x1, y1 + za - m), (x1, y1 + zb - m), (x0, y1 + zb - m)])  # fmt: skip
    faces = [[b, b + 1, b + 2, b, b + 2, b + 3, b, b + 2, b + 1, b, b + 3, b + 2] for b in quads]
    return np.array(verts), np.array(faces).reshape(-1, 3), np.array(tex)


def region_renderer(K: np.ndarray, width: int, height: int, size: tuple[float, float]) -> MujocoPlaneRenderer:
    """A renderer of the binary image of the ``size`` rectangle (white, 255) on black: the region of the
    image moments (``features.moments.image_moments(render(T) > 127, K, order)``)."""
    return MujocoPlaneRenderer(K, width, height, np.full((2, 2), 255.0), size)


__all__ = ["MujocoPlaneRenderer", "region_renderer", "steps_heights", "steps_mesh"]
