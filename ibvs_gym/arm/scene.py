"""The eye-in-hand MuJoCo scene: the shipped MJCF (``ibvs_gym/data/mjcf/ur5e_servo.xml``), completed for
an env's camera and target.

``build_scene`` reads the MJCF with ``mujoco.MjSpec`` (a file of the package, never code), then

- places the target plate so that the target frame O lies on the table top with its z axis into the
  table: R_w_o has columns (0, -1, 0), (-1, 0, 0), (0, 0, -1), so at the default desired pose
  T_cd_o (0.75 m straight ahead) the camera looks straight down from 0.75 m above the plate, with its
  x axis along the world's -y;
- adds one marker per target point: a red disc 0.2 mm thick whose top face holds the point, and a
  site at the point (the projected features read the sites);
- sets the flange camera's intrinsics exactly from the PinholeCamera: ``resolution`` (W, H),
  ``focal_pixel`` (fx, fy), ``principal_pixel`` = (W/2 - cx, H/2 - cy) and a ``sensor_size`` of
  10 um pixels (MuJoCo needs the three together; its image centre is W/2 in continuous pixel
  coordinates, the convention of ``PinholeCamera``; tests/test_arm.py checks rendered marker centroids
  against the pinhole projection for a centred and an off-centre principal point).

MuJoCo is imported here with ``MUJOCO_GL`` defaulting to ``egl`` (headless); set it to ``osmesa``
before importing ibvs_gym.arm to render in software.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # after MUJOCO_GL, which it reads at import

from ibvs_gym.camera import PinholeCamera
from ibvs_gym.geometry import se3

MJCF_PATH = Path(__file__).resolve().parent.parent / "data" / "mjcf" / "ur5e_servo.xml"

#: The target frame O in the world: on the table top (z = 0.004 m, the plate's top face), z into the table.
T_W_O = np.array([[0.0, -1.0, 0.0, 0.45], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.004], [0.0, 0.0, 0.0, 1.0]])
#: The joints, in the order of qpos, and their actuators (same names).
JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
#: Joint speed limit of every UR5e joint, rad/s (the data sheet's 180 deg/s).
JOINT_SPEED = np.pi
#: The hand-eye transform: the OpenCV camera frame in the flange frame (0.05 m along the flange's z).
T_F_C = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0.05], [0, 0, 0, 1.0]])
_PIXEL_PITCH = 1e-5  # m, the sensor size per pixel (any value: MuJoCo uses it with focal_pixel together)


@dataclass(frozen=True)
class Scene:
    """The compiled scene and the ids the plant reads."""

    model: mujoco.MjModel
    camera_site: int
    flange_site: int
    marker_sites: np.ndarray
    eye_camera: int
    external_camera: int
    T_w_o: np.ndarray


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q


def build_scene(camera: PinholeCamera, object_points: np.ndarray, marker_radius: float = 0.01) -> Scene:
    """Compile the scene for ``camera`` (the flange camera's intrinsics and image) and the target's
    ``object_points`` (N, 3) in the target frame, m (planar, z = 0, as the envs' targets)."""
    pts = np.asarray(object_points, dtype=np.float64)
    if np.abs(pts[:, 2]).max() > 1e-9:
        raise ValueError("object_points: the arm scene's target is a plate; every point needs z = 0")
    spec = mujoco.MjSpec.from_file(str(MJCF_PATH))
    target = spec.body("target")
    target.pos = T_W_O[:3, 3]
    target.quat = _quat(T_W_O[:3, :3])
    plate = spec.geom("plate")
    half = max(0.2, float(np.abs(pts[:, :2]).max()) + 2 * marker_radius)
    plate.size = [half, half, 0.002]
    plate.pos = [0.0, 0.0, 0.002]  # below the top face (the target frame's z points into the table)
    for i, p in enumerate(pts):
        target.add_geom(name=f"marker{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[marker_radius, 0.0001, 0],
                        pos=[p[0], p[1], -0.0001], rgba=[1, 0, 0, 1], contype=0, conaffinity=0)  # fmt: skip
        target.add_site(name=f"marker{i}", pos=[p[0], p[1], 0.0], size=[0.002, 0, 0], group=4)  # not drawn
    eye = spec.camera("eye")
    w, h = camera.width, camera.height
    eye.resolution = [w, h]
    eye.sensor_size = [w * _PIXEL_PITCH, h * _PIXEL_PITCH]
    eye.focal_pixel = [camera.fx, camera.fy]
    eye.principal_pixel = [w / 2 - camera.cx, h / 2 - camera.cy]
    spec.visual.global_.offwidth = max(640, w)
    spec.visual.global_.offheight = max(480, h)
    model = spec.compile()
    return Scene(
        model=model,
        camera_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "camera"),
        flange_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "flange"),
        marker_sites=np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"marker{i}") for i in range(len(pts))]
        ),
        eye_camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "eye"),
        external_camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "external"),
        T_w_o=T_W_O.copy(),
    )


def site_pose(data: mujoco.MjData, site: int) -> np.ndarray:
    """(4, 4) world pose of a site (positions must be current: mj_kinematics after a step)."""
    return se3.from_rt(data.site_xmat[site].reshape(3, 3), data.site_xpos[site])
