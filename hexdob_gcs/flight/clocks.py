"""The control loop's clocks: when a period runs. One small strategy each, chosen once
(:func:`choose_clock`) when :meth:`~hexdob_gcs.flight.loop.ControlLoop.run` starts; the loop
then only runs it (:meth:`Clock.run`) and asks it the two things a clock decides besides
(:meth:`Clock.may_send`, :meth:`Clock.quiet_resend`).

``clock="telemetry"`` (:class:`TelemetryClock`)
    For a vehicle that runs on its own (hardware, ArduPilot's and PX4's SITL, the bundled
    SITL free-running): each period starts the moment a complete new state has arrived
    (position, attitude and acceleration refreshed since the last one: see
    :class:`~hexdob_gcs.link.hub.TelemetryHub`), so the target goes out a fraction of a
    millisecond after the telemetry it answers and no state is used twice. With a link
    that offers a state hook (both backends: :meth:`VehicleLink.set_state_hook`) the period
    runs inside the link's receive callback, before any task wakes; the loop task flies
    the states that came while it was elsewhere, and the fallback below. The loop
    follows the vehicle's real stream rate (:class:`StreamRate`): it measures the state
    interval on the vehicle's clock and, when it differs from the configured period by
    more than 10 %, re-discretises the controller for it (``controller.set_period``) and
    says so (a rate below the configured one is logged as a warning and reported in
    :meth:`ControlLoop.stats`). Deadline fallback: when the next state is later than 1.5
    stream periods, the last target is sent again (the vehicle's setpoint stream must not
    lapse) without running the controller on an old state; the watchdog takes over beyond
    ``watchdog_hold_s``.
``clock="lockstep"`` (:class:`LockstepClock`)
    For the bundled SITL in lockstep (its parameter ``SIM_LOCKSTEP`` = 1): every target
    advances the plant one period, after which it sends the new state. The loop sets the
    SITL's ``SIM_LS_ECHO`` = 1 and stamps each target with the vehicle time of the state
    it answers (``time_boot_ms``); the SITL then steps only for a target that answers its
    latest state, so re-sending the last target after :data:`LOCKSTEP_RESEND_S` of wall
    time without a new state is always safe (it recovers a lost datagram either way) and
    two targets can never circulate. Backends that cannot stamp targets (MAVSDK) fall
    back to the older rule: one target per answered state, a re-send only after
    :data:`LOCKSTEP_LOST_S`, and a drain of the free-running stream before the first.
``clock="vehicle"`` (:class:`VehicleClock`)
    For a SITL that runs faster than real time: periods on the *vehicle's* time grid
    (``t0 + k / rate_hz``), each on the first state at or after its deadline.
``clock="monotonic"`` (:class:`MonotonicClock`)
    Deadlines on ``time.monotonic`` at ``t0 + k / rate_hz`` (absolute, so sleeps never
    accumulate drift); each period uses the latest state, which may be one already used
    (counted as ``states_reused``). A deadline missed by more than a period is skipped
    (counted), not made up with a burst.
``clock="auto"``
    Asks the vehicle, never times it: when AUTOPILOT_VERSION says it is the bundled SITL
    and its ``SIM_LOCKSTEP`` parameter reads 1, ``lockstep``; otherwise ``telemetry``.

A clock uses the loop only through :class:`ClockDriver` (what
:class:`~hexdob_gcs.flight.loop.ControlLoop` offers its clock), and counts into the loop's
:class:`~hexdob_gcs.flight.loopstats.LoopCounters`.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

from hexdob_gcs.control.period import period_dt
from hexdob_gcs.flight.loopstats import LoopCounters, Watchdog
from hexdob_gcs.link.base import TelemetryTimeout, VehicleLink
from hexdob_gcs.link.flavours import SITL_LOCKSTEP_ECHO_PARAM, SITL_LOCKSTEP_PARAM
from hexdob_gcs.types import VehicleState

log = logging.getLogger(__name__)

CLOCKS = ("auto", "telemetry", "vehicle", "lockstep", "monotonic")

#: Lockstep without the echo protocol: wall time without a new state after which a
#: target may be sent again (s).
LOCKSTEP_LOST_S = 2.0
#: Lockstep with the echo protocol: wall time without a new state after which the last
#: target is sent again (s). Safe at any value: a stale echo never steps the plant.
LOCKSTEP_RESEND_S = 0.02
#: How long the auto clock waits for AUTOPILOT_VERSION before treating the vehicle as real (s).
VEHICLE_INFO_WAIT_S = 3.0
#: Telemetry clock: states per rate estimate, and the relative change that re-discretises.
RATE_WINDOW = 50
RATE_TOLERANCE = 0.10
#: Telemetry clock: a state later than this many stream periods triggers the deadline fallback.
DEADLINE_PERIODS = 1.5
MAX_RATE_HZ = 250.0
MIN_RATE_HZ = 10.0


class ClockDriver(Protocol):
    """What a clock may use of the loop it times (:class:`~hexdob_gcs.flight.loop.ControlLoop`)."""

    link: VehicleLink
    controller: Any
    rate_hz: float
    period_s: float
    watchdog_hold_s: float

    @property
    def counters(self) -> LoopCounters: ...

    @property
    def watchdog(self) -> Watchdog: ...

    @property
    def stopping(self) -> bool: ...

    @property
    def time_reset_pending(self) -> bool: ...

    @property
    def has_last_target(self) -> bool: ...

    async def wait_stop(self, timeout_s: float) -> bool: ...

    def take_time_reset(self) -> bool: ...

    def telemetry_age_s(self) -> float: ...

    def mark_arrival(self, state: VehicleState, arrival_mono: float) -> None: ...

    def fly_period(self, state: VehicleState, dt_s: float) -> None: ...

    async def no_telemetry(self) -> None: ...

    def prime(self) -> None: ...

    def resend_last(self) -> bool: ...

    def problem(self, text: str) -> None: ...


class Clock:
    """When the loop's periods run (the base: every send allowed, no re-send when quiet)."""

    name = ""
    #: lockstep: the SITL steps only for targets echoing its latest state
    echo = False

    def __init__(self, loop: ClockDriver) -> None:
        self.loop = loop

    @property
    def stream_rate_hz(self) -> float:
        """The vehicle's measured state rate (Hz; NaN unless the clock follows it)."""
        return math.nan

    async def run(self) -> None:
        """Run periods until the loop stops."""
        raise NotImplementedError

    def may_send(self, last_send_mono: float) -> bool:
        """Whether a target may go out now (``last_send_mono``: the last send, monotonic s)."""
        return True

    def quiet_resend(self) -> bool:
        """Telemetry young but nothing new: send the last target again (counted)?"""
        return False

    def restart(self) -> None:
        """The vehicle rebooted: forget every vehicle time of the old boot."""


class VehicleClock(Clock):
    """Deadlines on the vehicle's time grid; each new state at a deadline -> one period."""

    name = "vehicle"

    def quiet_resend(self) -> bool:
        return True  # a plant waiting for a target, or a lost datagram

    async def before_first(self) -> None:
        """What comes before the first period (lockstep without echo: a drain)."""

    async def run(self) -> None:
        loop = self.loop
        period = loop.period_s
        last_t = -math.inf
        deadline_t: float | None = None
        await self.before_first()
        # A lockstep plant sends nothing until it receives a target: prime it.
        loop.prime()
        while not loop.stopping:
            if loop.take_time_reset():
                last_t, deadline_t = -math.inf, None
            try:
                state = await loop.link.next_state(last_t, timeout_s=self._wait_s(period))
            except TelemetryTimeout:
                await loop.no_telemetry()
                continue
            except Exception as exc:  # a broken link must not kill the loop
                loop.problem(f"next_state failed: {exc!r}")
                await asyncio.sleep(period)
                continue
            loop.mark_arrival(state, time.monotonic())
            if deadline_t is None:
                deadline_t = state.t_s
            if state.t_s < deadline_t - 0.5 * period:
                last_t = state.t_s
                continue  # telemetry faster than the control rate: wait for the deadline
            deadline_t = self._next_deadline(state.t_s, deadline_t, period)
            dt = period_dt(state.t_s, last_t, period)
            last_t = state.t_s
            loop.fly_period(state, dt)

    def _wait_s(self, period: float) -> float:
        """How long to wait for the next state (s, wall clock)."""
        loop = self.loop
        age = loop.telemetry_age_s()
        if loop.watchdog is not Watchdog.OK or not math.isfinite(age):
            return period
        # Wake up at the hold threshold at the latest; in between, every LOCKSTEP_RESEND_S
        # re-send the last target in case a lockstep plant lost it.
        return min(max(period, loop.watchdog_hold_s - age), LOCKSTEP_RESEND_S)

    def _next_deadline(self, t_s: float, deadline_t: float, period: float) -> float:
        """The deadline after a state at ``t_s`` met ``deadline_t`` (vehicle time, s)."""
        late = t_s - deadline_t
        if late > 0.5 * period:
            # Vehicle time jumped (a lost period, or a SITL resetting its time base):
            # count what was missed and re-anchor the grid on this state.
            self.loop.counters.missed_deadlines += int(late / period + 0.5)
            deadline_t = t_s
        # Next deadline one period on, on the grid (no drift); states are matched to
        # it within half a period, which absorbs the ms rounding of time_boot_ms.
        return deadline_t + period


class LockstepClock(VehicleClock):
    """The vehicle clock against a lockstep plant: one target per answered state."""

    name = "lockstep"

    def __init__(self, loop: ClockDriver) -> None:
        super().__init__(loop)
        self._sent_for_t = -math.inf  # vehicle time of the state the last target answered

    async def setup(self) -> None:
        """Switch the SITL's echo protocol on when the backend stamps its targets."""
        self.echo = False
        link = self.loop.link
        if not getattr(link, "stamps_targets", False):
            return
        got: float | None = None
        for _ in range(3):  # a loaded machine can miss one 2 s exchange; read it back to be sure
            try:
                got = await link.set_param(SITL_LOCKSTEP_ECHO_PARAM, 1.0, timeout_s=2.0)
                if got is None:
                    got = await link.get_param(SITL_LOCKSTEP_ECHO_PARAM, timeout_s=2.0)
            except Exception as exc:
                self.loop.problem(f"could not set {SITL_LOCKSTEP_ECHO_PARAM}: {exc!r}")
                got = None
            if got is not None:
                break
        self.echo = got is not None and got >= 0.5
        if not self.echo:
            log.warning("the SITL did not take %s = 1: lockstep without the echo protocol",
                        SITL_LOCKSTEP_ECHO_PARAM)

    async def before_first(self) -> None:
        if not self.echo:
            await self._drain()

    async def _drain(self, quiet_s: float = 0.1, max_s: float = 3.0) -> None:
        """Switch the plant to lockstep and wait until its free-running stream is silent."""
        loop = self.loop
        loop.prime()
        snap = loop.link.snapshot.state
        last = snap.t_s if snap is not None else -math.inf
        t_end = time.monotonic() + max_s
        while time.monotonic() < t_end and not loop.stopping:
            try:
                last = (await loop.link.next_state(last, timeout_s=quiet_s)).t_s
            except TelemetryTimeout:
                break
        # The priming target that follows is the one target in flight.
        self._sent_for_t = -math.inf

    def may_send(self, last_send_mono: float) -> bool:
        if self.echo:
            return True  # the SITL steps only for a target that answers its latest state
        latest = self.loop.link.snapshot.state
        t_latest = latest.t_s if latest is not None else -math.inf
        if (math.isfinite(self._sent_for_t) and t_latest <= self._sent_for_t
                and time.monotonic() - last_send_mono < LOCKSTEP_LOST_S):
            self.loop.counters.lockstep_resends_suppressed += 1
            return False  # the plant has not answered the last target yet
        self._sent_for_t = t_latest
        return True

    def quiet_resend(self) -> bool:
        if not self.echo:
            return False
        self.loop.counters.lockstep_resends += 1
        return True

    def restart(self) -> None:
        self._sent_for_t = -math.inf


class StreamRate:
    """The vehicle's state stream rate, from its intervals (vehicle time); re-discretises
    ``controller`` (configured for ``rate_hz``, Hz) when it moved (see
    :class:`TelemetryClock`). ``counters.rate_changes`` counts the changes; ``problem``
    is told a refused one."""

    def __init__(self, controller: Any, rate_hz: float, counters: LoopCounters,
                 problem: Callable[[str], None]) -> None:
        self.controller = controller
        self.configured_hz = rate_hz
        self.counters = counters
        self.problem = problem
        self.rate_hz = math.nan
        self._intervals: deque[float] = deque(maxlen=RATE_WINDOW)
        self._n = 0

    def clear(self) -> None:
        self._intervals.clear()

    def note(self, dt_s: float) -> None:
        """One more state interval (s): every :data:`RATE_WINDOW` of them, a new estimate."""
        if not dt_s > 0.0:
            return
        self._intervals.append(dt_s)
        self._n += 1
        if self._n % RATE_WINDOW:
            return
        # The stream's period is the mean interval, not the median: a jittery sender
        # (12, 12, 6 ms... seen from the bundled SITL in real time) has a median above its
        # period. Gaps (over four times the median) are no part of the stream's rate.
        med = sorted(self._intervals)[len(self._intervals) // 2]
        kept = [x for x in self._intervals if x <= 4.0 * med]
        period = sum(kept) / len(kept)
        if not 1.0 / MAX_RATE_HZ <= period <= 1.0 / MIN_RATE_HZ:
            return  # not a stream rate (a gap, a burst): keep what we had
        self.rate_hz = 1.0 / period
        self._follow(period)

    def _follow(self, period: float) -> None:
        """Re-discretise the controller for the stream's ``period`` (s) if it moved."""
        ctl_dt = float(getattr(self.controller, "dt_s", 1.0 / self.configured_hz))
        if abs(period - ctl_dt) <= RATE_TOLERANCE * ctl_dt:
            return
        set_period = getattr(self.controller, "set_period", None)
        if set_period is None:
            return
        try:
            set_period(period)
        except Exception as exc:
            self.problem(f"controller.set_period({period:.4f}) failed: {exc!r}")
            return
        self.counters.rate_changes += 1
        if self.rate_hz < self.configured_hz * (1.0 - RATE_TOLERANCE):
            log.warning("the vehicle streams its state at %.0f Hz, below the configured loop rate %.0f Hz: "
                        "the loop follows %.0f Hz", self.rate_hz, self.configured_hz, self.rate_hz)
        else:
            log.info("the loop follows the vehicle's %.0f Hz telemetry", self.rate_hz)


class TelemetryClock(Clock):
    """A period per complete new state, at once; deadline fallback when it is late.

    With a link that has a state hook, the period runs inside the link's receive
    callback the moment the state is complete (:meth:`on_state_now`), while the loop
    task waits; the task flies what the hook did not (states that came while it was
    busy elsewhere) and the deadline fallback.
    """

    name = "telemetry"

    def __init__(self, loop: ClockDriver) -> None:
        super().__init__(loop)
        self.rate = StreamRate(loop.controller, loop.rate_hz, loop.counters, loop.problem)
        self._awaiting_state = False  # the loop task waits in next_state
        self._last_t = -math.inf  # vehicle time of the last state flown
        self._last_fallback_mono = -math.inf  # when the deadline fallback last re-sent

    @property
    def stream_rate_hz(self) -> float:
        return self.rate.rate_hz

    def restart(self) -> None:
        self.rate.clear()

    async def run(self) -> None:
        loop = self.loop
        self._last_t = -math.inf
        hooked = loop.link.set_state_hook(self.on_state_now)
        try:
            while not loop.stopping:
                if loop.take_time_reset():
                    self._last_t = -math.inf
                await self._one_wait()
        finally:
            if hooked:
                loop.link.set_state_hook(None)

    def _wait_s(self) -> float:
        """How long to wait for the next state (s, wall clock)."""
        loop = self.loop
        period = loop.period_s
        age = loop.telemetry_age_s()
        rate = self.rate.rate_hz
        stream_period = 1.0 / rate if math.isfinite(rate) else period
        if loop.watchdog is not Watchdog.OK or not math.isfinite(age):
            return period
        # wake at the fallback deadline, and at the hold threshold at the latest; once the
        # fallback has re-sent, not again before a stream period has passed (a late link,
        # a radio's queue: re-sending at once, every millisecond, is what floods it)
        wait = min(DEADLINE_PERIODS * stream_period - age, loop.watchdog_hold_s - age)
        wait = max(wait, stream_period - (time.monotonic() - self._last_fallback_mono))
        return max(1e-3, wait)

    async def _one_wait(self) -> None:
        """Wait for the next state once, and fly what came (or the fallback)."""
        loop = self.loop
        wait_s = self._wait_s()
        failure: Exception | None = None
        state: VehicleState | None = None
        self._awaiting_state = True
        try:
            state = await loop.link.next_state(self._last_t, timeout_s=wait_s)
        except TelemetryTimeout:
            pass
        except Exception as exc:  # a broken link must not kill the loop
            failure = exc
        finally:
            self._awaiting_state = False
        if failure is not None:
            loop.problem(f"next_state failed: {failure!r}")
            await asyncio.sleep(loop.period_s)
        elif state is None:
            await self._late()
        elif state.t_s > self._last_t:  # else flown already, from the link's callback
            self._fly_batch(state)

    async def _late(self) -> None:
        """No state by the deadline: send the last target again, or the watchdog's way."""
        loop = self.loop
        age = loop.telemetry_age_s()
        if (loop.watchdog is Watchdog.OK and math.isfinite(age) and age <= loop.watchdog_hold_s
                and loop.has_last_target):
            loop.counters.deadline_fallbacks += 1
            self._last_fallback_mono = time.monotonic()
            loop.resend_last()
        else:
            await loop.no_telemetry()

    def _fly_batch(self, state: VehicleState) -> None:
        """Fly ``state`` and every state before it not flown yet, oldest first."""
        link = self.loop.link
        snap = link.snapshot
        arrival = snap.t_mono_s if snap.state is state and math.isfinite(snap.t_mono_s) else time.monotonic()
        # Several states may have come in one burst (a TCP chunk, a sped-up SITL):
        # run a period for each, oldest first, so the filters see every sample.
        batch = [st for st in link.states_since(self._last_t) if st.t_s <= state.t_s] or [state]
        if len(batch) > 1:
            self.loop.counters.burst_states += len(batch) - 1
        for st in batch:
            self._period(st, arrival)

    def on_state_now(self, state: VehicleState, arrival_mono_s: float) -> None:
        """The link's state hook: fly the period of a new state at once.

        Only while the loop task waits for a state, so the two never interleave: a state
        that completes while the task is elsewhere is flown by the task when it is back.
        """
        loop = self.loop
        if (not self._awaiting_state or loop.stopping or loop.time_reset_pending
                or not state.t_s > self._last_t):
            return
        self._period(state, arrival_mono_s)

    def _period(self, state: VehicleState, arrival_mono_s: float) -> None:
        loop = self.loop
        loop.mark_arrival(state, arrival_mono_s)
        last_t = self._last_t
        if math.isfinite(last_t):
            self.rate.note(state.t_s - last_t)
        self._last_t = state.t_s
        loop.fly_period(state, period_dt(state.t_s, last_t, loop.period_s))


class MonotonicClock(Clock):
    """Absolute monotonic deadlines; each period uses the latest state."""

    name = "monotonic"

    async def run(self) -> None:
        loop = self.loop
        period = loop.period_s
        loop_t0 = time.monotonic()
        k = 0
        last_t = -math.inf
        while not loop.stopping:
            k += 1
            deadline = loop_t0 + k * period
            delay = deadline - time.monotonic()
            if delay > 0 and await loop.wait_stop(delay):
                break
            late = time.monotonic() - deadline
            if late > period:
                skipped = int(late / period)
                loop.counters.missed_deadlines += skipped
                k += skipped
            if loop.take_time_reset():
                last_t = -math.inf
            snap = loop.link.snapshot
            state = snap.state
            if state is None:
                await loop.no_telemetry()
                continue
            if state.t_s != last_t:
                loop.mark_arrival(state, snap.t_mono_s if math.isfinite(snap.t_mono_s) else time.monotonic())
            else:
                loop.counters.states_reused += 1
            if loop.telemetry_age_s() > loop.watchdog_hold_s:
                await loop.no_telemetry()
                continue
            last_t = state.t_s
            loop.fly_period(state, period)


_FIXED: dict[str, type[Clock]] = {"telemetry": TelemetryClock, "vehicle": VehicleClock,
                                  "monotonic": MonotonicClock}


async def choose_clock(requested: str, loop: ClockDriver) -> Clock:
    """The clock for ``requested`` (one of :data:`CLOCKS`); ``"auto"`` asks the vehicle."""
    if requested == "lockstep" or (requested == "auto" and await _is_lockstep_sitl(loop)):
        clock = LockstepClock(loop)
        await clock.setup()
        return clock
    if requested == "auto":
        return TelemetryClock(loop)
    return _FIXED[requested](loop)


async def _is_lockstep_sitl(loop: ClockDriver) -> bool:
    """The vehicle says it is the bundled SITL and its ``SIM_LOCKSTEP`` reads 1."""
    link = loop.link
    info = link.vehicle_info or await link.wait_vehicle_info(VEHICLE_INFO_WAIT_S)
    if info is None or not info.bundled_sitl:
        return False
    try:
        lockstep = await link.get_param(SITL_LOCKSTEP_PARAM, timeout_s=2.0)
    except Exception as exc:  # a backend that cannot read parameters
        loop.problem(f"could not read {SITL_LOCKSTEP_PARAM}: {exc!r}")
        lockstep = None
    return lockstep is not None and lockstep >= 0.5
