"""Keep the DOB's model on the link measured now (issue 19): the round trip between the app
and the vehicle is part of the delay the DOB models.

:class:`LinkModelKeeper` runs beside the control loop. Every :data:`CHECK_S` it reads the
link's measured round trip and jitter (:meth:`VehicleLink.link_quality`, from TIMESYNC),
and when they moved enough (:func:`hexdob_gcs.control.linkdelay.worth_retargeting`)
re-targets the controller's model (:func:`hexdob_gcs.control.linkdelay.retarget`): the
modelled delay follows the round trip, τ covers the link's spread, never below the
small-gain bound for the delay measured now; the full-loop bound is computed in a thread
(a link no τ keeps stable over turns the DOB off), then the switch is the controller's own
bumpless :meth:`set_model`, whose checks refuse a τ below the bound and warn below the
full-loop one. A rising
delay is taken at once; a falling one only once it has held for :data:`FALL_HOLD_S`.

The *base* is the model as fitted (or configured) and the link it was made for: a stored
model's measured link, else loopback (a round trip of 0: the shipped and given models are
made on loopback). A model the controller takes from elsewhere (an identification in
flight, which flies the whole chain over the link now; the guard's raised τ) becomes the
new base, made for the link measured when it was set.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
import warnings
from collections.abc import Callable
from typing import Any

from hexdob_gcs.control.linkdelay import LinkModel, retarget, worth_retargeting
from hexdob_gcs.control.stability import outer_loop_tf, tau_min_full_loop

log = logging.getLogger(__name__)

#: How often the keeper looks at the link (s, wall clock).
CHECK_S = 0.5
#: A lower delay is taken only once measured this long (s): a radio's delay falls and rises.
FALL_HOLD_S = 3.0


def link_now(link: Any) -> tuple[float, float] | None:
    """The link's round trip and its spread (s) as measured now, or None (not measured).

    Both from TIMESYNC: the round trip (the median of the last answers) and its p95 over
    the last minute less that median. The states' one-way ages are not used for the
    spread: they carry the vehicle's own scheduling of its streams as well, which is no
    delay of the loop's commands."""
    try:
        q = link.link_quality() if hasattr(link, "link_quality") else None
    except Exception:  # a meter that fails is a link not measured, never a stop
        log.debug("link_quality failed", exc_info=True)
        return None
    if q is None or getattr(q, "source", "") == "rtt-only":
        # rtt-only: the vehicle's clock does not run at the wall's (a sped-up or lockstep
        # SITL): a round trip on the wall clock is no delay on the vehicle's
        return None
    rt, spread = round_trip_spread(q)
    if not (math.isfinite(rt) and rt >= 0.0):
        return None
    return rt, (spread if math.isfinite(spread) else 0.0)


def round_trip_spread(q: Any) -> tuple[float, float]:
    """A :class:`~hexdob_gcs.types.LinkQuality`'s TIMESYNC round trip and its spread (p95 −
    median, ≥ 0), s; NaN where not measured."""
    rt = float(getattr(q, "rtt_s", math.nan))
    p95 = float(getattr(q, "rtt_p95_s", math.nan))
    return rt, (max(0.0, p95 - rt) if math.isfinite(p95) and math.isfinite(rt) else math.nan)


def _flown(ctrl: Any, round_trip_s: float, jitter_s: float) -> LinkModel:
    return LinkModel(float(ctrl.model_delay_s), float(ctrl.analysis_delay_s), float(ctrl.q_tau_s),
                     round_trip_s, jitter_s)


def _same(a: LinkModel, b: LinkModel) -> bool:
    return all(abs(x - y) < 1e-9 for x, y in ((a.model_delay_s, b.model_delay_s),
                                              (a.analysis_delay_s, b.analysis_delay_s), (a.q_tau_s, b.q_tau_s)))


class LinkModelKeeper:
    """Re-target the controller's model to the link (see the module docstring).

    Parameters
    ----------
    controller : Controller
        The loop's controller (its ``set_model`` is called between two periods).
    link : VehicleLink
        Gives ``link_quality()``.
    made_for : (float, float)
        Round trip and jitter (s) of the link the controller's model was made for.
    report : callable
        ``report(kind, text, severity)`` (the vehicle's event sink).
    inhibit, allow : callable
        Hold the DOB off (a link no τ keeps stable over) and let it in again (the vehicle's
        :meth:`inhibit_dob` / :meth:`allow_dob`).
    clock : callable
        Monotonic seconds (a test's own clock).
    """

    def __init__(self, controller: Any, link: Any, made_for: tuple[float, float] = (0.0, 0.0), *,
                 report: Callable[[str, str, int], None] | None = None,
                 inhibit: Callable[[str], None] | None = None, allow: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.controller = controller
        self.link = link
        self._report = report or (lambda kind, text, sev: None)
        self._inhibit_cb = inhibit
        self._allow_cb = allow
        self._inhibited = False
        self._clock = clock
        self.base = _flown(controller, *made_for)
        self.flown = self.base
        self._fall_since = math.nan
        self.changes: list[dict[str, Any]] = []  # each re-target: time, link, delays, tau

    def _inhibit(self, reason: str) -> None:
        if self._inhibit_cb is not None and not self._inhibited:
            self._inhibit_cb(reason)
        self._inhibited = True

    def _allow(self) -> None:
        if self._allow_cb is not None and self._inhibited:
            self._allow_cb("the link allows the DOB again")
        self._inhibited = False

    def rebase_if_changed(self, round_trip_s: float, jitter_s: float) -> None:
        """A model the controller took from elsewhere is the new base, made for the link
        measured now (an identification fits the whole chain over it; the guard raises τ
        on the model flown for it)."""
        now = _flown(self.controller, round_trip_s, jitter_s)
        if not _same(now, self.flown):
            self.base = self.flown = now

    def wanted(self, round_trip_s: float, jitter_s: float) -> LinkModel | None:
        """The model for the link measured now, when it is worth switching to (None: keep)."""
        self.rebase_if_changed(round_trip_s, jitter_s)
        if not worth_retargeting(self.flown, round_trip_s, jitter_s):
            self._fall_since = math.nan
            return None
        if round_trip_s < self.flown.round_trip_s and jitter_s <= self.flown.jitter_s + 1e-3:
            t = self._clock()
            if not math.isfinite(self._fall_since):
                self._fall_since = t
            if t - self._fall_since < FALL_HOLD_S:
                return None
        self._fall_since = math.nan
        ctrl = self.controller
        return retarget(self.base, round_trip_s, jitter_s, margin=float(ctrl.margin))

    async def step(self) -> LinkModel | None:
        """One look at the link; returns the model switched to, if any."""
        now = link_now(self.link)
        if now is None:
            return None
        target = self.wanted(*now)
        if target is None:
            return None
        bound = await asyncio.to_thread(self._full_loop_bound, target)
        return self._switch(target, bound)

    def _full_loop_bound(self, m: LinkModel) -> float:
        """The full-loop τ bound for ``m`` (s; inf when none keeps it stable), computed here
        in a thread so that :meth:`Controller.set_model`'s own check of it is quick."""
        ctrl = self.controller
        try:
            g = ctrl.gains
            outer = outer_loop_tf(g.xy_p, g.xy_vel_p, g.xy_vel_i, g.xy_vel_d, g.vel_deriv_lpf_hz)
            return float(tau_min_full_loop(m.analysis_delay_s, ctrl.nominal.tf, outer,
                                           model_delay_s=m.model_delay_s))
        except ValueError:  # no τ keeps the full loop stable for this delay
            return math.inf

    def _switch(self, m: LinkModel, full_loop_s: float) -> LinkModel | None:
        ctrl = self.controller
        old = self.flown
        if not math.isfinite(full_loop_s):
            self._report("link", f"link round trip {m.round_trip_s * 1e3:.0f} ms: no τ keeps the DOB stable "
                                 "with the position loop closed; the DOB is turned off", 4)
            self._inhibit(f"link round trip {m.round_trip_s * 1e3:.0f} ms: no τ keeps the DOB stable")
            self.flown = LinkModel(old.model_delay_s, old.analysis_delay_s, old.q_tau_s, m.round_trip_s, m.jitter_s)
            return None
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                ctrl.set_model(ctrl.nominal, m.model_delay_s, m.q_tau_s, analysis_delay_s=m.analysis_delay_s)
        except ValueError as exc:  # TauBelowBound is one: never fly a τ below the bound
            self._report("link", f"link round trip {m.round_trip_s * 1e3:.0f} ms: model not changed ({exc})", 4)
            return None
        self._allow()
        self.flown = m
        self.changes.append({"t_mono_s": self._clock(), "round_trip_s": m.round_trip_s, "jitter_s": m.jitter_s,
                             "model_delay_s": m.model_delay_s, "analysis_delay_s": m.analysis_delay_s,
                             "q_tau_s": m.q_tau_s, "full_loop_tau_min_s": full_loop_s})
        below = f" (below the full-loop bound {full_loop_s:.3f} s: watch the hold)" if caught else ""
        self._report("link", f"link round trip {old.round_trip_s * 1e3:.0f} -> {m.round_trip_s * 1e3:.0f} ms "
                             f"(jitter {m.jitter_s * 1e3:.0f} ms): the DOB models {m.model_delay_s * 1e3:.0f} ms, "
                             f"tau {old.q_tau_s:.3f} -> {m.q_tau_s:.3f} s{below}", 6 if not caught else 5)
        return m

    async def run(self) -> None:
        """Look every :data:`CHECK_S` until cancelled; a failure is logged, never raised."""
        while True:
            try:
                await self.step()
            except asyncio.CancelledError:
                raise
            except Exception:  # the control loop flies on whatever the keeper does
                log.exception("link model keeper")
            await asyncio.sleep(CHECK_S)
