"""IBVS for a moving target: the feature motion the camera does not cause, estimated and compensated.

With the target moving, e obeys de/dt = L v + d, d the features' own motion. Plain IBVS,
v = -lambda L^+ e, then settles where lambda L L^+ e = L L^+ d: a steady-state error
e_ss = (L L^+) d / lambda that only a higher gain shrinks. The tracking law adds an estimate d^:

    v = -L^+ (lambda e + d^)

with one of two estimators (per feature coordinate, per camera):

- ``"kalman"``: the measurement of ViSP's moving-target servo (servoAfma4Point2DCamVelocityKalman.cpp),
  d_meas = (e_k - e_{k-1}) / dt - L v_{k-1}, v_{k-1} the twist applied over the last period, filtered by a
  Kalman filter with a constant-velocity state model, state (d, dd/dt), transition [[1, dt], [0, 1]],
  process noise of a white acceleration of d (q [[dt^3/3, dt^2/2], [dt^2/2, dt]]) and measurement
  variance r. A few documented lines of numpy, batched over every signal at once (filterpy's
  KalmanFilter would loop in Python over B x 2N scalar filters).
- ``"integral"``: an integrator switched on near convergence, d^ <- d^ + mu lambda e once
  ||e||_inf < ``switch`` (a PI law: at rest lambda e = d - d^ vanishes as d^ reaches d).

Both start each episode with d^ = 0 (``reset``); the first call of an episode has no measurement.

References:
    Chaumette & Hutchinson, "Visual servo control, Part II: Advanced approaches", IEEE RAM 2007,
    sec. "Target tracking" (the term -L^+ de/dt^); ViSP, example/servo-afma4/
    servoAfma4Point2DCamVelocityKalman.cpp (de/dt = Delta s / Delta t - L v, a constant-velocity
    Kalman filter, v = v1 - L^+ de/dt^).
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import as_checked_depths, as_float, as_point_pair, as_twist_batch, check_limit
from ibvs_gym.controllers import kernels
from ibvs_gym.controllers.gains import check_constant_gain
from ibvs_gym.controllers.law import lstsq
from ibvs_gym.features.points import point_interaction_matrix

ESTIMATORS = ("kalman", "integral")


class TrackingIBVS:
    """IBVS current plus a feature-motion estimate (see the module docstring); stateful, per camera row.

    Args:
        gain: lambda (1/s).
        estimator: "kalman" or "integral".
        dt: the control period, s.
        process_var: q, the Kalman filter's white-acceleration intensity of d ((1/s^2)^2 s, normalized units).
        measure_var: r, the variance of a d measurement ((1/s)^2, normalized units).
        integral_gain: mu of the integrator (per step).
        switch: the integrator runs once ||e||_inf < switch (normalized units; 0.0625 = 50 px at f = 800 px).
        max_linear, max_angular: optional limits (m/s, rad/s), applied by one common factor.
    """

    def __init__(
        self,
        gain: float = 1.0,
        *,
        estimator: str = "kalman",
        dt: float = 0.04,
        process_var: float = 0.04,
        measure_var: float = 0.002,
        integral_gain: float = 0.02,
        switch: float = 0.0625,
        max_linear: float | None = None,
        max_angular: float | None = None,
    ) -> None:
        if not isinstance(estimator, str) or estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {list(ESTIMATORS)}, got {estimator!r}")
        self.gain = check_constant_gain(gain)
        self.estimator = estimator
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self.process_var = as_float(process_var, "process_var", low=0.0, high=1e6, low_open=True)
        self.measure_var = as_float(measure_var, "measure_var", low=0.0, high=1e6, low_open=True)
        self.integral_gain = as_float(integral_gain, "integral_gain", low=0.0, high=1.0)
        self.switch = as_float(switch, "switch", low=0.0, high=10.0)
        self.max_linear = check_limit(max_linear, "max_linear")
        self.max_angular = check_limit(max_angular, "max_angular")
        dt_ = self.dt
        self._F = np.array([[1.0, dt_], [0.0, 1.0]])
        self._Q = self.process_var * np.array([[dt_**3 / 3, dt_**2 / 2], [dt_**2 / 2, dt_]])
        self.error: np.ndarray | None = None
        #: The feature-motion estimate d^ (B, 2N) used by the last call.
        self.estimate: np.ndarray | None = None
        self._state: dict[str, np.ndarray] | None = None

    def __repr__(self) -> str:
        return f"TrackingIBVS(gain={self.gain!r}, estimator={self.estimator!r})"

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Start the rows in ``mask`` (B,) (all rows if None) afresh: no previous error, d^ = 0."""
        if mask is None or self._state is None:
            self._state = None
            return
        rows = np.asarray(mask, dtype=bool)
        st = self._state
        st["fresh"][rows] = True
        st["x"][rows] = 0.0
        st["P"][rows] = np.eye(2)
        st["d"][rows] = 0.0

    def control(
        self,
        xy: np.ndarray,
        Z: np.ndarray | float,
        xy_star: np.ndarray,
        Z_star: np.ndarray | float | None = None,
        t: float | np.ndarray | None = None,
        applied: np.ndarray | None = None,
    ) -> np.ndarray:
        """The camera twist, (6,) or (B, 6), for (N, 2) or (B, N, 2) features and current depths.

        Args:
            xy, Z, xy_star: as ``IBVS.control`` with interaction "current"; ``Z_star`` and ``t`` unused.
            applied: (6,) or (B, 6) the twist applied over the last period (default: this controller's
                last output; give the measured one when the plant clips, delays or scales it).

        Raises:
            ValueError: on bad shapes or values, or a batch size that changes without ``reset``.
        """
        del Z_star, t
        pts, star, single = as_point_pair(xy, xy_star)
        b, n = pts.shape[:2]
        z = as_checked_depths(Z, b, n, "Z")
        st = self._rows(b, n)
        L = point_interaction_matrix(pts, z)
        e = (pts - star).reshape(b, 2 * n)
        if applied is None:
            v_prev = st["v"]
        else:
            v_prev = as_twist_batch(applied, b, "applied")
        seen = ~st["fresh"]
        if self.estimator == "kalman":
            self._kalman(st, seen, e, L, v_prev)
        else:
            near = np.abs(e).max(axis=1) < self.switch
            st["d"][seen & near] += self.integral_gain * self.gain * e[seen & near]
        d_hat = st["d"]
        twist = -lstsq(L, self.gain * e + d_hat)
        twist = kernels.saturate(np.ascontiguousarray(twist), self.max_linear, self.max_angular)
        st["e"], st["v"], st["fresh"] = e, twist.copy(), np.zeros(b, dtype=bool)
        self.error, self.estimate = (e[0], d_hat[0].copy()) if single else (e, d_hat.copy())
        return twist[0] if single else twist

    def _rows(self, b: int, n: int) -> dict[str, np.ndarray]:
        st = self._state
        if st is None:
            st = self._state = {
                "fresh": np.ones(b, dtype=bool),
                "e": np.zeros((b, 2 * n)),
                "v": np.zeros((b, 6)),
                "x": np.zeros((b, 2 * n, 2)),
                "P": np.tile(np.eye(2), (b, 2 * n, 1, 1)),
                "d": np.zeros((b, 2 * n)),
            }
        elif st["e"].shape != (b, 2 * n):
            raise ValueError(
                f"xy: {b} cameras of {n} points, the controller was running {st['e'].shape[0]} of "
                f"{st['e'].shape[1] // 2}; call reset() between batches"
            )
        return st

    def _kalman(
        self, st: dict[str, np.ndarray], seen: np.ndarray, e: np.ndarray, L: np.ndarray, v_prev: np.ndarray
    ) -> None:
        """One predict + update of every signal's 2-state filter, on the rows with a previous error."""
        if not seen.any():
            return
        x, P = st["x"][seen], st["P"][seen]
        z = (e[seen] - st["e"][seen]) / self.dt - np.einsum("bij,bj->bi", L[seen], v_prev[seen])
        x = x @ self._F.T  # predict: x <- F x
        P = self._F @ P @ self._F.T + self._Q
        S = P[..., 0, 0] + self.measure_var  # update with the measurement of d (H = [1, 0])
        K = P[..., :, 0] / S[..., None]
        x = x + K * (z - x[..., 0])[..., None]
        P = P - K[..., :, None] * P[..., None, 0, :]
        st["x"][seen], st["P"][seen], st["d"][seen] = x, P, x[..., 0]
