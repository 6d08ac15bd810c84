"""Nominal inner-loop models Λn(s): what the vehicle's attitude loop does to a command.

Two forms:

- :func:`pid_attitude_loop`: thesis eq. 2.18, the closed loop of an attitude PID on a
  rigid axis of inertia J: ``Λn(s) = (D s² + P s + I) / (J s³ + D s² + P s + I)``.
  Relative degree 1. With the defaults (J = 0.0282 kg·m², P = 8.46, I = 28.2,
  D = 0.846) the denominator is ``J (s + 10)³``.
- :func:`first_order_lag`: ``Λn(s) = 1 / (T s + 1)`` for an inner loop known only from
  data (step response). Its transport delay is *not* in Λn: it is the pure delay the
  robust-stability analysis puts into ``Δ = e^(−s·Td) − 1`` (see
  :attr:`NominalModel.extra_delay_s`).

The DOB works in the acceleration domain: with small tilt ``a ≈ G(‖a‖, ψ)·Θ`` and G
constant over the filter's memory, ``G⁻¹ Λn⁻¹ G = Λn⁻¹`` (the same scalar model on roll
and pitch), so Λn⁻¹ maps achieved acceleration to commanded acceleration exactly as it
maps achieved to desired attitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hexdob_gcs.control.lti import TransferFunction


@dataclass(frozen=True)
class NominalModel:
    """A nominal inner-loop model.

    Attributes
    ----------
    tf : TransferFunction
        Λn(s), command (acceleration or attitude) to achieved, unit DC gain.
    extra_delay_s : float
        Transport delay the model leaves out (s); the stability analysis adds it to the
        configured Td.
    kind : str
        ``"pid"`` or ``"lag"``.
    """

    tf: TransferFunction
    extra_delay_s: float
    kind: str


def pid_attitude_loop(
    inertia_kg_m2: float, p_gain: float, i_gain: float, d_gain: float
) -> NominalModel:
    """Λn of eq. 2.18 from the attitude PID gains (N·m/rad, N·m/(rad·s), N·m·s/rad) and J.

    Raises ``ValueError`` when the closed loop is not stable (Routh-Hurwitz on the cubic)
    or the gains are not positive: Λn⁻¹ must be stable for the DOB.
    """
    for name, v in (("inertia_kg_m2", inertia_kg_m2), ("p_gain", p_gain), ("i_gain", i_gain),
                    ("d_gain", d_gain)):
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"nominal model {name} must be positive and finite, got {v!r}")
    # Routh-Hurwitz for J s^3 + D s^2 + P s + I: all positive and D·P > J·I.
    if d_gain * p_gain <= inertia_kg_m2 * i_gain:
        raise ValueError(
            f"attitude loop J={inertia_kg_m2}, P={p_gain}, I={i_gain}, D={d_gain} is unstable "
            "(needs D·P > J·I)"
        )
    tf = TransferFunction.of([d_gain, p_gain, i_gain], [inertia_kg_m2, d_gain, p_gain, i_gain])
    return NominalModel(tf=tf, extra_delay_s=0.0, kind="pid")


def first_order_lag(time_constant_s: float, delay_s: float = 0.0) -> NominalModel:
    """Λn(s) = 1/(T s + 1); ``delay_s`` is carried for the Δ of the stability analysis."""
    if not (math.isfinite(time_constant_s) and time_constant_s > 0.0):
        raise ValueError(f"lag time constant must be positive, got {time_constant_s!r}")
    if not (math.isfinite(delay_s) and delay_s >= 0.0):
        raise ValueError(f"lag delay must be >= 0, got {delay_s!r}")
    return NominalModel(
        tf=TransferFunction.of([1.0], [time_constant_s, 1.0]), extra_delay_s=delay_s, kind="lag"
    )
