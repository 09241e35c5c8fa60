"""The eye-in-hand arm as a plant of the servo envs: the same three methods and state as
``ibvs_gym.plants.camera.KinematicPlant`` (``reset_rows``, ``advance``, ``camera_points``, ``T_c_o``), so the
sensor, the task, the observation and the action carry over unchanged.

An action becomes a joint motion in four steps, per row:

1. the actuator of the kinematic plant: clip to [-1, 1], the latency queue, the acceleration limits,
   scaling by the twist limits: the camera twist (v, w) in the camera frame;
2. rotated into the world, (R_w_c v, R_w_c w), the twist of the camera site (MuJoCo's ``mj_jacSite``
   gives the site's world-frame linear and angular velocity Jacobians, after ``mj_kinematics`` and
   ``mj_comPos`` of the current configuration);
3. joint velocities by damped least squares, qdot = J^T (J J^T + mu^2 I)^-1 xi (Nakamura & Hanafusa,
   1986; mu = ``damping``), scaled by a common factor to the 180 deg/s joint speed limit;
4. integrated over the control period in ``substeps``, the Jacobian re-evaluated at each one (so that a
   constant camera-frame twist is followed as the kinematic plant's exp(twist dt)):
   ``mode="kinematic"`` adds qdot dt / substeps to the joint angles (``mj_kinematics`` only: fast, no
   dynamics); ``mode="physics"`` gives qdot to the joints' integrated-velocity servos (their set points
   ramp along it) and runs ``mj_step`` at the model's 2 ms timestep (the arm's inertia, the servos' lag,
   joint limits and contacts act; ``gravcomp`` on the links stands for the robot's gravity compensation).

Events end the episode through the task's failure reasons: ``joint_limit`` (a joint within 0.01 rad of
its range), ``singular`` (the smallest singular value of the camera Jacobian below ``singular_sv``) and
``collision`` (any contact between the arm, the pedestal, the table and the plate).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ibvs_gym.arm import mujoco_direct
from ibvs_gym.arm.detect import RenderedMarkers
from ibvs_gym.arm.ik import LIMIT_MARGIN, IKFailed, MinkIK, camera_jacobian, refresh_kinematics, solve_ik
from ibvs_gym.arm.kernels import dls_joint_velocities, end_of_step, outside, singular_below, site_pose_in
from ibvs_gym.arm.scene import JOINT_SPEED, T_W_FIXED_CAMERA, T_W_O, Scene, make_renderer, mujoco, site_pose
from ibvs_gym.geometry import relative_poses, se3
from ibvs_gym.plants import REASONS
from ibvs_gym.plants.actuator import actuate

JOINT_LIMIT, SINGULAR, COLLISION = (REASONS.index(r) for r in ("joint_limit", "singular", "collision"))
#: About the joint configuration of the default desired pose, per configuration (elbow up; eye-in-hand
#: with the wrist down, eye-to-hand with the flange towards the fixed camera; the pan within +-pi);
#: ``solve_ik`` refines it for the env's desired pose.
HOME = np.array([2.897, -0.808, 2.013, -2.776, -1.571, -0.245])
HOME_EYE_TO_HAND = np.array([2.897, -1.032, 2.02, -2.558, 1.571, -2.897])


class ArmPlant:
    """B arms (one ``MjData`` each, one model) carrying the camera (see the module docstring).

    Args:
        batch: number of rows B.
        scene: the compiled scene (``build_scene``).
        object_points: (N, 3) target points in the target frame, m.
        limits, dt, action_latency, accel_limits: as ``KinematicPlant``.
        T_cd_o: (4, 4) the target in the desired camera frame: the home configuration is solved for it.
        mode: "physics" (integrated-velocity servos, ``mj_step``) or "kinematic" (joint velocities integrated).
        substeps: Jacobian evaluations per control period (kinematic mode); physics mode runs
            dt / timestep MuJoCo steps and re-solves every dt / substeps.
        damping: mu of the damped least squares.
        singular_sv: smallest singular value of the camera Jacobian below which the episode ends.
        features: "projected" (the marker sites through the pinhole model: the sensor projects the
            points) or "rendered" (``measure``: the markers detected in the eye camera's image,
            ``ibvs_gym.arm.detect``).
        ik: "dls" (the damped least squares above) or "mink" (``MinkIK``: differential IK as a QP
            with the joint ranges and speeds as constraints; needs the ``mink`` package).
    """

    def __init__(
        self,
        batch: int,
        scene: Scene,
        object_points: np.ndarray,
        limits: np.ndarray,
        dt: float,
        action_latency: int,
        accel_limits: np.ndarray,
        T_cd_o: np.ndarray,
        mode: str = "physics",
        substeps: int = 4,
        damping: float = 0.02,
        singular_sv: float = 0.01,
        features: str = "projected",
        ik: str = "dls",
    ) -> None:
        if ik not in ("dls", "mink"):
            raise ValueError(f"ik must be 'dls' or 'mink', got {ik!r}")
        if mode not in ("physics", "kinematic"):
            raise ValueError(f"mode must be 'physics' or 'kinematic', got {mode!r}")
        if features not in ("projected", "rendered"):
            raise ValueError(f"features must be 'projected' or 'rendered', got {features!r}")
        b = int(batch)
        self._all = np.arange(b)
        self._no_hold = np.zeros(b, dtype=np.bool_)
        self.scene = scene
        self.model = m = scene.model
        self.mode = mode
        self.object_points = np.ascontiguousarray(object_points, dtype=np.float64)
        self.limits = np.asarray(limits, dtype=np.float64)
        self.dt = float(dt)
        self.accel_step = np.ascontiguousarray(np.asarray(accel_limits, dtype=np.float64) * self.dt / self.limits)
        self.substeps = int(substeps)
        n_mj = self.dt / m.opt.timestep
        if mode == "physics" and (abs(n_mj - round(n_mj)) > 1e-9 or round(n_mj) % self.substeps):
            raise ValueError(f"dt: {dt} s must be a multiple of {self.substeps} MuJoCo steps of {m.opt.timestep} s")
        self._mj_steps = round(n_mj)
        self.damping = float(damping)
        self.singular_sv = float(singular_sv)
        self.datas = [mujoco.MjData(m) for _ in range(b)]
        # Each row's arrays that the step reads and writes, as views kept from the start: MjData's arrays
        # never move, and each attribute access (d.ctrl, d.site_xmat[site]) builds a new view, which
        # cost more than the numba kernels they feed (``advance``).
        self._views = [
            (
                d,
                d.ctrl,
                d.qpos,
                d.site_xmat[scene.control_site].reshape(3, 3),
                d.site_xmat[scene.camera_site],
                d.site_xpos[scene.camera_site],
                d.site_xmat[scene.target_site],
                d.site_xpos[scene.target_site],
            )
            for d in self.datas
        ]
        #: physics mode: the substeps through mujoco_direct (one compiled call) when it is available;
        #: False: through the bindings (the same states)
        self.direct = True
        self._addresses = tuple(
            np.array(a, dtype=np.uint64)
            for a in (
                [d._address for d in self.datas],
                [v[1].ctypes.data for v in self._views],
                [v[3].ctypes.data for v in self._views],
            )
        )
        self._scratch = mujoco.MjData(m)  # for inverse kinematics, never a row's
        n = self.object_points.shape[0]
        #: the sensor's measurement (ServoCore calls it when set): the markers detected in the rendered images
        self.measure = RenderedMarkers(self.render_eye, b, n) if features == "rendered" else None
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        # As the kinematic plant's, the poses are in each episode's world: the camera's frame at its start.
        # T_start is that frame in MuJoCo's world.
        self.T_start = np.tile(np.eye(4), (b, 1, 1))
        self._T_start_inv = self.T_start.copy()
        self.T_w_c = np.tile(np.eye(4), (b, 1, 1))
        self.T_w_o = np.tile(np.eye(4), (b, 1, 1))
        self.step_count = np.zeros(b, dtype=np.int64)
        self.queue = np.zeros((b, int(action_latency), 6))
        self.prev_action = np.zeros((b, 6))
        self.applied = np.zeros((b, 6))
        self.points_c = np.zeros((b, self.object_points.shape[0], 3))
        #: starts of the tier redrawn because the arm could not take them (since construction)
        self.redraws = 0
        #: per row, a failure reason of the arm (index in REASONS; 0: none) at the last step
        self.failure = np.zeros(b, dtype=np.int64)
        self._J = np.empty((6, m.nv))
        self._reasons = np.array([JOINT_LIMIT, COLLISION, SINGULAR], dtype=np.int64)
        self._qdot = np.empty(m.nv)
        self.ik = ik
        self._mink = MinkIK(scene, self.dt / self.substeps, self.damping, 2 * LIMIT_MARGIN) if ik == "mink" else None
        self._lo = m.jnt_range[:, 0] + LIMIT_MARGIN
        self._hi = m.jnt_range[:, 1] - LIMIT_MARGIN
        self.eye_in_hand = scene.configuration == "eye_in_hand"
        self.q_home = self._ik(
            self._scratch, np.asarray(T_cd_o, dtype=np.float64), HOME if self.eye_in_hand else HOME_EYE_TO_HAND
        )

    def _ik(self, d: mujoco.MjData, T_c_o: np.ndarray, q0: np.ndarray) -> np.ndarray:
        """The joint angles that put the target at T_c_o in the camera frame: the camera site at
        T_w_o T_c_o^-1 (eye-in-hand) or the target site at T_w_cam T_c_o (eye-to-hand)."""
        if self.eye_in_hand:
            return solve_ik(self.scene, d, T_W_O @ se3.inverse(T_c_o), q0)
        return solve_ik(self.scene, d, T_W_FIXED_CAMERA @ T_c_o, q0, site=self.scene.target_site)

    # ------------------------------------------------------------------------------------------
    def start_configuration(self, T_c_o: np.ndarray) -> np.ndarray:
        """The joint angles (6,) of a start with the target at T_c_o in the camera frame (IK from the
        home configuration); raises IKFailed when the arm cannot take it or would touch something there."""
        d = self._scratch
        q = self._ik(d, T_c_o, self.q_home)
        d.qpos[:] = q
        refresh_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        if d.ncon:
            raise IKFailed("the arm would be in contact at that start")
        return q

    def reachable(
        self,
        T_c_o: np.ndarray,
        rngs: list[np.random.Generator],
        explicit: bool,
        draw: Callable[[list[np.random.Generator]], np.ndarray],
    ) -> np.ndarray:
        """The starts T_c_o (k, 4, 4) with each one the arm cannot take redrawn from its row's generator
        (``draw``, the tier's sampler; up to 100 times, counted in ``redraws``).

        Raises:
            ValueError: for an explicit start (``explicit``) the arm cannot take, or a tier whose draws the
                arm cannot take 100 times in a row.
        """
        out = np.array(T_c_o, dtype=np.float64)
        for i in range(out.shape[0]):
            for _ in range(100):
                try:
                    self.start_configuration(out[i])
                    break
                except IKFailed as exc:
                    if explicit:
                        raise ValueError(f"options['T_c_o']: {exc}") from None
                    self.redraws += 1
                    out[i] = draw([rngs[i]])[0]
            else:
                raise ValueError("tier: 100 starts in a row are out of the arm's reach")
        return out

    def reset_rows(
        self, rows: np.ndarray, T_c_o: np.ndarray, motion: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    ) -> None:
        """Start rows at rest in the configurations that give T_c_o (k, 4, 4) (``start_configuration``
        must succeed for each; the env redraws those that fail). The target is fixed to the table."""
        if any(np.any(x != 0) for x in motion):
            raise ValueError("tier: the arm's target is fixed to the table; a moving-target tier does not apply")
        for i, r in enumerate(np.asarray(rows)):
            q = self.start_configuration(T_c_o[i])
            d = self.datas[r]
            mujoco.mj_resetData(self.model, d)
            d.qpos[:] = q
            d.act[:] = q  # the servos' set points
            refresh_kinematics(self.model, d)
            self.T_start[r] = site_pose(d, self.scene.camera_site)
            self._T_start_inv[r] = se3.inverse(self.T_start[r])
            self._poses(r, d)
        self.step_count[rows] = 0
        self.queue[rows] = 0.0
        self.prev_action[rows] = 0.0
        self.applied[rows] = 0.0
        self.failure[rows] = 0

    def _actuate(self, action: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        """The kinematic plant's actuator (clip, latency, acceleration limits), the rows in ``hold`` left as
        they are: the twist (B, 6)."""
        actuate(
            np.ascontiguousarray(action, dtype=np.float64),
            self.queue,
            self.accel_step,
            self.prev_action,
            self.applied,
            self._no_hold if hold is None else np.ascontiguousarray(hold, dtype=np.bool_),
        )
        return self.applied * self.limits

    def joint_velocities(self, d: mujoco.MjData, twist_c: np.ndarray) -> np.ndarray:
        """qdot (nv,) for the twist (6,) of the control site in its own frame (the camera's, or the flange's
        eye-to-hand), at d's current configuration (``kernels.dls_joint_velocities``; the result is a
        buffer of the plant, overwritten by the next call)."""
        if self._mink is not None:
            self._qdot[:] = self._mink.solve(d, twist_c, d.act if self.mode == "physics" else None)
            return self._qdot
        J, site = self._J, self.scene.control_site
        camera_jacobian(self.model, d, site, J)
        dls_joint_velocities(J, d.site_xmat[site].reshape(3, 3), twist_c, self.damping, JOINT_SPEED, self._qdot)
        return self._qdot

    #: ``advance`` can leave rows as they are (``hold``): the vector env holds the arms whose episode ended
    #: under DISABLED autoreset, not simulating them until they are reset (the evaluation's batches run
    #: until their longest episode ends)
    holds = True

    def advance(self, action: np.ndarray, hold: np.ndarray | None = None) -> bool:
        """Apply (B, 6) actions for one dt; False (nothing moved) if one is not finite. ``hold`` (B,) bool:
        rows left as they are (not simulated, their step count kept); the others as without it, bit for bit
        (every row has its own MjData)."""
        if not np.isfinite(action).all():
            return False
        hold = self._no_hold if hold is None else np.asarray(hold, dtype=bool)
        twist = self._actuate(action, hold)
        live = self._all if hold is self._no_hold else np.flatnonzero(~hold)
        if self.mode == "physics" and self._mink is None:
            self._advance_physics(twist, live)
            self.step_count[live] += 1
            return True
        m = self.model
        # The rows step one after the other. Threads over them (MuJoCo releases the GIL in mj_step) were
        # measured slower: 7.8 k -> 6.1 k env-steps/s in physics mode with 2 threads on 64 arms, the
        # Python work of each substep contending for the GIL.
        for r in live.tolist():
            d = self.datas[r]
            if self.mode == "kinematic":
                for _ in range(self.substeps):
                    d.qpos[:] += self.joint_velocities(d, twist[r]) * (self.dt / self.substeps)
                    refresh_kinematics(m, d)
            else:
                per = self._mj_steps // self.substeps
                for _ in range(self.substeps):  # positions are current here (reset and each substep refresh them)
                    d.ctrl[:] = self.joint_velocities(d, twist[r])
                    mujoco.mj_step(m, d, per)
                    refresh_kinematics(m, d)  # mj_step leaves them one step old
            self._poses(r, d)
            self.failure[r] = self._event(d)
        self.step_count[live] += 1
        return True

    def _advance_physics(self, twist: np.ndarray, live: np.ndarray) -> None:
        """``advance``'s physics mode with the damped least squares: the same states as the general loop,
        bit for bit, with less Python between MuJoCo's calls (which was a third of the step:
        ``benchmarks/env_speed.py``'s ratio to the mj_step ceiling): the rows' kept views, MuJoCo's
        functions bound to locals, and the end of a row's step (``_poses`` and ``_event``) in one kernel.
        The positions are current when a step starts (reset and the end of each step refresh them), so
        the first substep runs mj_step; the later ones run mj_step1, the part of mj_step before the
        controls with the positions among it, so that the Jacobian reads them fresh, then mj_step2 with
        the new controls: the positions are computed once a substep, not twice. With ``direct`` (and
        ``mujoco_direct`` available) those substeps run for every row in one compiled call; the bindings'
        loop below is the same operations. ``live``: the rows to step (the others are held)."""
        m, J, jac_p, jac_r = self.model, self._J, self._J[:3], self._J[3:]
        site, damping, per = self.scene.control_site, self.damping, self._mj_steps // self.substeps
        step, step1, step2, jac_site = mujoco.mj_step, mujoco.mj_step1, mujoco.mj_step2, mujoco.mj_jacSite
        collision = mujoco.mj_collision
        lo, hi, sv, reasons, later = self._lo, self._hi, self.singular_sv, self._reasons, range(1, self.substeps)
        direct = self.direct and mujoco_direct.available()
        if direct:  # every row's substeps in one compiled call (mujoco_direct), the same operations
            every = live.size == self._all.size
            mujoco_direct.physics_substeps(
                m._address, *(a if every else a[live] for a in self._addresses),
                np.ascontiguousarray(twist if every else twist[live]), damping, JOINT_SPEED, per, self.substeps,
                site, J,
            )  # fmt: skip
        views = self._views
        for r in live.tolist():
            d, ctrl, q, R_site, cam_xmat, cam_xpos, target_xmat, target_xpos = views[r]
            if not direct:
                tw = twist[r]
                jac_site(m, d, jac_p, jac_r, site)
                dls_joint_velocities(J, R_site, tw, damping, JOINT_SPEED, ctrl)
                step(m, d, per)
                for _ in later:
                    step1(m, d)
                    jac_site(m, d, jac_p, jac_r, site)
                    dls_joint_velocities(J, R_site, tw, damping, JOINT_SPEED, ctrl)
                    step2(m, d)
                    if per > 1:
                        step(m, d, per - 1)
            refresh_kinematics(m, d)  # mj_step leaves the positions one step old
            collision(m, d)
            jac_site(m, d, jac_p, jac_r, site)
            self.failure[r] = end_of_step(
                self._T_start_inv[r],
                cam_xmat,
                cam_xpos,
                target_xmat,
                target_xpos,
                self.T_w_c[r],
                self.T_w_o[r],
                q,
                lo,
                hi,
                d.ncon,
                J,
                sv,
                reasons,
            )

    def _poses(self, r: int, d: mujoco.MjData) -> None:
        """Row r's camera and target poses in its episode's world (the camera's frame at the start)."""
        T_inv = self._T_start_inv[r]
        _, _, _, _, cam_xmat, cam_xpos, target_xmat, target_xpos = self._views[r]
        site_pose_in(T_inv, cam_xmat, cam_xpos, self.T_w_c[r])
        site_pose_in(T_inv, target_xmat, target_xpos, self.T_w_o[r])

    def _event(self, d: mujoco.MjData) -> int:
        """The arm's failure reason at d's (current) configuration, 0 if none."""
        if outside(d.qpos, self._lo, self._hi):
            return JOINT_LIMIT
        mujoco.mj_collision(self.model, d)
        if d.ncon:
            return COLLISION
        camera_jacobian(self.model, d, self.scene.control_site, self._J)
        if singular_below(self._J, self.singular_sv):
            return SINGULAR
        return 0

    def render_eye(self, row: int, width: int | None = None, height: int | None = None) -> np.ndarray:
        """Row's view of the servo camera, (H, W, 3) uint8 (default: the camera's own image size; another
        size keeps its field of view). The renderers are made on first use, in the calling process."""
        m, cam = self.model, self.scene.eye_camera
        w = int(m.cam_resolution[cam][0]) if width is None else int(width)
        h = int(m.cam_resolution[cam][1]) if height is None else int(height)
        renderer = self._renderers.get((w, h))
        if renderer is None:
            renderer = self._renderers[(w, h)] = make_renderer(m, h, w)
        d = self.datas[row]
        mujoco.mj_camlight(m, d)  # the cameras' poses (mj_kinematics leaves them)
        renderer.update_scene(d, camera=cam)
        return renderer.render()

    @property
    def features_found(self) -> np.ndarray:
        """(B,) markers the detector found at the last observation (rendered features; ``arm.detect``)."""
        return self.measure.found.sum(axis=1) if self.measure is not None else np.zeros(len(self.datas), np.int64)

    def close(self) -> None:
        """Release the renderers (their GL contexts)."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    def joint_positions(self) -> np.ndarray:
        """(B, 6) joint angles, rad."""
        return np.array([d.qpos.copy() for d in self.datas])

    def camera_points(self, rows: np.ndarray) -> np.ndarray:
        """The target points in the camera frames, (B, N, 3) (only ``rows`` are brought up to date)."""
        rows = np.asarray(rows)
        T_c_o = relative_poses(self.T_w_c[rows], self.T_w_o[rows])
        self.points_c[rows] = self.object_points @ T_c_o[:, :3, :3].transpose(0, 2, 1) + T_c_o[:, None, :3, 3]
        return self.points_c

    def T_c_o(self) -> np.ndarray:
        """(B, 4, 4) true target poses in the camera frames."""
        return relative_poses(self.T_w_c, self.T_w_o)


__all__ = ["COLLISION", "HOME", "JOINT_LIMIT", "SINGULAR", "ArmPlant", "IKFailed", "solve_ik"]  # IK: arm.ik
