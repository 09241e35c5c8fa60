"""The physics substeps of every arm in one compiled call to MuJoCo's C library, without the Python
bindings between the calls (``ArmPlant._advance_physics``).

Why by hand: a physics step of one arm is about 18 calls through the bindings (mj_step1, mj_jacSite, the
damped least squares, mj_step2, mj_step per substep), and each costs about a microsecond of Python around
MuJoCo's work; ``benchmarks/env_speed.py`` measured the step at 0.77 of the raw mj_step ceiling through
them, 0.81-0.84 from here (the same states, bit for bit: ``tests/test_arm.py``). The functions come from the
``libmujoco`` the bindings load (the same library, so the same error and warning handlers), called with
the addresses of the bindings' ``MjModel`` and ``MjData`` (their ``_address``) and of their arrays.

What it gives up: the bindings turn a MuJoCo error into a Python exception by a jump set around each call
they make, which a call from here does not have, so an error inside would end the process. MuJoCo raises
errors on bad models and on arena overflow, not on a step of a valid one: the arm's model is checked when
it loads, and its steps use about 1 kB of its 13 MB arena (``tests/test_arm.py`` holds the margin under
collisions and joint limits). ``available()`` is False, and the plant takes the bindings' path, when the
library cannot be found.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os

import numba as nb
import numpy as np

from ibvs_gym.arm.impedance import external_wrench, impedance_torque, move_reference
from ibvs_gym.arm.kernels import dls_joint_velocities
from ibvs_gym.arm.scene import mujoco

_U = ctypes.c_size_t


def _library() -> tuple[ctypes.CDLL, ctypes.CDLL] | None:
    """(libmujoco as the bindings load it, the C library for memcpy), or None."""
    found = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    if not found:
        return None
    try:
        return ctypes.CDLL(found[0]), ctypes.CDLL(None)
    except OSError:
        return None


def _bind(lib: ctypes.CDLL, name: str, args: list, restype: object = None) -> ctypes._CFuncPtr:  # type: ignore[name-defined]
    f = getattr(lib, name)
    f.argtypes, f.restype = args, restype
    return f


_LIBS = _library()
if _LIBS is not None:
    _mj, _c = _LIBS
    mj_step = _bind(_mj, "mj_step", [_U, _U])
    mj_step1 = _bind(_mj, "mj_step1", [_U, _U])
    mj_step2 = _bind(_mj, "mj_step2", [_U, _U])
    mj_jac_site = _bind(_mj, "mj_jacSite", [_U, _U, _U, _U, ctypes.c_int])
    memcpy = _bind(_c, "memcpy", [_U, _U, _U], _U)


def available() -> bool:
    """Whether the direct calls can be made (libmujoco found next to the bindings)."""
    return _LIBS is not None


if _LIBS is not None:
    # not the package's njit: ctypes functions are globals the cache cannot key on, and the GIL is kept
    # (a MuJoCo warning handler may call into Python)
    @nb.njit(cache=False, nogil=False, error_model="numpy")
    def physics_substeps(
        model: int,
        datas: np.ndarray,
        ctrls: np.ndarray,
        site_xmats: np.ndarray,
        twist: np.ndarray,
        damping: float,
        speed: float,
        per: int,
        substeps: int,
        site: int,
        J: np.ndarray,
    ) -> None:
        """Each row's substeps (``ArmPlant._advance_physics``): the first at the positions the last step
        left (mj_step), the later ones mj_step1, the Jacobian and the controls, then mj_step2 and the
        rest of the substep's steps. datas, ctrls, site_xmats: (B,) addresses of each row's MjData, its
        ``ctrl`` (nv,) and its control site's ``site_xmat`` (9,); twist (B, 6); J (6, nv) a buffer."""
        nv = J.shape[1]
        R = np.empty((3, 3))
        qdot = np.empty(nv)
        jac_p = J.ctypes.data
        jac_r = jac_p + 3 * nv * 8
        for r in range(datas.shape[0]):
            d = datas[r]
            for k in range(substeps):
                if k:
                    mj_step1(model, d)
                mj_jac_site(model, d, jac_p, jac_r, site)
                memcpy(R.ctypes.data, site_xmats[r], 72)
                dls_joint_velocities(J, R, twist[r], damping, speed, qdot)
                memcpy(ctrls[r], qdot.ctypes.data, nv * 8)
                if k:
                    mj_step2(model, d)
                    for _ in range(per - 1):
                        mj_step(model, d)
                else:
                    for _ in range(per):
                        mj_step(model, d)


if _LIBS is not None:
    mj_jac_dot = _bind(_mj, "mj_jacDot", [_U, _U, _U, _U, _U, ctypes.c_int])
    mj_solve_m = _bind(_mj, "mj_solveM", [_U, _U, _U, _U, ctypes.c_int])
    mj_kinematics = _bind(_mj, "mj_kinematics", [_U, _U])

    @nb.njit(cache=False, nogil=False, error_model="numpy")
    def read_row(
        a: np.ndarray, qvel: np.ndarray, bias: np.ndarray, p: np.ndarray, R: np.ndarray, p_ft: np.ndarray,
        R_ft: np.ndarray, p_com: np.ndarray, f_s: np.ndarray, t_s: np.ndarray,
    ) -> None:  # fmt: skip
        """Copy what the impedance law reads of one row (``contact_substeps``' addresses ``a``) into the buffers:
        qvel and qfrc_bias (nv,), the tool site's position and frame, the mount's, the probe's centre of mass,
        the sensor's force and torque."""
        memcpy(qvel.ctypes.data, a[1], qvel.size * 8)
        memcpy(bias.ctypes.data, a[2], bias.size * 8)
        memcpy(p.ctypes.data, a[4], 24)
        memcpy(R.ctypes.data, a[5], 72)
        memcpy(p_ft.ctypes.data, a[6], 24)
        memcpy(R_ft.ctypes.data, a[7], 72)
        memcpy(p_com.ctypes.data, a[8], 24)
        memcpy(f_s.ctypes.data, a[9], 24)
        memcpy(t_s.ctypes.data, a[10], 24)

    @nb.njit(cache=False, nogil=False, error_model="numpy")
    def contact_substeps(
        model: int,
        rows: np.ndarray,
        p_ref: np.ndarray,
        R_ref: np.ndarray,
        steps: np.ndarray,
        v_body: np.ndarray,
        push: np.ndarray,
        gains: np.ndarray,
        limits: np.ndarray,
        probe_mass: float,
        nv: int,
        substeps: int,
        tool_site: int,
        probe_body: int,
        wrench: np.ndarray,
        peak: np.ndarray,
    ) -> None:
        """``arm.contact_plant.ContactPlant.advance``'s MuJoCo steps for every row, in one compiled call: the
        same operations as its bindings' loop (``step_through_bindings``). rows (B, 11) the addresses of each
        row's MjData, qvel, qfrc_bias, ctrl, the tool site's xpos and xmat, the mount site's xpos and xmat,
        the probe's xipos, its force and torque sensordata; gains (3, 6) the diagonals
        M, D, K; wrench (B, 6) and peak (B,) written (the last estimate of the external wrench and the
        largest force of the step); nv the model's degrees of freedom (the arm's nu first)."""
        nu = limits.shape[0]
        J = np.empty((6, nv))
        Jd = np.empty((6, nv))
        X = np.empty((6, nv))
        qvel = np.empty(nv)
        bias = np.empty(nv)
        tau = np.empty(nu)
        p, R = np.empty(3), np.empty((3, 3))
        p_ft, R_ft, p_com = np.empty(3), np.empty((3, 3)), np.empty(3)
        f_s, t_s = np.empty(3), np.empty(3)
        h_e, v_ref = np.empty(6), np.empty(6)
        M, D, K = gains[0], gains[1], gains[2]
        for b in range(rows.shape[0]):
            a = rows[b]
            d = a[0]
            top = 0.0
            for _ in range(substeps):
                mj_step1(model, d)
                read_row(a, qvel, bias, p, R, p_ft, R_ft, p_com, f_s, t_s)
                mj_jac_site(model, d, J.ctypes.data, J.ctypes.data + 3 * nv * 8, tool_site)
                mj_jac_dot(model, d, Jd.ctypes.data, Jd.ctypes.data + 3 * nv * 8, a[4], probe_body)
                mj_solve_m(model, d, X.ctypes.data, J.ctypes.data, 6)
                external_wrench(f_s, t_s, R_ft, p_ft, p_com, p, probe_mass, h_e)
                Rr = R_ref[b]
                v_ref[:3] = Rr @ v_body[b, :3]
                v_ref[3:] = Rr @ v_body[b, 3:]
                impedance_torque(
                    J, X, Jd @ qvel, qvel, bias, p, R, p_ref[b], Rr, v_ref, h_e, push[b], M, D, K, limits, tau
                )
                memcpy(a[3], tau.ctypes.data, nu * 8)
                mj_step2(model, d)
                move_reference(p_ref[b], R_ref[b], steps[b])
                top = max(top, math.sqrt(h_e[0] ** 2 + h_e[1] ** 2 + h_e[2] ** 2))
            mj_kinematics(model, d)
            read_row(a, qvel, bias, p, R, p_ft, R_ft, p_com, f_s, t_s)
            external_wrench(f_s, t_s, R_ft, p_ft, p_com, p, probe_mass, wrench[b])
            peak[b] = max(top, math.sqrt(wrench[b, 0] ** 2 + wrench[b, 1] ** 2 + wrench[b, 2] ** 2))
