"""IBVS as a quadratic program: per-axis twist limits and image visibility as constraints.

Plain IBVS computes v = -lambda L^+ e and then, if a limit is exceeded, scales the whole twist down
(one common factor, direction kept); nothing stops a point from leaving the image. Here the twist is

    v = argmin ||L v + lambda e||^2
        subject to  |v_i| <= max_linear (i = 1..3), |v_i| <= max_angular (i = 4..6),
                    lo + m <= s_j + dt (L v)_j <= hi - m  for every point coordinate j,

the second line the visibility margin linearized over one control period: every point stays m
pixels inside the image at the next step, to first order. When no constraint is active the solution
is plain IBVS's -lambda L^+ e exactly (the unconstrained least squares). A point already closer to
the border than the margin has its bound widened to where it is now (it may not move further out), so
v = 0 is always feasible and the program always has a solution.

With H = L^T L and f = lambda L^T e, the programs of a batch are solved in one compiled pass
(``qp_kernels``: a primal active-set method, equal to DAQP's solutions to 1e-9 in
``tests/test_qp_kernels.py``); a program it does not finish (H singular, a degenerate working set) goes to
DAQP (a dual active-set solver in C, Arnström, Bemporad & Axehill, IEEE TAC 2022), one call per camera.

References:
    Chaumette & Hutchinson, "Visual servo control, Part II", IEEE RAM 2007, sec. on optimization-based
    control; Agravante, Claudio, Spindler & Chaumette, "Visual servoing in an optimization framework for
    the whole-body control of humanoid robots", IEEE RA-L 2017 (IBVS with visibility constraints as a QP).
"""

from __future__ import annotations

import daqp
import numpy as np

from ibvs_gym._checks import as_checked_depths, as_float, as_point_pair, check_limit
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers import qp_kernels
from ibvs_gym.controllers.gains import check_constant_gain
from ibvs_gym.features.points import point_interaction_matrix

INTERACTIONS = ("current", "desired", "mean")
#: DAQP's exit flags that mean a solution (1: optimal, 2: soft optimal).
_SOLVED = (1, 2)


class ConstrainedIBVS:
    """IBVS under per-axis twist limits and linearized visibility margins, as a QP (see the module docstring).

    Args:
        camera: the image (its size and intrinsics give the bounds of the normalized features).
        gain: lambda (1/s).
        dt: the control period, s (the visibility constraints look one period ahead).
        margin_px: m, how far inside the image every point must stay, px.
        max_linear, max_angular: per-axis twist limits (m/s, rad/s), required: they are constraints
            of the program (the twist is not scaled afterwards).
        interaction: "current" (L(s, Z)), "desired" or "mean", for the cost; the visibility constraints
            always use L(s, Z), the one that predicts where the points go (measured on large_rotation:
            with L* in the constraints as well, 200 of 200 episodes lost a point).

    Example:
        >>> ctrl = ConstrainedIBVS(camera, gain=4.0, dt=0.04, max_linear=1.0, max_angular=1.57)
        >>> twist = ctrl.control(xy, Z, xy_star, Z_star)
    """

    def __init__(
        self,
        camera: PinholeCamera,
        gain: float = 1.0,
        *,
        dt: float = 0.04,
        margin_px: float = 10.0,
        max_linear: float,
        max_angular: float,
        interaction: str = "current",
    ) -> None:
        if not isinstance(camera, PinholeCamera):
            raise TypeError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        if not isinstance(interaction, str) or interaction not in INTERACTIONS:
            raise ValueError(f"interaction must be one of {list(INTERACTIONS)}, got {interaction!r}")
        self.camera, self.interaction = camera, interaction
        self.gain = check_constant_gain(gain)
        self.dt = as_float(dt, "dt", low=0.0, high=10.0, low_open=True, unit="s")
        self.margin_px = as_float(margin_px, "margin_px", low=0.0, high=0.5 * min(camera.width, camera.height))
        self.max_linear = check_limit(max_linear, "max_linear")
        self.max_angular = check_limit(max_angular, "max_angular")
        c, m = camera, self.margin_px
        # normalized bounds of pixels in [m, W - m] x [m, H - m]
        self.bounds = np.array([[(m - c.cx) / c.fx, (c.width - m - c.cx) / c.fx],
                                [(m - c.cy) / c.fy, (c.height - m - c.cy) / c.fy]])  # fmt: skip
        #: The feature error s - s* of the last call, and how many visibility rows were active per camera.
        self.error: np.ndarray | None = None
        self.active: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"ConstrainedIBVS(gain={self.gain!r}, margin_px={self.margin_px!r}, interaction={self.interaction!r})"

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Nothing to forget: the law is memoryless (the protocol's ``reset``)."""
        del mask

    def control(
        self,
        xy: np.ndarray,
        Z: np.ndarray | float | None,
        xy_star: np.ndarray,
        Z_star: np.ndarray | float | None = None,
        t: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """The camera twist, (6,) or (B, 6), for (N, 2) or (B, N, 2) current and desired normalized features
        and their depths (as ``IBVS.control``; ``t`` unused).

        Raises:
            ValueError: on bad shapes, non-finite input, a missing depth, or a point behind the camera.
            RuntimeError: if DAQP fails on a program the kernel left to it (each has the feasible point v = 0).
        """
        del t
        pts, star, single = as_point_pair(xy, xy_star)
        b, n = pts.shape[:2]
        L, L_now = self._interaction(pts, Z, star, Z_star, b, n)
        e = (pts - star).reshape(b, 2 * n)
        s = pts.reshape(b, 2 * n)
        lo = np.tile(self.bounds[:, 0], n)[None] - s  # (B, 2N): the allowed feature change over dt
        hi = np.tile(self.bounds[:, 1], n)[None] - s
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)  # a point beyond the margin may not move further out
        box = np.r_[np.full(3, self.max_linear), np.full(3, self.max_angular)]
        H = np.einsum("bki,bkj->bij", L, L)
        f = self.gain * np.einsum("bki,bk->bi", L, e)
        A = self.dt * L_now
        twist = np.empty((b, 6))
        status = np.empty(b, dtype=np.int8)
        qp_kernels.box_qp_into(H, f, A, lo, hi, box, twist, status)
        for i in np.flatnonzero(status != qp_kernels.OK):  # what the active-set kernel did not finish
            x, _, flag, _ = daqp.solve(H[i], f[i], A[i], np.r_[box, hi[i]], np.r_[-box, lo[i]])
            if flag not in _SOLVED:
                raise RuntimeError(f"ConstrainedIBVS: DAQP exit flag {flag} on camera {i}")
            twist[i] = x
        ds = np.einsum("bkj,bj->bk", A, twist)
        active = np.sum((ds >= hi - 1e-12) | (ds <= lo + 1e-12), axis=1).astype(np.int64)
        self.error = e[0] if single else e
        self.active = active
        return twist[0] if single else twist

    def _interaction(
        self, pts: np.ndarray, Z: object, star: np.ndarray, Z_star: object, b: int, n: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """(the cost's L, the constraints' L(s, Z)): the visibility rows predict where the points go, which
        only the current features and depths do; the cost may use another interaction matrix."""

        def depths(value: object, name: str, why: str) -> np.ndarray:
            if value is None:
                raise ValueError(f"{name} is required {why}")
            return as_checked_depths(value, b, n, name)  # type: ignore[arg-type]

        L_now = point_interaction_matrix(pts, depths(Z, "Z", "(the visibility constraints use L(s, Z))"))
        if self.interaction == "current":
            return L_now, L_now
        L_star = point_interaction_matrix(star, depths(Z_star, "Z_star", f"for interaction={self.interaction!r}"))
        return (L_star if self.interaction == "desired" else 0.5 * (L_now + L_star)), L_now
