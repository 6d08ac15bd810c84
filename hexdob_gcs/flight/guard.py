"""The model guard in flight: catch a DOB whose model does not fit the vehicle, and act.

:func:`install` (``connect`` calls it for every flight) puts a
:class:`~hexdob_gcs.control.guard.ModelGuard` on the control loop's samples. While the
DOB is flown, each period feeds it d̂ and whether the command hit the tilt limit; when
it trips (d̂ ringing in the inner loop's band, see :mod:`hexdob_gcs.control.guard`):

1. **raise τ** to the safe τ of the identification step (the τ that keeps
   ``‖Δ·Q‖∞`` within the margin for ``safe_delay_s`` of unmodelled delay:
   :func:`hexdob_gcs.flight.excite.safe_tau_s`), bumplessly, and watch again;
2. if it trips again (or τ was already that slow), **switch the DOB off**:
   :meth:`Vehicle.inhibit_dob <hexdob_gcs.flight.vehicle.Vehicle.inhibit_dob>` ramps it
   out bumplessly and keeps it off whatever later steps ask; the cascade holds alone,
   its integrator handed the wind the DOB was cancelling (d̂'s slow mean:
   ``Controller.set_dob_hand_back``), so it does not have to wind up again.

Each action is reported (:meth:`Vehicle.report`: the ``fly`` summary's events and a
``model guard: …`` line, STATUSTEXT in the tlog; a WARNING log record, which the
console's log panel shows) and offers to re-identify. When the DOB is allowed again
(:meth:`Vehicle.allow_dob`, e.g. after a new model was fitted) the guard watches it afresh.

The listener runs in the loop, once a period: a few float operations, nothing
allocated. A failure inside it is logged once and switches the guard off; it never
stops the loop.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Callable
from typing import Any

from hexdob_gcs.control.guard import GuardSpec, ModelGuard
from hexdob_gcs.flight.excite import safe_tau_s
from hexdob_gcs.flight.loop import LoopSample

log = logging.getLogger(__name__)

#: The unmodelled delay (s) the raised τ is safe for: the identification step's default
#: (``ExciteSpec.safe_delay_s``), the τ the app flies an unknown model with.
SAFE_DELAY_S = 0.3
#: How to re-identify, in the guard's reports.
REIDENTIFY = "re-identify: press i in the console, or fly --identify"
#: Event kind of the guard's reports (the DOB-off one comes through ``inhibit_dob``: "model").
EVENT_KIND = "guard"


def _noop() -> None:
    return None


def install(vehicle: Any, *, spec: GuardSpec | None = None, safe_delay_s: float = SAFE_DELAY_S,
            on_action: Callable[[str, str], None] | None = None) -> Callable[[], None]:
    """Watch ``vehicle``'s DOB (see the module doc); returns the function that removes it.

    A controller without a DOB (``pid``), or the ``oracle``, is not watched. ``on_action``
    is called with (``"tau"`` or ``"off"``, the report's text) after each action.
    """
    ctrl = vehicle.loop.controller
    if not getattr(ctrl, "has_dob", False) or getattr(ctrl, "is_oracle", False):
        return _noop
    guard = Guard(vehicle, ctrl, spec if spec is not None else GuardSpec(), safe_delay_s, on_action)
    remove: Callable[[], None] = vehicle.loop.add_sample_listener(guard.on_sample)
    return remove


class Guard:
    """The listener :func:`install` puts on the loop, and its two actions."""

    def __init__(self, vehicle: Any, ctrl: Any, spec: GuardSpec, safe_delay_s: float,
                 on_action: Callable[[str, str], None] | None = None) -> None:
        self.vehicle = vehicle
        self.ctrl = ctrl
        self.detector = ModelGuard(float(ctrl.dt_s), spec)
        self.safe_delay_s = float(safe_delay_s)
        self.on_action = on_action
        self.stage = 0  # 0 watching, 1 τ raised (watching), 2 DOB off
        self.disabled = False
        self.actions: list[tuple[float, str, str]] = []  # (vehicle time s, "tau" | "off", text)

    def on_sample(self, s: LoopSample) -> None:
        if self.disabled:
            return
        try:
            self._period(s)
        except Exception as exc:  # never the loop's problem: say so once, stop watching
            self.disabled = True
            log.error("model guard failed (%r): it is off for the rest of this flight", exc)

    def _period(self, s: LoopSample) -> None:
        d = s.diag
        if self.stage == 2:
            if self.vehicle.dob_inhibited:
                return
            self.stage = 0  # allowed again (a new model): watch it afresh
            self.detector.reset()
        active = d is not None and s.engaged and d.dob_enabled
        if not active or d is None:
            self.detector.update(0.0, 0.0, False, active=False)
            return
        dt = self.ctrl.dt_s
        if dt != self.detector.dt_s:
            self.detector.set_period(float(dt))
        if self.detector.update(d.d_hat_m_s2[0], d.d_hat_m_s2[1], d.tilt_saturated):
            self._act(s.t_s)

    def _signature(self) -> str:
        det = self.detector
        f = det.frequency_hz
        at = f" at {f:.1f} Hz" if math.isfinite(f) and f > 0.0 else ""
        return (f"d^ ringing{at}, {det.ring_m_s2:.1f} m/s2 RMS in the {det.spec.band_lo_hz:g}-"
                f"{det.spec.band_hi_hz:g} Hz band (limit {det.spec.ring_limit_m_s2:g}), tilt at its "
                f"limit {100.0 * det.saturation:.0f} % of the time")

    def _act(self, t_s: float) -> None:
        sig = self._signature()
        if self.stage == 0:
            tau0 = float(self.ctrl.q_tau_s)
            tau = safe_tau_s(self.ctrl, self.safe_delay_s)
            if tau is not None:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # a slower τ: only safer
                    self.ctrl.set_q_tau(tau)
                text = (f"model guard: tau {tau0:.3f} -> {tau:.3f} s, the DOB's model does not fit "  # 50: STATUSTEXT
                        f"this vehicle ({sig}, t = {t_s:.1f} s); {REIDENTIFY}")
                self.stage = 1
                self.detector.rearm()
                self._record(t_s, "tau", text)
                self.vehicle.report(EVENT_KIND, text, 4)
                return
        # the first 50 characters are the tlog's STATUSTEXT
        text = (f"model guard: DOB off, its model does not fit: the cascade holds alone ({sig}, "
                f"t = {t_s:.1f} s{', with tau raised' if self.stage == 1 else ''}); {REIDENTIFY}")
        self.stage = 2
        if hasattr(self.ctrl, "set_dob_hand_back"):  # the wind to the cascade's integrator
            self.ctrl.set_dob_hand_back(self.detector.d_hat_mean_m_s2)
        self._record(t_s, "off", text)
        self.vehicle.inhibit_dob(text, 4)

    def _record(self, t_s: float, what: str, text: str) -> None:
        self.actions.append((t_s, what, text))
        log.warning("%s", text)
        if self.on_action is not None:
            self.on_action(what, text)
