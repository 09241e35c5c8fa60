"""B torque-controlled arms with the probe (``arm.contact_scene``) under the Cartesian impedance of
``arm.impedance``: the plant of the vision-impedance env.

A step of dt moves each row's impedance reference by the action's camera twist (the reference is a
frame rigidly attached where the tool would be if it followed the camera's commanded motion: the
camera-frame twist (v, w) becomes the tool's body twist (v + w x t, w), t the tool in the camera frame,
and the reference moves by its exponential every MuJoCo step) and runs dt / 2 ms MuJoCo steps, the
impedance law's torques recomputed at each one from that step's state and the F/T sensor's last reading.
With ``mujoco_direct`` available the steps of every row run in one compiled call, otherwise through the
bindings (``direct = False``: the same operations, the same states bit for bit: tests/test_impedance.py).
"""

from __future__ import annotations

import numpy as np

from ibvs_gym.arm import mujoco_direct
from ibvs_gym.arm.contact_scene import PROBE_MASS, T_C_TOOL, TORQUE_LIMITS, ContactScene
from ibvs_gym.arm.ik import IKFailed, refresh_kinematics, solve_ik
from ibvs_gym.arm.impedance import Impedance, external_wrench, impedance_torque, move_reference
from ibvs_gym.arm.scene import mujoco
from ibvs_gym.geometry import se3


class ContactPlant:
    """B arms (one ``MjData`` each) driven by the impedance law (see the module docstring).

    Args:
        batch: rows B.
        scene: ``build_contact_scene``'s scene.
        impedance: the tool's desired impedance.
        dt: the control period, s (a multiple of the model's 2 ms step).
    """

    def __init__(self, batch: int, scene: ContactScene, impedance: Impedance, dt: float) -> None:
        m = self.model = scene.model
        self.scene = scene
        self.impedance = impedance
        n = dt / m.opt.timestep
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ValueError(f"dt: {dt} s must be a multiple of the model's {m.opt.timestep} s step")
        self.dt, self.substeps = float(dt), round(n)
        self.datas = [mujoco.MjData(m) for _ in range(int(batch))]
        self.gains = np.ascontiguousarray(np.stack(impedance.matrices()))
        self.limits = np.ascontiguousarray(TORQUE_LIMITS, dtype=np.float64)
        self.p_ref = np.zeros((batch, 3))
        self.R_ref = np.tile(np.eye(3), (batch, 1, 1))
        self.steps = np.tile(np.eye(4), (batch, 1, 1))
        self.v_body = np.zeros((batch, 6))
        self.push = np.zeros(batch)
        #: the last estimate of the external wrench on the tool (world frame, at the tool point; force, torque)
        self.wrench = np.zeros((batch, 6))
        #: the largest external force estimate (N) of each row's last step
        self.peak = np.zeros(batch)
        s = scene
        fa, ta = s.force_adr, s.torque_adr
        self._rows = np.array(
            [
                [
                    d._address,
                    d.qvel.ctypes.data,
                    d.qfrc_bias.ctypes.data,
                    d.ctrl.ctypes.data,
                    d.site_xpos[s.tool_site].ctypes.data,
                    d.site_xmat[s.tool_site].ctypes.data,
                    d.site_xpos[s.ft_site].ctypes.data,
                    d.site_xmat[s.ft_site].ctypes.data,
                    d.xipos[s.probe_body].ctypes.data,
                    d.sensordata[fa:].ctypes.data,
                    d.sensordata[ta:].ctypes.data,
                ]
                for d in self.datas
            ],
            dtype=np.uint64,
        )
        #: the steps through ``mujoco_direct`` (one compiled call) when it is available; False: the bindings
        self.direct = True
        self._t_c_tool = T_C_TOOL[:3, 3].copy()
        self._scratch = mujoco.MjData(m)
        self._site_views: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}

    # ------------------------------------------------------------------------------------------
    def configuration_for(self, T_w_c: np.ndarray, q0: np.ndarray) -> np.ndarray:
        """The joint angles (6,) that put the camera at T_w_c (IK from q0); IKFailed when out of reach, beyond a
        joint range or in contact there."""
        d = self._scratch
        q = solve_ik(self.scene, d, T_w_c, q0)  # type: ignore[arg-type]  # duck-typed: model, camera_site
        d.qpos[: q.size] = q
        refresh_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        if d.ncon:
            raise IKFailed("the arm would be in contact at that start")
        return q

    def reset_rows(self, rows: np.ndarray, q: np.ndarray) -> None:
        """Start ``rows`` at rest in the joint angles q (k, 6), the reference at the tool, holding still (the
        torques that balance gravity, so that the sensor's first reading is the probe's weight)."""
        m, s = self.model, self.scene
        for i, r in enumerate(np.asarray(rows).tolist()):
            d = self.datas[r]
            mujoco.mj_resetData(m, d)
            d.qpos[: m.nu] = q[i]
            mujoco.mj_forward(m, d)
            d.ctrl[:] = d.qfrc_bias[: m.nu]
            mujoco.mj_forward(m, d)  # the sensor's reading under those torques
            self.p_ref[r] = d.site_xpos[s.tool_site]
            self.R_ref[r] = d.site_xmat[s.tool_site].reshape(3, 3)
            self._wrench(d, self.wrench[r])
        self.v_body[rows] = 0.0
        self.push[rows] = 0.0
        self.peak[rows] = 0.0

    def _wrench(self, d: mujoco.MjData, out: np.ndarray) -> None:
        s = self.scene
        f_s = d.sensordata[s.force_adr : s.force_adr + 3].copy()
        t_s = d.sensordata[s.torque_adr : s.torque_adr + 3].copy()
        R_ft = d.site_xmat[s.ft_site].reshape(3, 3).copy()
        external_wrench(
            f_s, t_s, R_ft, d.site_xpos[s.ft_site].copy(), d.xipos[s.probe_body].copy(),
            d.site_xpos[s.tool_site].copy(), PROBE_MASS, out,
        )  # fmt: skip

    def advance(self, twist_c: np.ndarray, push: np.ndarray, rows: np.ndarray | None = None) -> None:
        """One dt of every row in ``rows`` (default all): the reference moves by the camera twist (B, 6) (in the
        reference's camera frame, m/s and rad/s), the tool pushes ``push`` (B,) N along the reference's axis."""
        rows = np.arange(len(self.datas)) if rows is None else np.asarray(rows)
        v, w = twist_c[rows, :3], twist_c[rows, 3:]
        body = np.concatenate([v + np.cross(w, self._t_c_tool), w], axis=1)  # the tool's body twist
        h = self.model.opt.timestep
        self.v_body[rows] = body
        self.steps[rows] = se3.exp(body * h)
        self.push[rows] = push[rows]
        if self.direct and mujoco_direct.available():
            sub = np.ascontiguousarray
            p_ref, R_ref, wrench, peak = (sub(a[rows]) for a in (self.p_ref, self.R_ref, self.wrench, self.peak))
            mujoco_direct.contact_substeps(
                self.model._address, sub(self._rows[rows]), p_ref, R_ref, sub(self.steps[rows]),
                sub(self.v_body[rows]), sub(self.push[rows]), self.gains, self.limits, PROBE_MASS, self.model.nv,
                self.substeps, self.scene.tool_site, self.scene.probe_body, wrench, peak,
            )  # fmt: skip
            self.p_ref[rows], self.R_ref[rows], self.wrench[rows], self.peak[rows] = p_ref, R_ref, wrench, peak
        else:
            for r in rows.tolist():
                self._step_through_bindings(r)

    def _step_through_bindings(self, r: int) -> None:
        """Row r's MuJoCo steps of one dt through the bindings (``mujoco_direct.contact_substeps``'s operations)."""
        m, s, d = self.model, self.scene, self.datas[r]
        nv = m.nv
        J, Jd, X, tau = np.empty((6, nv)), np.empty((6, nv)), np.empty((6, nv)), np.empty(m.nu)
        h_e, v_ref = np.empty(6), np.empty(6)
        M, D, K = self.gains
        top = 0.0
        for _ in range(self.substeps):
            mujoco.mj_step1(m, d)
            p, R = d.site_xpos[s.tool_site].copy(), d.site_xmat[s.tool_site].reshape(3, 3).copy()
            mujoco.mj_jacSite(m, d, J[:3], J[3:], s.tool_site)
            mujoco.mj_jacDot(m, d, Jd[:3], Jd[3:], p, s.probe_body)
            mujoco.mj_solveM(m, d, X, J)
            self._wrench(d, h_e)
            Rr = self.R_ref[r]
            v_ref[:3], v_ref[3:] = Rr @ self.v_body[r, :3], Rr @ self.v_body[r, 3:]
            impedance_torque(
                J, X, Jd @ d.qvel, d.qvel.copy(), d.qfrc_bias.copy(), p, R, self.p_ref[r], Rr, v_ref, h_e,
                float(self.push[r]), M, D, K, self.limits, tau,
            )  # fmt: skip
            d.ctrl[:] = tau
            mujoco.mj_step2(m, d)
            move_reference(self.p_ref[r], self.R_ref[r], self.steps[r])
            top = max(top, float(np.linalg.norm(h_e[:3])))
        mujoco.mj_kinematics(m, d)
        self._wrench(d, self.wrench[r])
        self.peak[r] = max(top, float(np.linalg.norm(self.wrench[r, :3])))

    # ------------------------------------------------------------------------------------------
    def site_poses(self, rows: np.ndarray, site: int) -> tuple[np.ndarray, np.ndarray]:
        """(R (k, 3, 3), p (k, 3)): the world poses of a site of ``rows`` (as the last step left them), from
        views of each row's arrays kept from the first call (an attribute access builds a new view)."""
        views = self._site_views.get(site)
        if views is None:
            views = self._site_views[site] = [(d.site_xmat[site].reshape(3, 3), d.site_xpos[site]) for d in self.datas]
        picked = [views[r] for r in np.asarray(rows).tolist()]
        return np.array([v[0] for v in picked]), np.array([v[1] for v in picked])

    def contact_force(self, r: int) -> tuple[np.ndarray, bool]:
        """Row r's true force of the plate on the probe (3,) world frame, N, summed over their contacts
        (``mj_contactForce``), and whether any other pair (an arm link) is in contact."""
        m, s, d = self.model, self.scene, self.datas[r]
        total, other = np.zeros(3), False
        f6 = np.empty(6)
        for i in range(d.ncon):
            c = d.contact[i]
            pair = {int(c.geom1), int(c.geom2)}
            if pair != {s.probe_geom, s.plate_geom}:
                other = True
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            f = c.frame.reshape(3, 3).T @ f6[:3]  # the contact frame's rows are its axes, the normal first
            total += f if int(c.geom2) == s.probe_geom else -f  # the force on geom2 (MuJoCo: geom1 on geom2)
        return total, other


__all__ = ["ContactPlant"]
