"""The link between the ground station and the vehicle as part of the DOB's model.

The DOB compares the acceleration the vehicle measured with the one its model says the
commands sent should give. Between the two lie the uplink (the target to the vehicle),
the vehicle's own loop and the downlink (the state back): a round trip. A model fitted
over one link (an identification flies the whole chain) is off by the change of the
round trip when flown over another, and the thesis's robust-stability analysis says an
unmodelled delay is exactly what destroys the DOB. This module re-targets a model to
the link measured now, as plain values (no I/O, no time):

    model_delay_s'    = model_delay_s + (round_trip_s − round_trip_at_fit_s)   (≥ 0)
    analysis_delay_s' = analysis_delay_s + max(0, jitter_s − jitter_at_fit_s)
                        + LINK_ESTIMATE_SHARE · |round_trip_s − round_trip_at_fit_s|
    q_tau_s'          = q_tau_s while ‖Δ·Q‖∞ at analysis_delay_s' ≤ LINK_MARGIN, else
                        tau_recommended_delay(analysis_delay_s', LINK_MARGIN)

The modelled part follows the measured delay; the link's variation (its jitter above the
one the fit saw) and a share of the change itself (the estimate's own error) are left to
τ. The model's τ was chosen with its own margin (‖Δ·Q‖∞ ≤ 0.5 for its unmodelled delay);
the link's measured spread may use the margin up to :data:`LINK_MARGIN` before τ is
raised, and τ is never below the small-gain bound (‖Δ·Q‖∞ < 1) for the delay measured
now. The controller checks τ again when it takes the model
(:meth:`hexdob_gcs.control.controller.Controller.set_model`: the ‖Δ·Q‖∞ bound refuses, the
full-loop bound warns, as for a configured model).

Measured (``bench --link-faults radio40 --link-clock realtime``, thesis-sines, the shipped
thesis model on the bundled SITL, clean 0.168 m RMS): as configured 0.489 m; the link
modelled and τ kept (0.096 s) 0.244 m; τ 0.120 s 0.284 m; τ 0.149 s (the full-loop bound
for the link's spread budgeted as 40 ms) 0.330 m; τ 0.2 s 0.434 m. A τ raised beyond what
the delay needs costs more than the delay it guards against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hexdob_gcs.control.stability import (
    DEFAULT_MARGIN,
    hinf_delay,
    tau_min_delay,
    tau_recommended_delay,
)

#: Share of a change of the round trip left to τ (the estimate's error, s/s).
LINK_ESTIMATE_SHARE = 0.1
#: ‖Δ·Q‖∞ the link's spread may take the model's τ to before τ is raised (the model's own
#: margin is :data:`~hexdob_gcs.control.stability.DEFAULT_MARGIN`, the stability bound 1).
LINK_MARGIN = 0.7
#: A re-target is worth it when the round trip moved by more than this (s) ...
MIN_CHANGE_S = 0.010
#: ... or by more than this share of the one the model flies now ...
MIN_CHANGE_SHARE = 0.15
#: ... or by more than this share of the link's own spread (a time-division radio's round
#: trip swings by a transmit window from one answer to the next: that is its spread, in τ,
#: not a change of the delay to chase).
MIN_CHANGE_JITTER_SHARE = 0.5


@dataclass(frozen=True, slots=True)
class LinkModel:
    """The DOB's delays and τ for one link (s).

    Attributes
    ----------
    model_delay_s : float
        Pure delay the observer models in its command path.
    analysis_delay_s : float
        Unmodelled delay Td of the τ checks.
    q_tau_s : float
        Q-filter time constant.
    round_trip_s, jitter_s : float
        The link it is made for: round trip (up + down) and its spread (p95 − median).
    """

    model_delay_s: float
    analysis_delay_s: float
    q_tau_s: float
    round_trip_s: float
    jitter_s: float

    @property
    def tau_min_s(self) -> float:
        """The small-gain bound for ``analysis_delay_s`` (s)."""
        return tau_min_delay(self.analysis_delay_s)


def _finite(name: str, v: float, lo: float = 0.0) -> float:
    if not (isinstance(v, int | float) and math.isfinite(v) and v >= lo):
        raise ValueError(f"{name} = {v!r}: must be a finite number >= {lo:g}")
    return float(v)


def retarget(base: LinkModel, round_trip_s: float, jitter_s: float, *, margin: float = DEFAULT_MARGIN,
             a0: float = 1.0, a1: float = 2.0) -> LinkModel:
    """``base`` (a model and the link it was fitted over) re-targeted to the link measured now.

    Parameters
    ----------
    base : LinkModel
        The model as fitted (or as configured) and the link it was flown over.
    round_trip_s, jitter_s : float
        The link now: round trip (s) and its spread (s).
    margin, a0, a1 : float
        The ‖Δ·Q‖∞ margin the model's τ was chosen with (the link may use it up to
        ``max(margin, LINK_MARGIN)``), and the Q filter's coefficients.

    Returns
    -------
    LinkModel
        The delays and τ for the link now (``base`` itself for the same link).
    """
    rt = _finite("round_trip_s", round_trip_s)
    jit = _finite("jitter_s", jitter_s)
    change = rt - base.round_trip_s
    md = max(0.0, base.model_delay_s + change)
    an = base.analysis_delay_s + max(0.0, jit - base.jitter_s) + LINK_ESTIMATE_SHARE * abs(change)
    an = round(an, 4)
    tau = base.q_tau_s
    limit = max(margin, LINK_MARGIN)
    if an > base.analysis_delay_s and hinf_delay(an, tau, a0, a1, n=1500) > limit:
        tau = max(tau, tau_recommended_delay(an, a0, a1, limit))
    return LinkModel(round(md, 4), an, tau, rt, jit)


def worth_retargeting(flown: LinkModel, round_trip_s: float, jitter_s: float) -> bool:
    """The link measured now differs enough from the one ``flown`` is made for: the round
    trip by more than :data:`MIN_CHANGE_S`, :data:`MIN_CHANGE_SHARE` of it and
    :data:`MIN_CHANGE_JITTER_SHARE` of the spread, or the spread grown by more than
    :data:`MIN_CHANGE_S` and a quarter of it (a growing spread only ever raises τ)."""
    if not (math.isfinite(round_trip_s) and math.isfinite(jitter_s)):
        return False
    moved = abs(round_trip_s - flown.round_trip_s)
    spread = max(jitter_s, flown.jitter_s)
    return (moved > max(MIN_CHANGE_S, MIN_CHANGE_SHARE * flown.round_trip_s, MIN_CHANGE_JITTER_SHARE * spread)
            or jitter_s - flown.jitter_s > max(MIN_CHANGE_S, 0.25 * flown.jitter_s))
