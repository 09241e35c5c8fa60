"""The torque-controlled arm with a probe: the scene of the vision-impedance env (``envs.impedance_servo``).

``build_contact_scene`` reads the shipped MJCF (``data/mjcf/ur5e_servo.xml``, as ``arm.scene``) with
``mujoco.MjSpec`` and changes what a contact task needs:

- the joints' integrated-velocity servos become torque motors (``motor``, gear 1) with the UR5e's rated
  torques (150 N m on the base, shoulder and elbow, 28 N m on the wrists) as their control ranges; the
  links' ``gravcomp`` and the joints' viscous damping are removed: gravity, Coriolis and the rest are
  the controller's business (``qfrc_bias``), as on a torque-controlled robot;
- a probe (a light rod of ``PROBE_MASS`` kg ending in a hemisphere) hangs from the flange beside the camera:
  its mount, site ``ft``, carries MuJoCo's force and torque sensors (the flange's six-axis F/T sensor:
  the interaction between the probe and the flange, in the mount's frame), its tip is site ``tool``;
- the plate, moved onto a 0.3 m work block on the table (``T_W_SPOT``), carries a marked spot at the target
  frame's origin and four marker sites at the corners of a square around it (the camera's point features); the
  probe's contacts are with the plate only (its own contact bits), the arm's links still collide with
  everything; the plate is rigid (fixed to the block), or compliant: a pad on a slide joint along the normal
  with a spring of ``stiffness`` N/m and ``damping`` N s/m (MuJoCo's joint stiffness and damping), so that a
  press that moves the surface by p meets a force of stiffness * p exactly. (MuJoCo's soft-contact solref
  would make the surface compliant too, but its stiffness is an acceleration per metre scaled by the
  configuration's effective mass, not a spring constant one can state in N/m.)

Frames: the probe's axis is the flange's z (the camera's optical axis), ``PROBE_OFFSET`` m along the
flange's y (the camera's y, down in the image) and ``PROBE_LENGTH`` m long, so that with the probe on the
spot and perpendicular to the plate the camera looks straight down from ``PROBE_LENGTH - 0.05`` m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibvs_gym._checks import as_float
from ibvs_gym.arm.scene import MJCF_PATH, T_F_C, T_W_O, _quat, mujoco, set_intrinsics
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.geometry import se3

#: Rated joint torques of the UR5e, N m (its data sheet: size-3 joints 150, size-1 joints 28).
TORQUE_LIMITS = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
#: The probe: its mass (kg), its length from the flange to the tip (m), its radius (m) and its offset from
#: the flange's axis along the flange's y (m).
PROBE_MASS = 0.05
PROBE_LENGTH = 0.18
PROBE_RADIUS = 0.004
PROBE_OFFSET = 0.03
#: The tool (the probe's tip) in the flange frame, and in the camera frame.
T_F_TOOL = se3.from_rt(np.eye(3), np.array([0.0, PROBE_OFFSET, PROBE_LENGTH]))
T_C_TOOL = se3.inverse(T_F_C) @ T_F_TOOL
#: The compliant pad's mass, kg (the plate on its spring).
PAD_MASS = 0.2
#: Half the side of the square of markers around the spot, m (the camera's four points).
MARK_HALF_SIDE = 0.02
#: The four marker points in the target frame (z = 0, the plate's top face), m.
MARK_POINTS = MARK_HALF_SIDE * np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
#: The target frame O in the world: the top face of the plate on a 0.3 m work block on the table (the
#: table itself is at the edge of the arm's reach for a camera 0.13 m above it), z into the block.
T_W_SPOT = T_W_O @ se3.from_rt(np.eye(3), np.array([0.0, 0.1, -0.296]))
#: The contact bits: the probe touches the plate (bit 4) and nothing else.
_PROBE_BITS, _PLATE_BITS = 4, 7


@dataclass(frozen=True)
class ContactScene:
    """The compiled scene and the ids the contact plant reads."""

    model: mujoco.MjModel
    camera_site: int
    tool_site: int
    ft_site: int
    probe_body: int
    probe_geom: int
    plate_geom: int
    marker_sites: np.ndarray
    force_adr: int
    torque_adr: int
    external_camera: int


def build_contact_scene(
    camera: PinholeCamera, stiffness: float | None = None, damping: float | None = None
) -> ContactScene:
    """Compile the scene (see the module docstring) for ``camera``'s intrinsics; a compliant pad when
    ``stiffness`` (N/m, in [10, 1e6]) is given, with ``damping`` (N s/m; default critical for the pad's mass)."""
    spec = mujoco.MjSpec.from_file(str(MJCF_PATH))
    for actuator in list(spec.actuators):
        spec.delete(actuator)
    for joint, limit in zip(
        ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"), TORQUE_LIMITS, strict=False
    ):
        spec.joint(joint).damping = [0.0, 0.0, 0.0]
        motor = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        motor.set_to_motor()  # gain 1, no bias, no activation (the MJCF's default class made them servos)
        motor.actlimited, motor.actearly = mujoco.mjtLimited.mjLIMITED_FALSE, False
        motor.ctrlrange, motor.ctrllimited = [-limit, limit], mujoco.mjtLimited.mjLIMITED_TRUE
    for body in spec.bodies:
        body.gravcomp = 0.0
    wrist = spec.body("wrist_3_link")
    flange = spec.site("flange")
    T_l_f = se3.from_rt(np.eye(3), np.asarray(flange.pos, dtype=np.float64))  # the flange in the last link
    T_l_mount = T_l_f @ se3.from_rt(np.eye(3), np.array([0.0, PROBE_OFFSET, 0.0]))
    probe = wrist.add_body(name="probe", pos=T_l_mount[:3, 3], quat=[1.0, 0.0, 0.0, 0.0])
    rod = PROBE_LENGTH - PROBE_RADIUS
    probe.add_geom(
        name="probe", type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0.01, 0, 0, rod], size=[PROBE_RADIUS, 0, 0],
        mass=PROBE_MASS, rgba=[0.8, 0.6, 0.1, 1], contype=_PROBE_BITS, conaffinity=_PROBE_BITS, condim=3,
    )  # fmt: skip
    probe.add_site(name="ft", pos=[0.0, 0.0, 0.0], group=4)
    probe.add_site(name="tool", pos=[0.0, 0.0, PROBE_LENGTH], group=4)
    # the plate, its markers and (compliant) its spring: a body made last, so that the arm's joints are
    # the model's first six degrees of freedom (the motors' order) and the pad's slide joint the seventh
    spec.delete(spec.body("target"))
    target = spec.worldbody.add_body(name="target", pos=T_W_SPOT[:3, 3], quat=_quat(T_W_SPOT[:3, :3]))
    top = float(T_W_SPOT[2, 3]) - 0.004  # the block's top face, under the plate
    spec.worldbody.add_geom(
        name="block", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.2, 0.2, top / 2], pos=[*T_W_SPOT[:2, 3], top / 2],
        rgba=[0.45, 0.45, 0.5, 1], contype=3, conaffinity=3,
    )  # fmt: skip
    target.add_geom(
        name="plate", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.2, 0.2, 0.002], pos=[0.0, 0.0, 0.002],
        rgba=[0.95, 0.95, 0.95, 1], contype=_PLATE_BITS, conaffinity=_PLATE_BITS, mass=PAD_MASS,
    )  # fmt: skip
    if stiffness is not None:
        k = as_float(stiffness, "stiffness", low=10.0, high=1e6, unit="N/m")
        b = 2.0 * np.sqrt(k * PAD_MASS) if damping is None else as_float(damping, "damping", low=0.0, high=1e5)
        target.add_joint(
            name="pad", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 0.0, 1.0], stiffness=[k, 0.0, 0.0],
            damping=[b, 0.0, 0.0], armature=0.0, range=[-0.05, 0.05], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )  # fmt: skip
        target.gravcomp = 1.0  # the pad rests on its spring without sagging
        spec.add_exclude(bodyname1="world", bodyname2="target")  # it slides into the block, not on it
    target.add_site(name="target", pos=[0.0, 0.0, 0.0], group=4)
    target.add_geom(
        name="spot", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.004, 0.0001, 0], pos=[0, 0, -0.0001],
        rgba=[0.9, 0.1, 0.1, 1], contype=0, conaffinity=0,
    )  # fmt: skip
    for i, p in enumerate(MARK_POINTS):
        target.add_site(name=f"marker{i}", pos=p.tolist(), size=[0.002, 0, 0], group=4)
        target.add_geom(
            name=f"marker{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.003, 0.0001, 0],
            pos=[p[0], p[1], -0.0001], rgba=[0.1, 0.1, 0.1, 1], contype=0, conaffinity=0,
        )  # fmt: skip
    spec.add_sensor(name="ft_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft")
    spec.add_sensor(
        name="ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft"
    )
    set_intrinsics(spec.camera("eye"), camera)
    model = spec.compile()

    def ident(kind: mujoco.mjtObj, name: str) -> int:
        return int(mujoco.mj_name2id(model, kind, name))

    site, sensor = mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_SENSOR
    return ContactScene(
        model=model,
        camera_site=ident(site, "camera"),
        tool_site=ident(site, "tool"),
        ft_site=ident(site, "ft"),
        probe_body=ident(mujoco.mjtObj.mjOBJ_BODY, "probe"),
        probe_geom=ident(mujoco.mjtObj.mjOBJ_GEOM, "probe"),
        plate_geom=ident(mujoco.mjtObj.mjOBJ_GEOM, "plate"),
        marker_sites=np.array([ident(site, f"marker{i}") for i in range(len(MARK_POINTS))]),
        force_adr=int(model.sensor_adr[ident(sensor, "ft_force")]),
        torque_adr=int(model.sensor_adr[ident(sensor, "ft_torque")]),
        external_camera=ident(mujoco.mjtObj.mjOBJ_CAMERA, "external"),
    )


__all__ = [
    "MARK_POINTS",
    "PAD_MASS",
    "PROBE_LENGTH",
    "PROBE_MASS",
    "PROBE_OFFSET",
    "TORQUE_LIMITS",
    "T_C_TOOL",
    "T_F_TOOL",
    "T_W_SPOT",
    "ContactScene",
    "build_contact_scene",
]
