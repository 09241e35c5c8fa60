"""ImpedanceServo-v0's task (``envs.impedance_servo`` has the envs and the documentation): the observation's
layout, the tiers, the checked arguments and ``ImpedanceCore``, B episodes of the plant, the features and
the endings that the single and the vector env share."""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ibvs_gym._checks import as_float
from ibvs_gym.arm.kernels import outside  # numba only: no MuJoCo import
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.geometry import se3, so3

#: The failure reasons of ``info["failure_reason"]`` ("" while running or on success).
REASONS = ("", "force_limit", "contact_lost", "joint_limit", "collision", "out_of_view")
#: Steps without contact, after the first contact, that end the episode (0.1 s at dt = 0.02 s).
LOST_STEPS = 5
#: The normal force above which the probe counts as in contact, N.
CONTACT_FORCE = 0.5
#: The reward's per-step cost: three terms, each saturating in [0, 1) as x / (x + scale), the pixel error (scale 10
#: px), the force error once touched (1 N; 1 before the first contact) and the tip's lateral error (2 mm), their mean
#: times STEP_COST. Bounded so that a whole 400-step episode costs at most 12, below the failure penalty's default
#: (20): ending an episode on purpose never pays (with an unbounded cost PPO learned to touch and lose contact,
#: measured).
REWARD_SCALES = (10.0, 1.0, 0.002)
STEP_COST = 0.03
#: The observation's size: 7 n for n = 4 points, the action (7), the wrench (6), the desired force (1).
N_POINTS = 4
OBS_DIM = 7 * N_POINTS + 7 + 6 + 1
#: Where each block starts in the observation.
XY, XY_STAR, Z, Z_STAR, VISIBLE, PREV_ACTION, WRENCH, DESIRED_FORCE = 0, 8, 16, 20, 24, 28, 35, 41


@dataclass(frozen=True)
class ImpedanceTier:
    """A tier: the plate (rigid, or a compliant pad of ``stiffness`` N/m), the points' pixel noise (sigma, px),
    the force sensor's noise (sigma, N; the torque's is 0.01 m times it)."""

    stiffness: float | None = None
    pixel_noise: float = 0.0
    force_noise: float = 0.0


TIERS = {
    "nominal": ImpedanceTier(),
    "noisy": ImpedanceTier(pixel_noise=0.5, force_noise=0.3),
    "compliant": ImpedanceTier(stiffness=2000.0),
    "compliant_noisy": ImpedanceTier(stiffness=2000.0, pixel_noise=0.5, force_noise=0.3),
}
#: The starts: the tip's height above the spot (m), its lateral offset (m, each axis), the rotation about the
#: probe's axis (rad) and the tilts about the other two (rad), each drawn uniformly in [-x, x] ([lo, hi]).
START_HEIGHT = (0.03, 0.08)
START_OFFSET = 0.02
START_ROTATION = 0.3
START_TILT = 0.05
DEFAULT_CAMERA = PinholeCamera(fx=200.0, fy=200.0, cx=160.0, cy=120.0, width=320, height=240)


class ImpedanceCore:
    """B episodes of the task (see the module docstring): the plant, the features, the endings."""

    def __init__(self, batch: int, options: dict[str, Any]) -> None:
        from ibvs_gym.arm.contact_plant import ContactPlant
        from ibvs_gym.arm.contact_scene import MARK_POINTS, T_C_TOOL, T_W_SPOT, build_contact_scene
        from ibvs_gym.arm.ik import LIMIT_MARGIN
        from ibvs_gym.arm.plant import HOME

        o = options
        self.tier = TIERS[o["tier"]]
        self.camera: PinholeCamera = o["camera"]
        cam = self.camera
        self.scene = build_contact_scene(self.camera, self.tier.stiffness)
        self.plant = ContactPlant(batch, self.scene, o["impedance"], o["dt"])
        self.o = o
        self.points = MARK_POINTS
        self.T_c_tool = T_C_TOOL
        self.T_w_spot = T_W_SPOT
        self.q_star = self.plant.configuration_for(
            T_W_SPOT @ se3.from_rt(np.eye(3), np.array([0.0, 0.0, -0.002])) @ se3.inverse(T_C_TOOL), HOME
        )  # 2 mm above the contact pose: the arm's configuration branch for every start
        # at the desired pose the tool's frame is the spot's, so the spot is at T_C_TOOL in the camera frame
        P = MARK_POINTS @ T_C_TOOL[:3, :3].T + T_C_TOOL[:3, 3]
        self.xy_star, self.z_star = P[:, :2] / P[:, 2:], P[:, 2].copy()
        self._uv_star = np.c_[cam.fx * self.xy_star[:, 0] + cam.cx, cam.fy * self.xy_star[:, 1] + cam.cy]
        self.limits = np.r_[[o["max_linear"]] * 3, [o["max_angular"]] * 3]
        self.obs = np.zeros((batch, OBS_DIM), dtype=np.float32)
        self._obs_lo, self._obs_hi = observation_bounds()
        self.prev_action = np.zeros((batch, 7))
        self.reward = np.zeros(batch)
        self.terminated = np.zeros(batch, dtype=bool)
        self.success = np.zeros(batch, dtype=bool)
        self.reason = np.zeros(batch, dtype=np.int64)
        self.touched = np.zeros(batch, dtype=bool)
        self.since_contact = np.zeros(batch, dtype=np.int64)
        self.held = np.zeros(batch, dtype=np.int64)
        self.steps = np.zeros(batch, dtype=np.int64)
        self.first_contact = np.full(batch, -1, dtype=np.int64)
        self.normal_force = np.zeros(batch)
        self.peak_force = np.zeros(batch)
        self.lateral_error = np.zeros(batch)
        self.pixel_error = np.zeros(batch)
        self.contact = np.zeros(batch, dtype=bool)
        self._noise_rngs: list[np.random.Generator] = [np.random.default_rng(0) for _ in range(batch)]
        self._hold_steps = max(1, round(o["hold_time"] / o["dt"]))
        arm = self.scene.model.jnt_range[: self.scene.model.nu]  # the arm's joints (the pad's slide is later)
        self._lo, self._hi = arm[:, 0] + LIMIT_MARGIN, arm[:, 1] - LIMIT_MARGIN

    def start_pose(self, rng: np.random.Generator) -> np.ndarray:
        """A start's camera pose in the world (4, 4), drawn from ``rng`` (see ``START_*``)."""
        h = rng.uniform(*START_HEIGHT)
        dx, dy = rng.uniform(-START_OFFSET, START_OFFSET, 2)
        w = np.r_[rng.uniform(-START_TILT, START_TILT, 2), rng.uniform(-START_ROTATION, START_ROTATION)]
        T_o_tool = se3.from_rt(so3.exp(w), np.array([dx, dy, -h]))
        return self.T_w_spot @ T_o_tool @ se3.inverse(self.T_c_tool)

    def reset_rows(self, rows: np.ndarray, rngs: list[np.random.Generator]) -> None:
        from ibvs_gym.arm.ik import IKFailed

        qs = np.empty((rows.size, 6))
        for i, rng in enumerate(rngs):
            for _ in range(100):
                try:
                    qs[i] = self.plant.configuration_for(self.start_pose(rng), self.q_star)
                    break
                except IKFailed:
                    continue
            else:  # pragma: no cover - the starts are well inside the arm's reach
                raise RuntimeError("100 starts in a row out of the arm's reach")
            self._noise_rngs[int(rows[i])] = np.random.default_rng(rng.integers(2**63))
        self.plant.reset_rows(rows, qs)
        for name in ("prev_action", "reward", "normal_force", "peak_force"):
            getattr(self, name)[rows] = 0.0
        for name in ("terminated", "success", "touched", "contact"):
            getattr(self, name)[rows] = False
        self.reason[rows] = 0
        self.since_contact[rows] = 0
        self.held[rows] = 0
        self.steps[rows] = 0
        self.first_contact[rows] = -1
        self._observe(rows)

    def step(self, action: np.ndarray, live: np.ndarray) -> None:
        """Apply (B, 7) actions to the ``live`` rows (the others are held as they are)."""
        a = np.clip(action, -1.0, 1.0)
        twist = a[:, :6] * self.limits
        push = (a[:, 6] + 1.0) / 2.0 * self.o["max_push"]
        self.plant.advance(twist, push, live)
        self.prev_action[live] = a[live]
        self.steps[live] += 1
        self._observe(live)
        self._evaluate(live, a)

    def _observe(self, rows: np.ndarray) -> None:
        """The observation, the pixel error, the normal force and the tip's lateral error of ``rows``."""
        s, cam, pl, t = self.scene, self.camera, self.plant, self.tier
        R_wc, p_wc = pl.site_poses(rows, s.camera_site)
        R_wt, p_wt = pl.site_poses(rows, s.tool_site)
        R_wo, p_wo = self.T_w_spot[:3, :3], self.T_w_spot[:3, 3]
        R_co = R_wc.transpose(0, 2, 1) @ R_wo  # the spot's frame in each camera's
        t_co = np.einsum("kji,kj->ki", R_wc, p_wo - p_wc)
        P = self.points @ R_co.transpose(0, 2, 1) + t_co[:, None, :]  # (k, 4, 3)
        Zs = np.maximum(P[..., 2], 1e-3)
        true_uv = np.stack([cam.fx * P[..., 0] / Zs + cam.cx, cam.fy * P[..., 1] / Zs + cam.cy], axis=-1)
        uv = true_uv.copy()
        h = pl.wrench[rows]
        wrench = np.concatenate(
            [np.einsum("kji,kj->ki", R_wt, h[:, :3]), np.einsum("kji,kj->ki", R_wt, h[:, 3:])], axis=1
        )  # in the tool's frame
        self.normal_force[rows] = -wrench[:, 2]  # the plate pushes the tool back along its -z
        if t.pixel_noise > 0 or t.force_noise > 0:
            scale = t.force_noise * np.r_[1.0, 1.0, 1.0, 0.01, 0.01, 0.01]
            for i, r in enumerate(rows.tolist()):
                rng = self._noise_rngs[r]
                uv[i] += rng.normal(0.0, t.pixel_noise, (N_POINTS, 2)) if t.pixel_noise > 0 else 0.0
                wrench[i] += rng.normal(0.0, 1.0, 6) * scale if t.force_noise > 0 else 0.0
        visible = (P[..., 2] > 1e-3) & cam.in_view(true_uv)
        xy = np.stack([(uv[..., 0] - cam.cx) / cam.fx, (uv[..., 1] - cam.cy) / cam.fy], axis=-1)
        self.pixel_error[rows] = np.linalg.norm(true_uv - self._uv_star, axis=-1).mean(axis=1)
        o = self.obs
        o[rows, XY:XY_STAR] = np.where(visible[..., None], xy, 0.0).reshape(-1, 2 * N_POINTS)
        o[rows, XY_STAR:Z] = self.xy_star.ravel()
        o[rows, Z:Z_STAR] = np.where(visible, P[..., 2], 0.0)
        o[rows, Z_STAR:VISIBLE] = self.z_star
        o[rows, VISIBLE:PREV_ACTION] = visible
        o[rows, PREV_ACTION:WRENCH] = self.prev_action[rows]
        o[rows, WRENCH:DESIRED_FORCE] = wrench
        o[rows, DESIRED_FORCE] = self.o["desired_force"]
        o[rows] = np.clip(o[rows], self._obs_lo, self._obs_hi)
        tip = np.einsum("ji,kj->ki", R_wo, p_wt - p_wo)  # the tip in the spot's frame
        self.lateral_error[rows] = np.hypot(tip[:, 0], tip[:, 1])
        lost = ~visible.all(axis=1) & (self.reason[rows] == 0) & (self.steps[rows] > 0)
        self.reason[rows[lost]] = REASONS.index("out_of_view")

    def _evaluate(self, rows: np.ndarray, a: np.ndarray) -> None:
        o, pl = self.o, self.plant
        for r in rows.tolist():
            force, other = pl.contact_force(r)
            R_tool = pl.datas[r].site_xmat[self.scene.tool_site].reshape(3, 3)
            fn = float(-(R_tool[:, 2] @ force))  # the plate's push on the tool, against the tool's axis
            self.contact[r] = fn > CONTACT_FORCE
            self.peak_force[r] = max(self.peak_force[r], pl.peak[r])
            if self.contact[r]:
                if not self.touched[r]:
                    self.first_contact[r] = self.steps[r]
                self.touched[r] = True
                self.since_contact[r] = 0
            else:
                self.since_contact[r] += 1
            good = (
                self.contact[r]
                and abs(fn - o["desired_force"]) <= o["force_tolerance"]
                and self.lateral_error[r] <= o["position_tolerance"]
            )
            self.held[r] = self.held[r] + 1 if good else 0
            q = pl.datas[r].qpos[: self._lo.size]
            reason = int(self.reason[r])  # out_of_view, from _observe
            if pl.peak[r] > o["force_limit"]:
                reason = REASONS.index("force_limit")
            elif other:
                reason = REASONS.index("collision")
            elif outside(q, self._lo, self._hi):
                reason = REASONS.index("joint_limit")
            elif self.touched[r] and self.since_contact[r] >= LOST_STEPS:
                reason = REASONS.index("contact_lost")
            self.reason[r] = reason
            self.success[r] = reason == 0 and self.held[r] >= self._hold_steps
            self.terminated[r] = self.success[r] or reason != 0
            d = abs(fn - o["desired_force"])
            cost = (
                self.pixel_error[r] / (self.pixel_error[r] + REWARD_SCALES[0])
                + (d / (d + REWARD_SCALES[1]) if self.touched[r] else 1.0)
                + self.lateral_error[r] / (self.lateral_error[r] + REWARD_SCALES[2])
            )
            self.reward[r] = (
                -STEP_COST / 3.0 * cost
                - o["action_cost"] * float(a[r] @ a[r])
                + (o["success_bonus"] if self.success[r] else 0.0)
                - (o["failure_penalty"] if reason else 0.0)
            )

    def infos(self) -> dict[str, np.ndarray]:
        return {
            "is_success": self.success.copy(),
            "failure_reason": np.array([REASONS[k] for k in self.reason], dtype=object),
            "normal_force": self.normal_force.copy(),
            "peak_force": self.peak_force.copy(),
            "lateral_error": self.lateral_error.copy(),
            "pixel_error": self.pixel_error.copy(),
            "contact": self.contact.copy(),
            "time_to_contact": np.where(
                self.first_contact >= 0, self.first_contact * self.o["dt"], -1.0
            ),  # -1: none yet
            "step": self.steps.copy(),
        }


def env_options(
    *,
    tier: str,
    camera: PinholeCamera | None,
    dt: float,
    max_linear: float,
    max_angular: float,
    max_push: float,
    desired_force: float,
    force_tolerance: float,
    position_tolerance: float,
    hold_time: float,
    force_limit: float,
    impedance: Any,
    success_bonus: float,
    failure_penalty: float,
    action_cost: float,
) -> dict[str, Any]:
    """The env's arguments, checked (each error names its parameter). The defaults are the envs' signatures'
    (``ImpedanceServoEnv``'s table; both envs spell the arguments out, and ``task_arguments`` passes them on)."""
    from ibvs_gym.arm.impedance import Impedance

    if tier not in TIERS:
        raise ValueError(f"tier must be one of {tuple(TIERS)}, got {tier!r}")
    if camera is not None and not isinstance(camera, PinholeCamera):
        raise TypeError(f"camera must be a PinholeCamera or None, got {type(camera).__name__}")
    if impedance is not None and not isinstance(impedance, Impedance):
        raise TypeError(f"impedance must be an arm.impedance.Impedance or None, got {type(impedance).__name__}")
    out = {
        "tier": tier,
        "camera": DEFAULT_CAMERA if camera is None else camera,
        "impedance": Impedance(mass=10.0, stiffness=1000.0, inertia=1.0, rotational_stiffness=50.0)
        if impedance is None
        else impedance,
        "dt": as_float(dt, "dt", low=0.002, high=0.2, unit="s"),
        "max_linear": as_float(max_linear, "max_linear", low=0.0, high=1.0, low_open=True, unit="m/s"),
        "max_angular": as_float(max_angular, "max_angular", low=0.0, high=math.pi, low_open=True, unit="rad/s"),
        "max_push": as_float(max_push, "max_push", low=0.0, high=100.0, unit="N"),
        "desired_force": as_float(desired_force, "desired_force", low=0.5, high=50.0, unit="N"),
        "force_tolerance": as_float(force_tolerance, "force_tolerance", low=0.0, high=50.0, low_open=True, unit="N"),
        "position_tolerance": as_float(
            position_tolerance, "position_tolerance", low=0.0, high=0.1, low_open=True, unit="m"
        ),
        "hold_time": as_float(hold_time, "hold_time", low=0.0, high=10.0, unit="s"),
        "force_limit": as_float(force_limit, "force_limit", low=1.0, high=1000.0, unit="N"),
        "success_bonus": as_float(success_bonus, "success_bonus", low=0.0, high=1e4),
        "failure_penalty": as_float(failure_penalty, "failure_penalty", low=0.0, high=1e4),
        "action_cost": as_float(action_cost, "action_cost", low=0.0, high=1e4),
    }
    if out["force_limit"] <= out["desired_force"] + out["force_tolerance"]:
        raise ValueError("force_limit must exceed desired_force + force_tolerance")
    return out


def task_arguments(values: dict[str, Any]) -> dict[str, Any]:
    """``env_options``'s keyword arguments picked from an env constructor's ``locals()``."""
    return {k: values[k] for k in TASK_ARGUMENTS}


#: The task's arguments, the same in the single and the vector env: ``env_options``' parameters.
TASK_ARGUMENTS = tuple(inspect.signature(env_options).parameters)


def observation_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the observation, float32: normalized coordinates within 10, depths within 10 m, forces
    within 1000 N and torques within 100 N m (the observation is clipped to them; the force limit ends an
    episode long before), the desired force within 100 N."""
    hi = np.empty(OBS_DIM, dtype=np.float32)
    hi[XY:Z], hi[Z:VISIBLE], hi[VISIBLE:WRENCH] = 10.0, 10.0, 1.0
    hi[WRENCH : WRENCH + 3], hi[WRENCH + 3 : DESIRED_FORCE], hi[DESIRED_FORCE] = 1000.0, 100.0, 100.0
    lo = -hi
    lo[Z:PREV_ACTION], lo[DESIRED_FORCE] = 0.0, 0.0
    return lo, hi


__all__ = [
    "DESIRED_FORCE",
    "OBS_DIM",
    "REASONS",
    "TASK_ARGUMENTS",
    "TIERS",
    "WRENCH",
    "XY",
    "XY_STAR",
    "Z_STAR",
    "ImpedanceCore",
    "ImpedanceTier",
    "Z",
    "env_options",
    "observation_bounds",
    "task_arguments",
]
