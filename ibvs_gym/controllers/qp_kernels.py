"""Compiled small quadratic programs for ``ConstrainedIBVS``, batched over cameras: a primal active-set
method (Nocedal & Wright, "Numerical Optimization", 2nd ed., alg. 16.3, the steps in range-space form,
sec. 16.2) on

    min 1/2 x^T H x + f^T x   subject to   -box <= x <= box,   lo <= A x <= hi,

with x of size 6 (the twist), H positive definite, and x = 0 feasible (the law widens the bounds so that
it is: lo <= 0 <= hi). It starts at x = 0 with an empty working set, so every iterate is feasible.

Why by hand: DAQP solves one program per Python call, and the loop over the batch cost about 60 times
plain IBVS's batched step per camera (``make speed``). With six unknowns and a few dozen one-sided
constraints the active set settles in a few iterations, each a system of at most 6 unknowns.
``tests/test_qp_kernels.py`` holds the solutions equal to DAQP's on 10^4 random programs, degenerate ones
included; a program this method does not finish (a singular KKT system, or the iteration cap) gets a
status, and ``ConstrainedIBVS`` hands it to DAQP.
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_gym._numba import njit
from ibvs_gym.controllers.kernels import cholesky_factor, cholesky_solve

#: status codes of ``box_qp_into`` per program
OK = 0
#: H is not positive definite, or the working set's rows dependent, to working precision
SINGULAR = 1
#: no optimum within MAX_ITERATIONS (cycling on degenerate constraints)
NOT_FINISHED = 2

#: active-set iterations per program at most (each adds or drops one constraint; 12 are independent at most)
MAX_ITERATIONS = 200
#: relative size below which a step, a multiplier or a constraint's motion counts as zero
TOL = 1e-12


@njit
def _cholesky_inverse(h: np.ndarray, out: np.ndarray) -> bool:
    """out (n, n) = h^-1 of a symmetric positive definite h, by Cholesky, column by column; False when h is
    not positive definite to working precision."""
    n = h.shape[0]
    c = np.empty((n, n))
    if not cholesky_factor(h, c, 1e-13):
        return False
    unit = np.empty(n)
    col = np.empty(n)
    for j in range(n):
        unit[:] = 0.0
        unit[j] = 1.0
        cholesky_solve(c, unit, col)
        for i in range(n):
            out[i, j] = col[i]
    return True


@njit
def _solve_small(a: np.ndarray, b: np.ndarray, k: int) -> bool:
    """Solve a[:k, :k] y = b[:k] in place (b gets y) by Gaussian elimination with partial pivoting;
    False when a pivot is zero to working precision (the working set's rows are dependent)."""
    scale = 0.0
    for i in range(k):
        for j in range(k):
            scale = max(scale, abs(a[i, j]))
    for c in range(k):
        p = c
        for r in range(c + 1, k):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if not (abs(a[p, c]) > 1e-13 * scale):
            return False
        if p != c:
            for j in range(k):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, k):
            m = a[r, c] / a[c, c]
            if m != 0.0:
                for j in range(c, k):
                    a[r, j] -= m * a[c, j]
                b[r] -= m * b[c]
    for c in range(k - 1, -1, -1):
        s = b[c]
        for j in range(c + 1, k):
            s -= a[c, j] * b[j]
        b[c] = s / a[c, c]
    return True


@njit
def _constraint(a: np.ndarray, lo: np.ndarray, hi: np.ndarray, box: np.ndarray, i: int, row: np.ndarray) -> float:
    """Row ``row`` (6,) and bound of one-sided constraint i of ``row . x <= bound``: 0..5 x_j <= box_j,
    6..11 -x_j <= box_j, then for each general row k: A_k x <= hi_k (12 + 2k), -A_k x <= -lo_k (13 + 2k)."""
    row[:] = 0.0
    if i < 6:
        row[i] = 1.0
        return box[i]
    if i < 12:
        row[i - 6] = -1.0
        return box[i - 6]
    k, upper = (i - 12) // 2, (i - 12) % 2 == 0
    for j in range(6):
        row[j] = a[k, j] if upper else -a[k, j]
    return hi[k] if upper else -lo[k]


@njit
def solve_one(
    h: np.ndarray, f: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray, box: np.ndarray, x: np.ndarray
) -> int:
    """One program (module docstring) from x = 0: x (6,) gets the solution; returns a status code.

    Each iteration solves the equality-constrained program of the working set W in range-space form
    (H positive definite, its inverse computed once): lambda from (W H^-1 W^T) lambda = -W H^-1 g and
    the step p = -H^-1 (g + W^T lambda), g = H x + f; lambda are the multipliers of W's optimum x + p."""
    m = 12 + 2 * a.shape[0]
    rows = np.empty((m, 6))
    bounds = np.empty(m)
    for i in range(m):
        bounds[i] = _constraint(a, lo, hi, box, i, rows[i])
    hinv = np.empty((6, 6))
    if not _cholesky_inverse(h, hinv):
        return SINGULAR
    work = np.empty(6, dtype=np.int64)  # the working set: at most 6 independent rows in 6 unknowns
    in_work = np.zeros(m, dtype=np.bool_)
    nw = 0
    v = np.empty((6, 6))  # H^-1 W^T
    mat = np.empty((6, 6))
    lam = np.empty(6)
    g = np.empty(6)
    u = np.empty(6)
    p = np.empty(6)
    x[:] = 0.0
    for _ in range(MAX_ITERATIONS):
        for i in range(6):
            s = f[i]
            for j in range(6):
                s += h[i, j] * x[j]
            g[i] = s
        for i in range(6):
            s = 0.0
            for j in range(6):
                s += hinv[i, j] * g[j]
            u[i] = s
        for w in range(nw):
            r = work[w]
            for i in range(6):
                s = 0.0
                for j in range(6):
                    s += hinv[i, j] * rows[r, j]
                v[i, w] = s
        for w in range(nw):
            r = work[w]
            s = 0.0
            for j in range(6):
                s -= rows[r, j] * u[j]
            lam[w] = s
            for z in range(nw):
                s = 0.0
                for j in range(6):
                    s += rows[r, j] * v[j, z]
                mat[w, z] = s
        if nw and not _solve_small(mat, lam, nw):
            return SINGULAR
        step, xs, gs = 0.0, 0.0, 0.0
        for i in range(6):
            s = -u[i]
            for w in range(nw):
                s -= v[i, w] * lam[w]
            p[i] = s
            step = max(step, abs(s))
            xs = max(xs, abs(x[i]))
            gs = max(gs, abs(g[i]))
        full = True
        if step > TOL * max(xs, 1.0):
            # the longest feasible part of the step, and the constraint that blocks it
            alpha, blocking = 1.0, -1
            for i in range(m):
                if in_work[i]:
                    continue
                ap, ax = 0.0, 0.0
                for j in range(6):
                    ap += rows[i, j] * p[j]
                    ax += rows[i, j] * x[j]
                if ap > TOL * step:
                    t = (bounds[i] - ax) / ap
                    if t < alpha:
                        alpha, blocking = max(t, 0.0), i
            for j in range(6):
                x[j] += alpha * p[j]
            if blocking >= 0:
                if nw == 6:
                    return NOT_FINISHED  # a seventh row is dependent on six: degenerate
                work[nw] = blocking
                in_work[blocking] = True
                nw += 1
                full = False
        if full:
            # x is the working set's optimum: done if no multiplier is negative, else drop the most negative
            worst, at = 0.0, -1
            for w in range(nw):
                if lam[w] < worst and lam[w] < -TOL * max(gs, 1e-300):
                    worst, at = lam[w], w
            if at < 0:
                return OK
            in_work[work[at]] = False
            nw -= 1
            for w in range(at, nw):
                work[w] = work[w + 1]
    return NOT_FINISHED


@njit
def box_qp_into(
    h: np.ndarray,
    f: np.ndarray,
    a: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    box: np.ndarray,
    x: np.ndarray,
    status: np.ndarray,
) -> None:
    """B programs: h (B, 6, 6), f (B, 6), a (B, K, 6), lo and hi (B, K), box (6,); x (B, 6) and status (B,)
    int8 get each solution and status code (a failed program's x is whatever the method reached)."""
    for b in range(h.shape[0]):
        status[b] = solve_one(h[b], f[b], a[b], lo[b], hi[b], box, x[b])
        if status[b] == OK:
            for j in range(6):
                if not math.isfinite(x[b, j]):
                    status[b] = SINGULAR
