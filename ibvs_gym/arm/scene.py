"""The eye-in-hand MuJoCo scene: the shipped MJCF (``ibvs_gym/data/mjcf/ur5e_servo.xml``), completed for
an env's camera and target.

``build_scene`` reads the MJCF with ``mujoco.MjSpec`` (a file of the package, never code), then

- places the target plate so that the target frame O lies on the table top with its z axis into the
  table: R_w_o has columns (0, -1, 0), (-1, 0, 0), (0, 0, -1), so at the default desired pose
  T_cd_o (0.75 m straight ahead) the camera looks straight down from 0.75 m above the plate, with its
  x axis along the world's -y;
- adds one marker per target point: a disc 0.2 mm thick (1 cm radius; larger for a short focal length,
  ``marker_radius_for``) whose top face holds the point, in a hue of
  its own (``detect.marker_rgb``; red for all beyond 12 markers), and a site at the point (the projected
  features read the sites);
- sets the flange camera's intrinsics exactly from the PinholeCamera: ``resolution`` (W, H),
  ``focal_pixel`` (fx, fy), ``principal_pixel`` = (W/2 - cx, H/2 - cy) and a ``sensor_size`` of
  10 um pixels (MuJoCo needs the three together; its image centre is W/2 in continuous pixel
  coordinates, the convention of ``PinholeCamera``; tests/test_arm.py checks rendered marker centroids
  against the pinhole projection for a centred and an off-centre principal point).

MuJoCo is imported here with ``MUJOCO_GL`` defaulting to ``egl`` (headless); set it to ``osmesa``
before importing ibvs_gym.arm to render in software. ``LP_NUM_THREADS`` defaults to ``0``: Mesa's
software rasterizer (llvmpipe, the renderer of a machine without a GPU) then draws in the calling thread,
which halves the time of the envs' small renders (measured here: 0.7 ms instead of 1.5 ms for a 64x64
frame, the same at 640x480); set it before importing ibvs_gym.arm to choose otherwise. A GPU driver
ignores it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")
try:
    import mujoco  # after MUJOCO_GL, which it reads at import
except ModuleNotFoundError as _exc:
    from ibvs_gym._io import missing_extra

    raise missing_extra(_exc, "arm", "The MuJoCo envs (ArmServo-v0, EyeToHand-v0, ArmServoPixels-v0)") from _exc

from ibvs_gym.arm.detect import MAX_MARKERS, marker_rgb
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.geometry import se3

MJCF_PATH = Path(__file__).resolve().parent.parent / "data" / "mjcf" / "ur5e_servo.xml"

#: The target frame O in the world: on the table top (z = 0.004 m, the plate's top face), z into the table.
T_W_O = np.array([[0.0, -1.0, 0.0, 0.55], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.004], [0.0, 0.0, 0.0, 1.0]])
#: Eye-to-hand: the fixed camera's OpenCV frame in the world, 1.95 m up, 0.55 m in front of the robot,
#: looking straight down (x_c = -y, y_c = -x, as the eye-in-hand camera at its desired pose). At the
#: default desired pose the plate on the flange faces it from 0.75 m below, at (0.55, 0, 1.2); the nominal
#: tier's depths move it between 0.6 and 1.4 m up. (Views along a horizontal axis put the wrist's
#: singularity, wrist_2 = pi, in the middle of the workspace: the flange's axis then lies along wrist_1's.)
T_W_FIXED_CAMERA = np.array([[0.0, -1.0, 0.0, 0.55], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.95], [0, 0, 0, 1.0]])
#: Eye-to-hand: the target frame O in the flange frame: a plate 0.2 m past the flange on a post, turned
#: by pi about x so that z_o points back into the flange (the camera looks along z_o).
T_F_O = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 0.2], [0, 0, 0, 1.0]])
#: The joints, in the order of qpos, and their actuators (same names).
JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
#: Joint speed limit of every UR5e joint, rad/s (the data sheet's 180 deg/s).
JOINT_SPEED = np.pi
#: The hand-eye transform: the OpenCV camera frame in the flange frame (0.05 m along the flange's z).
T_F_C = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0.05], [0, 0, 0, 1.0]])
_PIXEL_PITCH = 1e-5  # m, the sensor size per pixel (any value: MuJoCo uses it with focal_pixel together)


def set_intrinsics(eye: mujoco.MjsCamera, camera: PinholeCamera) -> None:
    """Give an MjSpec camera ``camera``'s exact intrinsics: its resolution, ``focal_pixel`` (fx, fy),
    ``principal_pixel`` (W/2 - cx, H/2 - cy) and a ``sensor_size`` of ``_PIXEL_PITCH`` per pixel."""
    w, h = camera.width, camera.height
    eye.resolution = [w, h]
    eye.sensor_size = [w * _PIXEL_PITCH, h * _PIXEL_PITCH]
    eye.focal_pixel = [camera.fx, camera.fy]
    eye.principal_pixel = [w / 2 - camera.cx, h / 2 - camera.cy]


def gl_backend() -> str:
    """The OpenGL backend MuJoCo's renderers use in this process ("egl", "osmesa", "glfw", ...): the one
    ``MUJOCO_GL`` named when mujoco was first imported."""
    return str(getattr(mujoco, "GLContext", object).__module__).rsplit(".", 1)[-1]


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """``mujoco.Renderer(model, height, width)``, or a RuntimeError that says why there is no offscreen GL
    context and what to do (MuJoCo's own FatalError says "an OpenGL platform library has not been loaded").

    The likely cause is the import order: mujoco imported before ibvs_gym with MUJOCO_GL unset picks GLFW,
    which needs a display; this package sets MUJOCO_GL=egl only if it is imported first.
    """
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as exc:  # mujoco.FatalError, or the GL backend's own error types
        backend = gl_backend()
        if backend == "glfw":
            # MUJOCO_GL says egl (set here, or by the user) but mujoco chose GLFW: it read the variable before
            first = os.environ.get("MUJOCO_GL") != "glfw"
            why = (
                "MuJoCo renders through GLFW, which needs a display: "
                + ("mujoco was imported before ibvs_gym with MUJOCO_GL unset. " if first else "")
                + "Set MUJOCO_GL=egl (or osmesa) in the environment before anything imports mujoco, or import "
                "ibvs_gym first"
            )
        else:
            why = (
                f"MuJoCo could not create its {backend} offscreen context: install libegl1 and libgl1-mesa-dri "
                "(MUJOCO_GL=egl) or libosmesa6 (MUJOCO_GL=osmesa)"
            )
        raise RuntimeError(f"{why} ({type(exc).__name__}: {exc})") from exc


@dataclass(frozen=True)
class Scene:
    """The compiled scene and the ids the plant reads.

    Attributes:
        configuration: "eye_in_hand" (the camera on the flange, the target on the table) or
            "eye_to_hand" (the target on the flange, the camera fixed in the world).
        camera_site: the site of the OpenCV camera frame (on the flange, or fixed).
        control_site: the site whose twist the action commands: the camera (eye-in-hand) or the
            flange (eye-to-hand).
        target_site: the site of the target frame O (on the table, or on the flange).
        eye_camera: the MuJoCo camera of the servo's images.
    """

    model: mujoco.MjModel
    configuration: str
    camera_site: int
    control_site: int
    target_site: int
    flange_site: int
    marker_sites: np.ndarray
    eye_camera: int
    external_camera: int


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q


def site_frame(spec: mujoco.MjSpec, name: str) -> np.ndarray:
    """(4, 4) a site's frame in its body's, from the spec (position and quaternion)."""
    site = spec.site(name)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(site.quat, dtype=np.float64))
    return se3.from_rt(R.reshape(3, 3), np.asarray(site.pos, dtype=np.float64))


def marker_radius_for(camera: PinholeCamera, object_points: np.ndarray) -> float:
    """The markers' radius, m: 1 cm, or 2.5 px at 1 m for a camera of short focal length (a 64x64 image:
    f = 80 px gives 3.1 cm, so that the detector still sees about 20 pixels of each marker), at most a
    quarter of the smallest distance between two points."""
    pts = np.asarray(object_points, dtype=np.float64)
    gaps = np.linalg.norm(pts[:, None, :2] - pts[None, :, :2], axis=-1)[np.triu_indices(len(pts), 1)]
    return min(max(0.01, 2.5 / min(camera.fx, camera.fy)), 0.25 * float(gaps.min()))


def build_scene(
    camera: PinholeCamera,
    object_points: np.ndarray,
    marker_radius: float | None = None,
    configuration: str = "eye_in_hand",
) -> Scene:
    """Compile the scene for ``camera`` (the servo camera's intrinsics and image) and the target's
    ``object_points`` (N, 3) in the target frame, m (planar, z = 0, as the envs' targets). The markers'
    radius, m, is ``marker_radius`` (None: ``marker_radius_for(camera, object_points)``).

    ``configuration="eye_to_hand"`` moves the target to a plate on the flange (``T_F_O``), takes the
    camera off the flange and fixes it in the world (``T_W_FIXED_CAMERA``) under a ceiling mount.
    """
    if configuration not in ("eye_in_hand", "eye_to_hand"):
        raise ValueError(f"configuration must be 'eye_in_hand' or 'eye_to_hand', got {configuration!r}")
    pts = np.asarray(object_points, dtype=np.float64)
    if np.abs(pts[:, 2]).max() > 1e-9:
        raise ValueError("object_points: the arm scene's target is a plate; every point needs z = 0")
    if marker_radius is None:
        marker_radius = marker_radius_for(camera, pts)
    spec = mujoco.MjSpec.from_file(str(MJCF_PATH))
    for actuator in spec.actuators:  # a step's force from its set point at the step's end (see the MJCF)
        actuator.actearly = True
    plate = spec.geom("plate")
    extent = float(np.abs(pts[:, :2]).max()) + 2 * marker_radius
    if configuration == "eye_in_hand":
        target = spec.body("target")
        target.pos = T_W_O[:3, 3]
        target.quat = _quat(T_W_O[:3, :3])
        half = max(0.2, extent)
    else:
        spec.delete(spec.body("target"))
        spec.delete(spec.geom("camera_body"))
        T_l_o = site_frame(spec, "flange") @ T_F_O  # in the last link's frame, where the flange site is
        target = spec.body("wrist_3_link").add_body(name="target", pos=T_l_o[:3, 3], quat=_quat(T_l_o[:3, :3]))
        plate = target.add_geom(
            name="plate", type=mujoco.mjtGeom.mjGEOM_BOX, rgba=[0.95, 0.95, 0.95, 1], mass=0.2, contype=2, conaffinity=2
        )  # the surroundings, not the arm (see the MJCF)
        half = max(0.11, extent)
        world, fixed = spec.worldbody, T_W_FIXED_CAMERA
        spec.delete(spec.camera("eye"))
        spec.delete(spec.site("camera"))
        world.add_camera(name="eye", pos=fixed[:3, 3], quat=_quat(fixed[:3, :3] @ np.diag([1.0, -1.0, -1.0])))
        world.add_site(name="camera", pos=fixed[:3, 3], quat=_quat(fixed[:3, :3]), group=4)
        # the camera's housing, behind its optical centre (visual only)
        world.add_geom(
            name="camera_housing",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.03, 0.03, 0.03],
            pos=fixed[:3, 3] - 0.035 * fixed[:3, 2],
            rgba=[0.1, 0.1, 0.1, 1],
            contype=0,
            conaffinity=0,
        )
    target.add_site(name="target", pos=[0.0, 0.0, 0.0], group=4)
    plate.size = [half, half, 0.002]
    plate.pos = [0.0, 0.0, 0.002]  # behind the marked face (the target frame's z points into the plate)
    # each marker its own hue (the rendered features' detector tells them apart by it), red beyond 12
    colors = marker_rgb(len(pts)) if len(pts) <= MAX_MARKERS else np.tile([1.0, 0.0, 0.0], (len(pts), 1))
    for i, p in enumerate(pts):
        target.add_geom(
            name=f"marker{i}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[marker_radius, 0.0001, 0],
            pos=[p[0], p[1], -0.0001],
            rgba=[*colors[i], 1],
            contype=0,
            conaffinity=0,
        )
        target.add_site(name=f"marker{i}", pos=[p[0], p[1], 0.0], size=[0.002, 0, 0], group=4)  # not drawn
    set_intrinsics(spec.camera("eye"), camera)
    w, h = camera.width, camera.height
    spec.visual.global_.offwidth = max(640, w)
    spec.visual.global_.offheight = max(480, h)
    model = spec.compile()
    site = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)  # noqa: E731
    return Scene(
        model=model,
        configuration=configuration,
        camera_site=site("camera"),
        control_site=site("camera" if configuration == "eye_in_hand" else "flange"),
        target_site=site("target"),
        flange_site=site("flange"),
        marker_sites=np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"marker{i}") for i in range(len(pts))]
        ),
        eye_camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "eye"),
        external_camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "external"),
    )


def site_pose(data: mujoco.MjData, site: int) -> np.ndarray:
    """(4, 4) world pose of a site (positions must be current: mj_kinematics after a step)."""
    return se3.from_rt(data.site_xmat[site].reshape(3, 3), data.site_xpos[site])
