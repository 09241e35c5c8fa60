"""Point depths observed from the image motion and the known camera twist, and IBVS that uses them.

A point's normalized image motion splits into a part that scales with its inverse depth theta = 1/Z
and a part that does not (the interaction matrix's translational and rotational columns):

    ds/dt = theta A(s) v + B(s) w,   A(s) = [[-1, 0, x], [0, -1, y]],  B(s) = L(s)'s w columns,

and the depth moves with the camera as dZ/dt = -v_z + Z (w_y x - w_x y) (so d theta/dt =
theta^2 v_z - theta (w_y x - w_x y)). ``DepthObserver`` is a scalar extended Kalman filter per
point on theta: it predicts theta with the applied twist, then corrects it with the measurement
y = Delta s / dt - B(s_mid) w = theta A(s_mid) v, s_mid the midpoint of the step's two images (second-order
accurate in dt). The twist excites the estimate only through its translation: with v = 0 (or along
the viewing ray) nothing is observed and the estimate holds. The structure (an observer of the
unknown depth driven by the known camera motion, persistency of excitation through v) is De Luca,
Oriolo & Robuffo Giordano's; their nonlinear observer is replaced here by the EKF, which needs no
gain schedule.

In closed loop the image noise of s_k is in both the measured motion (s_{k+1} - s_k) / dt and, through
the controller, in the twist v_k that forms the regressor A v: the estimate is biased (closed-loop
identification). ``ObservedDepthIBVS(window=m)`` measures over m control periods instead (the motion
from s_{k-m} to s_k against the mean twist), which leaves the noise of one image against the motion of
m: measured on the noisy tier (1 px noise, gain 4, 200 episodes), success 48 % with m = 1, 88 % with
m = 3 and 6, 82 % with m = 10, against 60 % for IBVS current on the sensor's biased depths.

References:
    De Luca, Oriolo & Robuffo Giordano, "On-line estimation of feature depth for image-based visual
    servoing schemes", ICRA 2007 / "Feature depth observation for image-based visual servoing: theory
    and experiments", IJRR 2008; Chaumette & Hutchinson, IEEE RAM 2006, sec. IV.C (estimating Z).
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import as_checked_depths, as_depths, as_float, as_int, as_points, as_twist_batch
from ibvs_gym.controllers.ibvs import IBVS

#: Inverse depths are kept in [THETA_MIN, THETA_MAX] 1/m (depths 1 cm to 100 m).
THETA_MIN, THETA_MAX = 0.01, 100.0


def predict(
    theta: np.ndarray, mid: np.ndarray, v_z: np.ndarray, w: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse depths dt later, and d theta' / d theta, for the camera twist (v_z, w) at the features ``mid``.

    Exact for constant coefficients: dZ/dt = -v_z + Z r, r = w_y x - w_x y, gives Z' = Z E - v_z G with
    E = exp(r dt), G = (E - 1) / r (dt when r = 0); then d theta'/d theta = E (theta' / theta)^2.
    """
    x, y = mid[..., 0], mid[..., 1]
    r = w[..., 1] * x - w[..., 0] * y
    E = np.exp(r * dt)
    small = np.abs(r * dt) < 1e-8
    G = np.where(small, dt * (1 + 0.5 * r * dt), (E - 1) / np.where(small, 1.0, r))
    th_new = 1.0 / np.maximum(E / theta - v_z * G, 1.0 / THETA_MAX)
    return th_new, E * (th_new / theta) ** 2


class DepthObserver:
    """Per-point inverse-depth EKF, batched over cameras (see the module docstring).

    Args:
        dt: the period between observations, s.
        prior_std: the standard deviation of the initial inverse depth, as a fraction of it (0.3: a
            30 % depth error is one sigma).
        process_std: the random walk of theta per second, as a fraction of theta.
        measure_std: the standard deviation of one feature coordinate's measured velocity, 1/s
            (normalized units; 1 px of image noise at f = 800 px and dt = 0.04 s is about 0.044).
    """

    def __init__(
        self, dt: float = 0.04, *, prior_std: float = 0.3, process_std: float = 0.05, measure_std: float = 0.05
    ) -> None:
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self.prior_std = as_float(prior_std, "prior_std", low=0.0, high=100.0, low_open=True)
        self.process_std = as_float(process_std, "process_std", low=0.0, high=100.0)
        self.measure_std = as_float(measure_std, "measure_std", low=0.0, high=100.0, low_open=True)
        self.theta: np.ndarray | None = None  # (B, N) 1/m
        self.var: np.ndarray | None = None  # (B, N)
        self._xy: np.ndarray | None = None
        self._ok = np.ones((0, 0), dtype=bool)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the rows in ``mask`` (B,) (all rows if None): the next ``update`` starts them from its prior."""
        if mask is None or self.theta is None:
            self.theta = self.var = self._xy = None
            return
        rows = np.asarray(mask, dtype=bool)
        assert self.var is not None
        self.var[rows] = np.nan  # a marker: start from the prior

    def update(
        self, xy: np.ndarray, prior_Z: np.ndarray, twist: np.ndarray | None, valid: np.ndarray | None = None
    ) -> np.ndarray:
        """Fold in one observation; returns the depth estimates (B, N), m.

        Args:
            xy: (B, N, 2) normalized features now.
            prior_Z: (B, N) depths to start a fresh row from, m (e.g. a sensor's biased estimate).
            twist: (B, 6) the twist applied since the previous observation (None on the first one).
            valid: (B, N) whether each feature is measured now (a dropped feature held at its last value
                moves by nothing: its image motion is no measurement); the point is only predicted then.
        """
        pts, _ = as_points(xy, "xy")
        b, n = pts.shape[:2]
        z0 = as_checked_depths(prior_Z, b, n, "prior_Z")
        if self.theta is None or self.theta.shape != (b, n):
            self.theta, self.var, self._xy = 1.0 / z0, (self.prior_std / z0) ** 2, pts.copy()
            self._ok = np.ones((b, n), dtype=bool) if valid is None else np.asarray(valid, dtype=bool).reshape(b, n)
            return 1.0 / self.theta
        assert self.var is not None and self._xy is not None
        fresh = np.isnan(self.var[:, 0])  # rows restarted by reset(mask)
        ok = np.ones((b, n), dtype=bool) if valid is None else np.asarray(valid, dtype=bool).reshape(b, n)
        if twist is not None:
            v = as_twist_batch(twist, b, "twist")
            self._step(pts, v, ~fresh, ok & self._ok)
        self.theta[fresh], self.var[fresh] = 1.0 / z0[fresh], (self.prior_std / z0[fresh]) ** 2
        self._xy, self._ok = pts.copy(), ok
        return 1.0 / self.theta

    def _step(self, pts: np.ndarray, v: np.ndarray, rows: np.ndarray, measured: np.ndarray) -> None:
        assert self.theta is not None and self.var is not None and self._xy is not None
        dt = self.dt
        th, var, prev = self.theta[rows], self.var[rows], self._xy[rows]
        vv, ww = v[rows][:, None, :3], v[rows][:, None, 3:]
        mid = 0.5 * (prev + pts[rows])
        x, y = mid[..., 0], mid[..., 1]
        th_pred, jac = predict(th, mid, vv[..., 2], ww, dt)
        var_pred = jac**2 * var + (self.process_std * th_pred) ** 2 * dt
        # measure: y = Delta s / dt - B w = theta A v (two rows per point)
        a = np.stack([-vv[..., 0] + x * vv[..., 2], -vv[..., 1] + y * vv[..., 2]], axis=-1)
        b_w = np.stack([x * y * ww[..., 0] - (1 + x**2) * ww[..., 1] + y * ww[..., 2],
                        (1 + y**2) * ww[..., 0] - x * y * ww[..., 1] - x * ww[..., 2]], axis=-1)  # fmt: skip
        meas = (pts[rows] - prev) / dt - b_w
        inv_r = measured[rows] / self.measure_std**2  # 1/r, and 0 for an unmeasured point (no update)
        # a scalar state with a 2-vector measurement: information form, exact for H = a
        info = 1.0 / var_pred + inv_r * (a**2).sum(axis=-1)
        th_new = th_pred + inv_r * (a * (meas - th_pred[..., None] * a)).sum(axis=-1) / info
        self.theta[rows] = np.clip(th_new, THETA_MIN, THETA_MAX)
        self.var[rows] = 1.0 / info


class ObservedDepthIBVS:
    """IBVS whose interaction matrix uses the observer's depths instead of the sensor's (stateful per row).

    Args:
        gain: lambda (1/s).
        interaction: "current" or "mean" (the two that use the current depths).
        dt: the control period, s.
        window: m, the observer measures the motion over m control periods (see the module docstring).
        max_linear, max_angular: optional limits (m/s, rad/s), applied by one common factor.
        **observer_options: prior_std, process_std, measure_std of DepthObserver.
    """

    def __init__(
        self,
        gain: float = 1.0,
        *,
        interaction: str = "current",
        dt: float = 0.04,
        window: int = 6,
        max_linear: float | None = None,
        max_angular: float | None = None,
        **observer_options: float,
    ) -> None:
        if interaction not in ("current", "mean"):
            raise ValueError(f"interaction must be 'current' or 'mean' (the laws that use depths), got {interaction!r}")
        self.ibvs = IBVS(interaction, gain, max_linear=max_linear, max_angular=max_angular)
        self.gain = self.ibvs.gain
        self.window = as_int(window, "window", low=1, high=1000)
        self.observer = DepthObserver(dt * self.window, **observer_options)
        self._count = 0
        self._sum: np.ndarray | None = None
        self._theta = self._prev = np.zeros((0, 0))
        self._last: np.ndarray | None = None
        #: The depths the last call used, (B, N) or (N,).
        self.depths: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"ObservedDepthIBVS(gain={self.gain!r}, interaction={self.ibvs.interaction!r})"

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Restart the observer for the rows in ``mask`` (all if None)."""
        self.observer.reset(mask)
        if mask is None:
            self._last = self._sum = None
            self._count = 0

    def control(
        self,
        xy: np.ndarray,
        Z: np.ndarray | float,
        xy_star: np.ndarray,
        Z_star: np.ndarray | float | None = None,
        t: float | np.ndarray | None = None,
        applied: np.ndarray | None = None,
        valid: np.ndarray | None = None,
    ) -> np.ndarray:
        """The twist for features ``xy`` whose sensor depths ``Z`` seed the observer (the prior of a fresh row);
        ``applied`` is the twist applied since the last call (default: this controller's last output),
        ``valid`` (B, N) which features are measured now (default all)."""
        del t
        pts, single = as_points(xy, "xy")
        b, n = pts.shape[:2]
        z = np.broadcast_to(as_depths(Z, b, n, "Z"), (b, n))
        if applied is None:
            twist = self._last if self._last is not None and self._last.shape[0] == b else None
        else:
            twist = as_twist_batch(applied, b, "applied")
        if self.window == 1 or self.observer.theta is None or self.observer.theta.shape != (b, n):
            est = self.observer.update(pts, z, twist, valid)
            self._sum, self._count = np.zeros((b, 6)), 0
            self._theta, self._prev = 1.0 / est, pts.copy()
        else:
            assert self._sum is not None and self.observer.var is not None
            if twist is not None:
                self._sum += twist
                # between measurements the depths move with the camera (the observer's own prediction)
                self._theta, _ = predict(
                    self._theta,
                    0.5 * (self._prev + pts),
                    twist[:, None, 2],
                    twist[:, None, 3:],
                    self.observer.dt / self.window,
                )
            self._count += 1
            if self._count == self.window:
                est = self.observer.update(pts, z, self._sum / self.window, valid)
                self._sum[:], self._count = 0.0, 0
                self._theta = 1.0 / est
            else:
                fresh = np.isnan(self.observer.var[:, 0])  # restarted mid-window: the prior until the next update
                est = np.where(fresh[:, None], z, 1.0 / self._theta)
                self._theta = 1.0 / est
            self._prev = pts.copy()
        out = self.ibvs.control(pts, est, xy_star, Z_star)
        out = np.atleast_2d(out)
        self._last = out.copy()
        self.depths = est[0] if single else est
        return out[0] if single else out
