"""The arm's inverse kinematics: the joint angles of a camera pose (``solve_ik``, damped Gauss-Newton), and
the joint velocities of a camera twist under the joint ranges and speeds (``MinkIK``, a QP with mink);
``ArmPlant`` (``arm.plant``) uses both, and its own damped least squares (``arm.kernels``) by default."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from ibvs_gym.arm.scene import JOINT_SPEED, JOINTS, Scene, mujoco, site_pose
from ibvs_gym.geometry import se3

#: How far inside its range a joint must stay, rad
LIMIT_MARGIN = 0.01


class IKFailed(ValueError):
    """The camera pose asked for cannot be reached (within the joint limits, without contact)."""


def camera_jacobian(model: mujoco.MjModel, data: mujoco.MjData, site: int, out: np.ndarray) -> None:
    """out (6, nv) = [jacp; jacr] of the site, world frame (positions must be current)."""
    mujoco.mj_jacSite(model, data, out[:3], out[3:], site)


def refresh_kinematics(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """The positions of ``data``'s configuration and what ``mj_jacSite`` needs of them (mj_kinematics, mj_comPos)."""
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)


def solve_ik(
    scene: Scene,
    data: mujoco.MjData,
    T_w_c: np.ndarray,
    q0: np.ndarray,
    iterations: int = 50,
    tol: float = 1e-10,
    site: int | None = None,
) -> np.ndarray:
    """Joint angles that put ``site`` (default: the camera's) at ``T_w_c``, by Gauss-Newton with damping
    from ``q0`` (the branch of q0 is kept: start from the desired configuration).

    Raises:
        IKFailed: if the pose is not reached within ``tol`` (squared twist norm), or the solution is
            out of the joint ranges (with a 0.01 rad margin).
    """
    m = scene.model
    site = scene.camera_site if site is None else site
    J = np.empty((6, m.nv))
    q = np.array(q0, dtype=np.float64)
    n = q.size  # the arm's joints, the model's first (a later joint, as the contact scene's pad, stays put)
    for _ in range(iterations):
        data.qpos[:n] = q
        refresh_kinematics(m, data)
        T = site_pose(data, site)
        err_body = se3.log(se3.inverse(T) @ T_w_c)  # the body twist from the current to the goal pose
        R = T[:3, :3]
        err = np.r_[R @ err_body[:3], R @ err_body[3:]]
        if err_body @ err_body < tol:
            break
        camera_jacobian(m, data, site, J)
        Ja = J[:, :n]
        q = q + Ja.T @ np.linalg.solve(Ja @ Ja.T + 1e-6 * np.eye(6), err)
    else:
        raise IKFailed("the camera pose is out of the arm's reach")
    q = q0 + (q - q0 + np.pi) % (2 * np.pi) - np.pi  # the same pose, each joint within pi of its start
    lo, hi = m.jnt_range[:n, 0] + LIMIT_MARGIN, m.jnt_range[:n, 1] - LIMIT_MARGIN
    if (q < lo).any() or (q > hi).any():
        raise IKFailed("the camera pose needs a joint beyond its range")
    return q


class MinkIK:
    """Differential inverse kinematics with mink (Zakka, github.com/kevinzakka/mink): the joint velocities
    v that move the control site by its twist over one substep h, as the QP

        min_v ||J_log v h - log(T^-1 T exp(xi h))||^2 + mu^2 ||v h||^2
        s.t.  the joint ranges (kept ``margin`` away) and |v_i| <= the joint speed,

    solved by DAQP through qpsolvers. Unconstrained it is the damped least squares of ``ArmPlant`` (to
    first order in h); at a constraint it gives the best twist the arm can make instead of a rescaled
    one, and the arm stops short of its joint ranges instead of ending the episode there.

    In physics mode the joint ranges bound the servos' set points (their activations), not the measured
    joint angles: a servo lags its set point (measured: 0.04-0.07 rad behind at 90 deg/s), so bounding the
    measured angle let the set point run past the range, the joint follow it, and a constant spin end
    10 of 16 large_rotation episodes on joint_limit; a critically damped servo does not overshoot its set
    point, so bounding the set point keeps the joint inside.
    """

    def __init__(self, scene: Scene, h: float, damping: float, margin: float) -> None:
        try:
            import mink
        except ImportError as exc:  # pragma: no cover - the arm extra installs it
            raise ImportError("ik: 'mink' needs the mink package (pip install 'ibvs-gym[arm]')") from exc
        m = scene.model
        self._mink, self.h, self.damping = mink, float(h), float(damping)
        self.site = scene.control_site
        self.configuration = mink.Configuration(m)
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SITE, self.site)
        self.task = mink.FrameTask(name, "site", position_cost=1.0, orientation_cost=1.0)
        self.range_limit = set_point_limit(m, margin)
        self.limits = [self.range_limit, mink.VelocityLimit(m, dict.fromkeys(JOINTS, JOINT_SPEED))]

    def solve(self, d: mujoco.MjData, twist: np.ndarray, set_point: np.ndarray | None = None) -> np.ndarray:
        """v (nv,) for the site's twist (6,) in its own frame at d's configuration; the joint ranges bound
        ``set_point`` (the servos' set points, physics mode) instead of d's joint angles if given."""
        self.configuration.update(d.qpos)
        self.range_limit.set_point = set_point
        target = site_pose(d, self.site) @ se3.exp(np.asarray(twist, dtype=np.float64) * self.h)
        self.task.set_target(self._mink.SE3.from_matrix(target))
        return self._mink.solve_ik(
            self.configuration, [self.task], self.h, solver="daqp", damping=self.damping**2, limits=self.limits
        )


def set_point_limit(model: mujoco.MjModel, margin: float) -> Any:
    """mink's ConfigurationLimit (the joint ranges, ``margin`` away) that bounds its ``set_point`` attribute,
    when one is given, instead of the configuration's joint angles (the class is made here: mink is an
    optional dependency)."""
    import mink

    class SetPointLimit(mink.ConfigurationLimit):  # type: ignore[misc]
        set_point: np.ndarray | None = None

        def compute_qp_inequalities(self, configuration: Any, dt: float) -> Any:
            if self.set_point is None:
                return super().compute_qp_inequalities(configuration, dt)
            # mink's limit reads only the configuration's q
            return super().compute_qp_inequalities(SimpleNamespace(q=self.set_point), dt)

    return SetPointLimit(model, min_distance_from_limits=margin)


__all__ = ["LIMIT_MARGIN", "IKFailed", "MinkIK", "camera_jacobian", "refresh_kinematics", "set_point_limit", "solve_ik"]
