"""What the control loop reports: each period as a :class:`LoopSample` (with its
:class:`Watchdog` level), its counters (:class:`LoopCounters`), and the text that names
the rate it ran at (:func:`clock_text`).

The loop (:mod:`hexdob_gcs.flight.loop`) and its clocks (:mod:`hexdob_gcs.flight.clocks`)
both count into one :class:`LoopCounters`; :meth:`ControlLoop.stats` reports them.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from hexdob_gcs.types import AttitudeTarget, ControlDiagnostics, Setpoint, VehicleState, WindTruth


class Watchdog(enum.IntEnum):
    """Watchdog level of a period (the tlog's ``WDOG`` value)."""

    OK = 0
    HOLD = 1  # telemetry stale: DOB frozen, level hover commanded
    STOPPED = 2  # telemetry lost: nothing sent, vehicle failsafe in charge


@dataclass(frozen=True, slots=True)
class LoopSample:
    """One control period, as the loop saw and did it.

    ``t_s`` vehicle time (s) of the state used (NaN if none); ``period_s`` monotonic time
    since the previous period's send; ``latency_s`` monotonic time from the state's
    arrival to the moment the target was handed to the operating system (the datagram's
    send call; NaN when nothing was sent); ``send_s`` how long that call then took to
    return (on a shared CPU the kernel may run the woken vehicle inside it: the
    operating system's share, not the app's); ``target`` is what was
    sent (``None`` when nothing was); ``diag`` is ``None`` when the controller did not
    run (not engaged, watchdog, bad input).
    """

    t_s: float
    state: VehicleState | None
    setpoint: Setpoint
    target: AttitudeTarget | None
    diag: ControlDiagnostics | None
    truth: WindTruth | None
    period_s: float
    latency_s: float
    watchdog: Watchdog
    engaged: bool = True
    mono_s: float = float("nan")
    telemetry_age_s: float = float("nan")
    fence: str = ""  # the geofence's word on this period ("" = inside, nothing clipped)
    send_s: float = float("nan")


@dataclass
class LoopCounters:
    """What the loop and its clock count, and the timing samples (s) behind the percentiles."""

    periods: int = 0
    sent: int = 0
    send_errors: int = 0
    invalid_targets: int = 0
    unsent_periods: int = 0
    controller_errors: int = 0
    bad_states: int = 0
    missed_deadlines: int = 0
    watchdog_hold_events: int = 0
    watchdog_stop_events: int = 0
    loop_stalls: int = 0
    lockstep_resends_suppressed: int = 0
    lockstep_resends: int = 0
    deadline_fallbacks: int = 0
    states_reused: int = 0
    burst_states: int = 0
    rate_changes: int = 0
    last_problem: str = ""
    periods_s: deque[float] = field(default_factory=lambda: deque(maxlen=20000))
    latencies_s: deque[float] = field(default_factory=lambda: deque(maxlen=20000))
    sends_s: deque[float] = field(default_factory=lambda: deque(maxlen=20000))
    compute_s: deque[float] = field(default_factory=lambda: deque(maxlen=20000))


def percentiles(values: list[float] | deque[float]) -> dict[str, float]:
    """``n``, ``median``, ``p99``, ``max`` and ``mean`` of ``values`` (NaN when empty)."""
    if not values:
        return {"n": 0, "median": math.nan, "p99": math.nan, "max": math.nan, "mean": math.nan}
    s = sorted(values)
    n = len(s)

    def pct(p: float) -> float:
        i = min(n - 1, max(0, int(math.ceil(p / 100.0 * n)) - 1))
        return s[i]

    return {"n": n, "median": pct(50), "p99": pct(99), "max": s[-1], "mean": sum(s) / n}


def clock_text(stats: dict[str, Any]) -> str:
    """``"telemetry clock 50 Hz (the vehicle's stream; 100 Hz configured)"`` from
    :meth:`ControlLoop.stats`: the rate the controller actually ran at, and the configured
    one where they differ (the telemetry clock follows the vehicle's stream)."""
    rate = float(stats.get("rate_hz") or math.nan)
    period = float(stats.get("controller_period_s") or math.nan)
    flown = 1.0 / period if period > 0.0 else rate
    text = f"{stats.get('clock')} clock {flown:.0f} Hz"
    if math.isfinite(rate) and math.isfinite(flown) and abs(flown - rate) > 0.01 * rate:
        text += f" (the vehicle's stream; {rate:g} Hz configured)"
    return text
