"""The DOB's Q-filter (thesis eq. 4.4 with k = 0, l = 2).

``Q(s) = a0 / ((τs)² + a1·τs + a0)``: unit DC gain, relative degree 2 (one more than the
nominal model Λn, so ``Q·Λn⁻¹`` is proper). The thesis uses ``a0 = 1, a1 = 2``: a double
real pole at ``-1/τ`` (critically damped, no resonance peak).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from hexdob_gcs.control.lti import TransferFunction


@dataclass(frozen=True)
class QFilterSpec:
    """Q-filter parameters: time constant ``tau_s`` (s) and coefficients ``a0 > 0, a1 > 0``."""

    tau_s: float
    a0: float = 1.0
    a1: float = 2.0

    def __post_init__(self) -> None:
        for name in ("tau_s", "a0", "a1"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"Q-filter {name} must be a positive finite number, got {v!r}")

    def tf(self) -> TransferFunction:
        """``Q(s)`` as a transfer function."""
        return q_tf(self.tau_s, self.a0, self.a1)

    def bandwidth_rad_s(self) -> float:
        """The -3 dB angular frequency of ``|Q(jω)|`` (rad/s)."""
        return q_bandwidth_rad_s(self.tau_s, self.a0, self.a1)


def q_tf(tau_s: float, a0: float = 1.0, a1: float = 2.0) -> TransferFunction:
    """``Q(s) = a0 / (τ² s² + a1 τ s + a0)``."""
    return TransferFunction.of([a0], [tau_s * tau_s, a1 * tau_s, a0])


def q_mag(w_rad_s: np.ndarray, tau_s: float, a0: float = 1.0, a1: float = 2.0) -> np.ndarray:
    """``|Q(jω)|`` in closed form (vectorised, cheap)."""
    x = np.asarray(w_rad_s, dtype=float) * tau_s
    return np.asarray(a0 / np.sqrt((a0 - x * x) ** 2 + (a1 * x) ** 2), dtype=float)


def q_bandwidth_rad_s(tau_s: float, a0: float = 1.0, a1: float = 2.0) -> float:
    """Highest ω with ``|Q(jω)| >= 1/√2`` (rad/s); for a0=1, a1=2 it is ``√(√2−1)/τ``.

    ``|Q|`` falls as ``1/(τω)²`` at high frequency, so the last crossing is bracketed.
    """
    target = 1.0 / math.sqrt(2.0)
    hi = 10.0 * math.sqrt(a0) / tau_s
    while float(q_mag(np.array([hi]), tau_s, a0, a1)[0]) > target:
        hi *= 10.0
    grid = np.logspace(math.log10(hi) - 6.0, math.log10(hi), 4000)
    mags = q_mag(grid, tau_s, a0, a1)
    above = np.nonzero(mags >= target)[0]
    if above.size == 0:
        lo = grid[0] * 1e-3
    else:
        lo = float(grid[above[-1]])
    hi2 = float(grid[min(above[-1] + 1, grid.size - 1)]) if above.size else float(grid[0])
    return float(
        optimize.brentq(lambda w: float(q_mag(np.array([w]), tau_s, a0, a1)[0]) - target, lo, hi2)
    )
