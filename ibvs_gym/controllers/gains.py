"""Control gains: constant, or adaptive as in ViSP's vpAdaptiveGain."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ibvs_gym._checks import as_array, as_float
from ibvs_gym.controllers.kernels import gain_values


@dataclass(frozen=True)
class AdaptiveGain:
    """A gain that is high near convergence and low far from it.

    lambda(x) = (l0 - linf) * exp(-slope0 * x / (l0 - linf)) + linf, evaluated on x = ||L^+ e||_inf
    by IBVS (as ViSP's vpServo does), so lambda(0) = l0, lambda(inf) = linf and lambda'(0) = -slope0.

    Args:
        gain_at_zero: l0, the gain when the error vanishes (> 0).
        gain_at_inf: linf, the gain for a very large error (> 0, <= gain_at_zero).
        slope_at_zero: slope0, minus the slope of lambda at zero (>= 0).

    References:
        ViSP, vpAdaptiveGain::initStandard and vpAdaptiveGain::value.
    """

    gain_at_zero: float
    gain_at_inf: float
    slope_at_zero: float

    def __post_init__(self) -> None:
        for name in ("gain_at_zero", "gain_at_inf", "slope_at_zero"):
            object.__setattr__(self, name, as_float(getattr(self, name), name, low=0.0, high=1e6, unit="1/s"))
        if self.gain_at_inf <= 0:
            raise ValueError(f"gain_at_inf must be > 0, got {self.gain_at_inf}")
        if self.gain_at_inf > self.gain_at_zero:
            raise ValueError(f"gain_at_inf ({self.gain_at_inf}) must not exceed gain_at_zero ({self.gain_at_zero})")

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        """The gain at error magnitude(s) x >= 0."""
        x = as_array(x, "x")
        if not (np.isfinite(x).all() and (x >= 0).all()):
            raise ValueError("x: error magnitudes must be finite and >= 0")
        flat = np.ascontiguousarray(x.reshape(-1))
        a = self.gain_at_zero - self.gain_at_inf
        return gain_values(a, self.gain_at_inf, self.slope_at_zero, flat).reshape(x.shape)

    @property
    def kernel_parameters(self) -> tuple[float, float, float]:
        """(gain0, gain_inf, slope0) as the compiled laws take them."""
        return self.gain_at_zero, self.gain_at_inf, self.slope_at_zero


Gain = float | AdaptiveGain


def check_gain(gain: object, name: str = "gain") -> Gain:
    """Validate a constant (finite, > 0) or adaptive gain."""
    if isinstance(gain, AdaptiveGain):
        return gain
    if isinstance(gain, bool) or not isinstance(gain, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a positive float or an AdaptiveGain, got {gain!r:.60}")
    return as_float(gain, name, low=0.0, high=1e6, low_open=True, unit="1/s")


def gain_parameters(gain: Gain) -> tuple[float, float, float]:
    """(gain0, gain_inf, slope0) of a constant or adaptive gain, as the compiled laws take them."""
    return gain.kernel_parameters if isinstance(gain, AdaptiveGain) else (gain, gain, 0.0)


def evaluate_gain(gain: Gain, x: np.ndarray) -> np.ndarray:
    """Gain per batch row for error magnitudes x (B,)."""
    if isinstance(gain, AdaptiveGain):
        return gain(x)
    return np.full(x.shape, gain)


def check_constant_gain(gain: object, name: str = "gain") -> float:
    """A constant gain: a finite float > 0 (1/s), for the laws that take no AdaptiveGain."""
    if isinstance(gain, bool) or not isinstance(gain, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a positive float (1/s), got {gain!r:.60}")
    return as_float(gain, name, low=0.0, high=1e6, low_open=True, unit="1/s")


def gain_to_json(gain: Gain) -> float | dict[str, float]:
    """A gain as JSON: a number, or an AdaptiveGain's three parameters by name (the tuned tables' form)."""
    if isinstance(gain, AdaptiveGain):
        return {"gain_at_zero": gain.gain_at_zero, "gain_at_inf": gain.gain_at_inf, "slope_at_zero": gain.slope_at_zero}
    return float(gain)


def gain_from_json(value: Any) -> Gain:
    """The inverse of gain_to_json (checked by the gain's own constructor)."""
    if isinstance(value, dict):
        if set(value) != {"gain_at_zero", "gain_at_inf", "slope_at_zero"}:
            raise ValueError(f"gain: an adaptive gain needs gain_at_zero, gain_at_inf, slope_at_zero, got {value!r}")
        return AdaptiveGain(**value)
    return float(value)
