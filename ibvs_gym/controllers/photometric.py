"""Photometric visual servoing's law (Collewet & Marchand, IEEE T-RO 27(4), 2011; ViSP's photometric
example): the Levenberg-Marquardt twist on the luminance error e = I - I*,

    v = -lambda (H* + mu diag(H*))^-1 L*^T e,   H* = L*^T L*,

with L* the luminance interaction matrix at the desired image (``features.photometric``). The one
place it is written: ``photometric_twist`` solves it for one error at a mu that may change between
calls (ViSP's example lowers mu after 90 iterations); ``PhotometricVS`` keeps the solve matrix of a
fixed mu and applies it to a batch of errors (the policy of PhotometricServo-v0).
"""

from __future__ import annotations

import numpy as np

from ibvs_gym._checks import as_array, as_float


def photometric_twist(e: np.ndarray, L_star: np.ndarray, gain: float, mu: float) -> np.ndarray:
    """v (6,) = -gain (H* + mu diag(H*))^-1 L*^T e, H* = L*^T L* (ViSP's photometric example's law)."""
    H = L_star.T @ L_star
    return -float(gain) * np.linalg.solve(H + float(mu) * np.diag(np.diag(H)), L_star.T @ e)


class PhotometricVS:
    """The law at a fixed damping: ``control(e)`` (B, N) -> (B, 6) twists, with (H* + mu diag(H*))^-1 L*^T
    computed once from L* (N, 6).

    Args:
        L_star: the desired image's luminance interaction matrix (N, 6).
        gain: lambda (1/s), > 0.
        mu: the Levenberg-Marquardt damping, >= 0 (0: Gauss-Newton).
    """

    def __init__(self, L_star: np.ndarray, gain: float, mu: float) -> None:
        L = as_array(L_star, "L_star")
        if L.ndim != 2 or L.shape[1] != 6 or L.shape[0] < 6:
            raise ValueError(f"L_star must have shape (N, 6) with N >= 6, got {L.shape}")
        self.gain = as_float(gain, "gain", low=0.0, high=1e4, low_open=True)
        self.mu = as_float(mu, "mu", low=0.0, high=1e3)
        H = L.T @ L
        self._solve = np.linalg.inv(H + self.mu * np.diag(np.diag(H))) @ L.T

    def __repr__(self) -> str:
        return f"PhotometricVS(gain={self.gain!r}, mu={self.mu!r})"

    def control(self, e: np.ndarray) -> np.ndarray:
        """The twists (B, 6) of luminance errors e = I - I* (B, N)."""
        return -self.gain * e @ self._solve.T
