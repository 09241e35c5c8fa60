"""The vision-impedance law, ImpedanceServo-v0's analytic baseline (Morel, Malis & Boudet, "Impedance based
combination of visual and force control", ICRA 1998): vision gives the reference motion, the inner
Cartesian impedance (the env's) shapes the contact, and an outer force loop sets the reference along the
normal.

From the observation (``envs.impedance_servo``'s layout) each step:

- the visual twist, IBVS with the mean interaction matrix ((L(s, Z) + L(s*, Z*)) / 2, the law that
  rotates about the optical axis without retreating): v = -gain L^+ (s - s*);
- before the first contact the approach along the optical axis (the probe's axis) is guarded: the
  visual v_z, at most ``approach_speed`` m/s and at least ``creep_speed`` m/s, so that the tip keeps
  moving into the surface at a known slow speed when vision alone would stop where the tip just touches
  (the desired features are those of that pose);
- in contact (the measured normal force above ``contact_force`` N) v_z is the outer force loop's,
  ``force_gain`` (F_d - F_n) m/s (an admittance: the reference moves into the surface while the force
  is short of the desired one; into it at most ``creep_speed``, out of it at most ``approach_speed``),
  the lateral and rotational components still the visual ones, and the
  push the desired force (a feed-forward the loop corrects);
- the twist over the env's limits, clipped to [-1, 1], and the push over ``max_push`` as the 7th entry.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ibvs_gym._checks import as_array, as_float
from ibvs_gym.controllers.ibvs import IBVS
from ibvs_gym.envs.impedance_task import DESIRED_FORCE, WRENCH, XY, XY_STAR, Z_STAR, Z
from ibvs_gym.policies.base import DEPTH_FLOOR


class VisionImpedancePolicy:
    """The law of the module docstring, for ImpedanceServo-v0 (single or vector observations).

    Args:
        max_linear, max_angular, max_push: the env's action scales (m/s, rad/s, N).
        gain: the visual gain (1/s).
        force_gain: the outer force loop's gain, m/s per N.
        approach_speed, creep_speed: the guarded approach's bounds on v_z before contact, m/s.
        contact_force: the normal force that counts as contact, N.
    """

    stateless = False  # it remembers each row's first contact

    def __init__(
        self,
        max_linear: float,
        max_angular: float,
        max_push: float,
        gain: float = 1.0,
        force_gain: float = 0.005,
        approach_speed: float = 0.03,
        creep_speed: float = 0.005,
        contact_force: float = 1.5,
    ) -> None:
        self.limits = np.r_[
            [as_float(max_linear, "max_linear", low=1e-6)] * 3, [as_float(max_angular, "max_angular", low=1e-6)] * 3
        ]
        self.max_push = as_float(max_push, "max_push", low=1e-6)
        self.gain = as_float(gain, "gain", low=0.0, high=100.0)
        self._ibvs = IBVS("mean", self.gain)
        self.force_gain = as_float(force_gain, "force_gain", low=0.0, high=1.0, unit="m/s per N")
        self.approach_speed = as_float(approach_speed, "approach_speed", low=0.0, high=1.0, unit="m/s")
        self.creep_speed = as_float(creep_speed, "creep_speed", low=0.0, high=1.0, unit="m/s")
        if self.creep_speed > self.approach_speed:
            raise ValueError("creep_speed must not exceed approach_speed")
        self.contact_force = as_float(contact_force, "contact_force", low=0.0, high=50.0, unit="N")
        self._touched: np.ndarray | None = None

    @classmethod
    def from_env(cls, env: Any, **kwargs: Any) -> VisionImpedancePolicy:
        """The policy with ``env``'s action scales (an ImpedanceServo env, single, wrapped or vector)."""
        core = getattr(getattr(env, "unwrapped", env), "core", None)
        o = getattr(core, "o", None)
        if not isinstance(o, dict) or "max_push" not in o:
            raise TypeError(f"env must be an ImpedanceServo env, got {type(env).__name__}")
        return cls(o["max_linear"], o["max_angular"], o["max_push"], **kwargs)

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:  # fmt: skip
        """SB3's interface: (actions (7,) or (B, 7), None); ``episode_start`` (B,) forgets those rows' contact."""
        obs = as_array(observation, "observation")
        single = obs.ndim == 1
        o = obs[None] if single else obs
        b = o.shape[0]
        if self._touched is None or self._touched.size != b:
            self._touched = np.zeros(b, dtype=bool)
        if episode_start is not None:
            self._touched[np.asarray(episode_start, dtype=bool).reshape(b)] = False
        xy, xy_star = o[:, XY:XY_STAR].reshape(b, 4, 2), o[:, XY_STAR:Z].reshape(b, 4, 2)
        z, z_star = np.maximum(o[:, Z:Z_STAR], DEPTH_FLOOR), o[:, Z_STAR : Z_STAR + 4]
        twist = self._ibvs.control(xy, z, xy_star, z_star)  # the package's IBVS law, mean interaction matrix
        fn = -o[:, WRENCH + 2]
        fd = o[:, DESIRED_FORCE]
        self._touched |= fn > self.contact_force
        pressing = np.clip(self.force_gain * (fd - fn), -self.approach_speed, self.creep_speed)
        vz = np.where(self._touched, pressing, np.clip(twist[:, 2], self.creep_speed, self.approach_speed))
        twist[:, 2] = vz
        push = np.where(self._touched, fd, 0.0)
        action = np.c_[np.clip(twist / self.limits, -1.0, 1.0), 2.0 * push / self.max_push - 1.0].astype(np.float32)
        return (action[0] if single else action), None


__all__ = ["VisionImpedancePolicy"]
