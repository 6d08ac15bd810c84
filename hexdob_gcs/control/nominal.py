"""Nominal inner-loop models Λn(s): what the vehicle's attitude loop does to a command.

Three forms:

- :func:`pid_attitude_loop`: thesis eq. 2.18, the closed loop of an attitude PID on a
  rigid axis of inertia J: ``Λn(s) = (D s² + P s + I) / (J s³ + D s² + P s + I)``.
  Relative degree 1. With the defaults (J = 0.0282 kg·m², P = 8.46, I = 28.2,
  D = 0.846) the denominator is ``J (s + 10)³``.
- :func:`first_order_lag`: ``Λn(s) = 1 / (T s + 1)``, relative degree 1, for an inner
  loop known only from data (step response, ``identify``).
- :func:`second_order`: ``Λn(s) = ωn² / (s² + 2ζωn s + ωn²)``, relative degree 2. With
  the DOB's second-order Q, ``Q·Λn⁻¹`` is then biproper (equal degrees): still
  realisable, with a direct feedthrough.

No form carries a transport delay: the pure delay of the inner loop is a separate
number. The part of it the DOB models (``model_delay_s``, put into its command path,
see :mod:`hexdob_gcs.control.dob`) and the part left unmodelled (the Td of
``Δ = e^(−s·Td) − 1`` in :mod:`hexdob_gcs.control.stability`) are both given next to
the model, not inside it.

The DOB works in the acceleration domain: with small tilt ``a ≈ G(‖a‖, ψ)·Θ`` and G
constant over the filter's memory, ``G⁻¹ Λn⁻¹ G = Λn⁻¹`` (the same scalar model on roll
and pitch), so Λn⁻¹ maps achieved acceleration to commanded acceleration exactly as it
maps achieved to desired attitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexdob_gcs.control.lti import TransferFunction


@dataclass(frozen=True)
class NominalModel:
    """A nominal inner-loop model (a plain value: hashable, comparable).

    Attributes
    ----------
    tf : TransferFunction
        Λn(s), command (acceleration or attitude) to achieved. The forms built here have
        unit DC gain; any stable, minimum-phase, strictly proper or biproper Λn is
        accepted by the DOB (for example a fitted one).
    kind : str
        ``"pid"``, ``"lag"``, ``"second-order"`` or a caller's label (``"custom"``).
    params : tuple of (str, float)
        The parameters the model was built from, with units in the names (for display
        and logs), e.g. ``(("time_constant_s", 0.1),)``.
    """

    tf: TransferFunction
    kind: str
    params: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if not all(math.isfinite(c) for c in (*self.tf.num, *self.tf.den)):
            raise ValueError(f"nominal model {self.kind!r} has non-finite coefficients")
        if len(self.tf.num) > len(self.tf.den):
            raise ValueError(f"nominal model {self.kind!r} is improper (more zeros than poles)")
        if np.any(self.tf.poles().real >= 0.0):
            raise ValueError(f"nominal model {self.kind!r} is not stable (a pole with Re >= 0)")
        zeros = np.roots(self.tf.num) if len(self.tf.num) > 1 else np.zeros(0)
        if np.any(zeros.real >= 0.0):
            raise ValueError(
                f"nominal model {self.kind!r} has a zero with Re >= 0: Λn⁻¹ would be unstable "
                "and the DOB cannot invert it"
            )

    @property
    def relative_degree(self) -> int:
        """``deg den − deg num`` (1 for pid and lag, 2 for second-order)."""
        return len(self.tf.den) - len(self.tf.num)

    def describe(self) -> str:
        """One line: kind and parameters (``lag time_constant_s=0.1``)."""
        ps = " ".join(f"{k}={v:.4g}" for k, v in self.params)
        return f"{self.kind} {ps}".strip()


def _positive(name: str, v: float) -> float:
    if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
        raise ValueError(f"nominal model {name} must be positive and finite, got {v!r}")
    return float(v)


def pid_attitude_loop(
    inertia_kg_m2: float, p_gain: float, i_gain: float, d_gain: float
) -> NominalModel:
    """Λn of eq. 2.18 from the attitude PID gains (N·m/rad, N·m/(rad·s), N·m·s/rad) and J.

    Raises ``ValueError`` when the closed loop is not stable (Routh-Hurwitz on the cubic)
    or the gains are not positive: Λn⁻¹ must be stable for the DOB.
    """
    for name, v in (("inertia_kg_m2", inertia_kg_m2), ("p_gain", p_gain), ("i_gain", i_gain),
                    ("d_gain", d_gain)):
        _positive(name, v)
    # Routh-Hurwitz for J s^3 + D s^2 + P s + I: all positive and D·P > J·I.
    if d_gain * p_gain <= inertia_kg_m2 * i_gain:
        raise ValueError(
            f"attitude loop J={inertia_kg_m2}, P={p_gain}, I={i_gain}, D={d_gain} is unstable "
            "(needs D·P > J·I)"
        )
    tf = TransferFunction.of([d_gain, p_gain, i_gain], [inertia_kg_m2, d_gain, p_gain, i_gain])
    return NominalModel(tf=tf, kind="pid", params=(
        ("inertia_kg_m2", float(inertia_kg_m2)), ("p_gain", float(p_gain)),
        ("i_gain", float(i_gain)), ("d_gain", float(d_gain))))


def first_order_lag(time_constant_s: float) -> NominalModel:
    """Λn(s) = 1/(T s + 1), ``time_constant_s`` = T (s)."""
    t = _positive("time_constant_s", time_constant_s)
    return NominalModel(tf=TransferFunction.of([1.0], [t, 1.0]), kind="lag",
                        params=(("time_constant_s", t),))


def second_order(omega_rad_s: float, zeta: float) -> NominalModel:
    """Λn(s) = ωn² / (s² + 2ζωn s + ωn²): natural frequency ``omega_rad_s`` (rad/s), damping ζ.

    ζ must be positive (a stable model); ζ < 1 is underdamped, ζ ≥ 1 two real poles.
    """
    w = _positive("omega_rad_s", omega_rad_s)
    z = _positive("zeta", zeta)
    tf = TransferFunction.of([w * w], [1.0, 2.0 * z * w, w * w])
    return NominalModel(tf=tf, kind="second-order", params=(("omega_rad_s", w), ("zeta", z)))
