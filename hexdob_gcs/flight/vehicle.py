"""The vehicle flown by the app and its flight procedures: take off, fly, hold, land.

::

    import asyncio
    from hexdob_gcs.api import connect

    async def main():
        async with connect("udpin:127.0.0.1:14540") as vehicle:
            await vehicle.takeoff(2.0)
            await vehicle.hold(30)
            await vehicle.land()

    asyncio.run(main())

``connect`` (:mod:`hexdob_gcs.flight.session`) opens the link, waits for the vehicle,
builds the controller (:func:`hexdob_gcs.named_controllers.make_controller`), starts the
:class:`~hexdob_gcs.flight.loop.ControlLoop` and yields a :class:`Vehicle`. The app flies
everything itself with attitude targets in OFFBOARD (ArduPilot: GUIDED_NOGPS with
normalized thrust): :meth:`Vehicle.takeoff` streams setpoints first, then switches the
mode, then arms (PX4's order), then climbs.

Durations (``hold(30)``, ``settle_s``) are **vehicle** time, so a lockstep SITL flies
them faster than real time. On leaving the ``async with`` (normally, on an exception or
Ctrl-C) a vehicle still in the air is handed back to its own hold (PX4 Hold / ArduPilot
BRAKE) or LAND (``on_exit``) while the stream still runs, then the stream stops and
the link and the log close; so is it when the control loop gives up by itself (telemetry
lost, a stall, a failure): :mod:`hexdob_gcs.flight.handover`. Before the app takes
control, the vehicle's own failsafe is checked (:mod:`hexdob_gcs.flight.failsafe`):
take-off is refused when it would do nothing or drift with the app gone.

The flight procedures (take-off, hold, land, disarm) exist once, here, as methods of
:class:`Vehicle`: ``hexdob-gcs fly``, missions, the console and ``bench`` all call them.

Landing (:meth:`Vehicle.land`): descend to the ground (touchdown:
:class:`~hexdob_gcs.flight.touchdown.Touchdown`), then
hold minimum thrust until the vehicle's own land detector says ON_GROUND
(EXTENDED_SYS_STATE), then disarm; if the
vehicle refuses (ArduPilot answers DENIED until its detector agrees), switch it to LAND
and wait for it to disarm itself. It succeeds only when the vehicle is disarmed.

Never fight the pilot: when someone else changes the mode away from the app's
(OFFBOARD, ArduPilot GUIDED / GUIDED_NOGPS) or disarms the vehicle, or the vehicle's
own failsafe does, the loop stops sending at once (:meth:`ControlLoop.hand_over`), the
step fails with :class:`TakenOver` (``fly`` exits 5), and nothing the app does on exit
touches the mode again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import Any

from hexdob_gcs import frames
from hexdob_gcs.control.geofence import Geofence
from hexdob_gcs.flight import failsafe as fs
from hexdob_gcs.flight.errors import FlightAborted, GeofenceStop, TakenOver, UnsafeFailsafe
from hexdob_gcs.flight.handover import APP_MODES, HandBack, hand_back, spawn
from hexdob_gcs.flight.loop import ControlLoop, LoopSample, ReferenceLike, Watchdog
from hexdob_gcs.flight.mission import (
    HoldReference,
    LineReference,
    PathReference,
    Reference,
)
from hexdob_gcs.flight.stats import IdentifyRecord, StepStats, VehicleEvent
from hexdob_gcs.flight.touchdown import TOUCHDOWN_LOW_THRUST_S, Touchdown
from hexdob_gcs.flight.windwatch import WindWatch
from hexdob_gcs.link.base import CommandDenied, LinkError, VehicleLink
from hexdob_gcs.link.flavours import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, flight_mode_name
from hexdob_gcs.link.flavours import mode_name as custom_mode_name
from hexdob_gcs.types import (
    FlightMode,
    Heartbeat,
    LandedState,
    Setpoint,
    StatusText,
    Vec3,
    VehicleRebooted,
)

log = logging.getLogger(__name__)

ON_EXIT = ("hold", "land", "none")

# APP_MODES (handover): the app's targets fly the vehicle there; leaving them, unasked, is a take-over.
#: When the loop gives up (telemetry lost, a stall, a failure): wall time for each hand-back
#: mode command and its heartbeat (s).
GIVE_UP_COMMAND_S = 1.5
#: Vehicle time to wait at minimum thrust for the vehicle's own land detector (s).
LAND_DETECT_S = 10.0
#: Vehicle time to wait in LAND mode for the vehicle to disarm itself (s).
LAND_MODE_DISARM_S = 30.0
#: Vehicle time to wait, after the vehicle accepted an arm, a disarm or a mode, for a
#: heartbeat that shows it (s): PX4 and ArduPilot send one a second, and a loaded machine
#: delays it past the link's own short wait (seen on PX4's SITL: a take-off aborted as
#: "the vehicle disarmed" and a landing as "still armed", both accepted by the vehicle).
HEARTBEAT_CONFIRM_S = 3.0


def heartbeat_mode_name(hb: Heartbeat) -> str:
    """The heartbeat's mode in its autopilot's own words (:func:`flight_mode_name`); one
    the app has no :class:`FlightMode` for by its raw number's name (ArduPilot ``CIRCLE``,
    PX4 ``AUTO.READY``)."""
    if hb.mode is FlightMode.UNKNOWN and hb.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return custom_mode_name(hb.autopilot, hb.custom_mode)
    return flight_mode_name(hb.autopilot, hb.mode)


class Vehicle:
    """A connected vehicle flown by the app's control loop (see the module doc)."""

    def __init__(self, link: VehicleLink, loop: ControlLoop, *, on_exit: str = "hold") -> None:
        if on_exit not in ON_EXIT:
            raise ValueError(f"on_exit = {on_exit!r}: use one of {', '.join(ON_EXIT)}")
        self.link = link
        self.loop = loop
        self.on_exit = on_exit
        self.steps: list[StepStats] = []
        self.events: list[VehicleEvent] = []
        self.ground_down_m: float | None = None
        self.taken_over = ""  # why someone else flies it now ("" while the app does)
        self.geofence: Geofence | None = None
        self.fence_breaches: list[VehicleEvent] = []
        self._fence_tripped = ""  # the reason, latched until the fence hold has been flown
        self._fence_handling = False
        self._step: StepStats | None = None
        self._flying = False  # we put it in OFFBOARD and armed it
        self._requested_mode: FlightMode | None = None  # the last mode the app asked for
        self._disarm_expected = False  # the app disarms (or lets LAND disarm) after touchdown
        self._last_mode: FlightMode | None = None
        self._last_mode_name = ""  # the autopilot's own name of it
        self._last_armed: bool | None = None
        self._last_watchdog = Watchdog.OK
        #: the pre-flight failsafe check (:func:`connect` runs it) and what it may do
        self.preflight: fs.Preflight | None = None
        #: how the app handed the vehicle back to its own hold (None while it flies it)
        self.handed_back: HandBack | None = None
        self._hand_back_task: asyncio.Task[Any] | None = None
        #: called with the :class:`HandBack` once the vehicle has been handed back
        self.on_hand_back: Callable[[HandBack], None] | None = None
        #: the in-flight identifications run on it (:mod:`hexdob_gcs.flight.autoid`)
        self.identifications = IdentifyRecord()
        self._dob_wanted = bool(getattr(loop.controller, "dob_enabled", False))
        self._dob_inhibit = ""  # why the DOB is held off (inhibit_dob), "" when it is not
        #: which model the DOB flies and where it came from (:class:`hexdob_gcs.flight.ownmodel.ModelChoice`)
        self.model_choice: Any = None
        #: keeps the DOB's model on the link measured now (flight.linkmodel), or None
        self.link_keeper: Any = None
        #: the state streams chosen to fit the link (link.streamplan), or None (not limited)
        self.stream_plan: Any = None
        self.forwarder: Any = None  # the flight's forward endpoints (flight.forwarding), if any
        self._tasks: set[asyncio.Task[Any]] = set()
        loop.on_give_up = self._give_up
        self._remove = [link.add_listener(self._on_event), loop.add_sample_listener(self._on_sample)]
        #: the wind in m/s beside the autopilot's own estimate and the truth (flight.windwatch)
        self.wind = WindWatch(self)
        self._remove.append(self.wind.close)

    # -- bookkeeping ---------------------------------------------------------------------
    def _on_event(self, event: Any) -> None:
        if isinstance(event, StatusText):
            self.events.append(VehicleEvent(event.t_mono_s, "statustext", event.text, event.severity))
        elif isinstance(event, Heartbeat):
            self._on_heartbeat(event)
        elif isinstance(event, VehicleRebooted):
            self.events.append(VehicleEvent(event.t_mono_s, "reboot", f"the vehicle rebooted (its clock went "
                                            f"from {event.previous_t_s:.1f} s back to {event.new_t_s:.1f} s)", 2))
            if self._flying or self.loop.engaged:
                self._take_over(event.t_mono_s, "the vehicle rebooted: offboard control stopped; resume only "
                                "after checking it")

    def _on_heartbeat(self, hb: Heartbeat) -> None:
        """A mode or arming change, in the autopilot's own mode names; unasked while the app
        flies it: a take-over."""
        name = heartbeat_mode_name(hb)
        if self._last_mode is not None and hb.mode is not self._last_mode:
            # the app flies it, or handed it back unconfirmed: a mode now is news
            ours = self._flying or (self.handed_back is not None and not self.handed_back.confirmed)
            self.events.append(VehicleEvent(hb.t_mono_s, "mode", f"{self._last_mode_name} -> {name}",
                                            4 if ours else 6))
            if (ours and hb.mode not in APP_MODES and hb.mode is not FlightMode.UNKNOWN
                    and hb.mode is not self._requested_mode):
                self._take_over(hb.t_mono_s, f"the vehicle left {self._last_mode_name} for "
                                f"{name}, not asked by the app (pilot, another ground "
                                f"station or its own failsafe){self._why(1.0)}")
        if self._last_armed is not None and hb.armed != self._last_armed:
            self.events.append(VehicleEvent(hb.t_mono_s, "armed", "armed" if hb.armed else "disarmed"))
            if self._flying and not hb.armed and not self._disarm_expected:
                self._take_over(hb.t_mono_s, f"the vehicle was disarmed, not by the app{self._why(1.0)}")
        self._last_mode, self._last_mode_name, self._last_armed = hb.mode, name, hb.armed

    def mode_name(self, mode: FlightMode) -> str:
        """``mode`` in this vehicle's autopilot's own words (ArduPilot: ``GUIDED_NOGPS`` for
        OFFBOARD, ``LOITER`` for HOLD, ...: :func:`hexdob_gcs.link.flavours.flight_mode_name`)."""
        return flight_mode_name(self.link.autopilot, mode)

    def _take_over(self, t_mono_s: float, reason: str) -> None:
        """Someone else flies it: stop the targets at once, remember why, never fight."""
        if self.taken_over:
            return
        self.taken_over = reason
        self.events.append(VehicleEvent(t_mono_s, "takeover", reason, 2))
        self.loop.hand_over(reason)
        log.warning("%s", reason)

    def _give_up(self, reason: str) -> None:
        """The control loop stops flying on its own decision: hand the vehicle back."""
        if not self._flying or self.taken_over or self._hand_back_task is not None:
            return
        self.events.append(VehicleEvent(time.monotonic(), "handover", f"the app stops: {reason}", 3))
        # the link may be gone: one short try, so no retry arrives late over the failsafe
        self._hand_back_task = spawn(self._hand_back(reason, "land" if self.on_exit == "land" else "hold",
                                                     command_s=GIVE_UP_COMMAND_S), self._tasks)

    def _request(self, mode: FlightMode) -> None:
        self._requested_mode = mode

    async def _hand_back(self, reason: str, prefer: str, command_s: float | None = None) -> HandBack:
        """The one hand-over (:func:`hexdob_gcs.flight.handover.hand_back`), recorded."""
        report = self.preflight.report if self.preflight is not None else None
        wait = report.takeover_s + 5.0 if report is not None and report.takeover_s is not None else None
        timing = {"command_s": command_s, "confirm_s": command_s} if command_s is not None else {}
        res = await hand_back(self.link, prefer=prefer, reason=reason, request_mode=self._request,
                              stop_stream=self.loop.hand_over, failsafe_wait_s=wait, **timing)
        self.handed_back = res
        self._flying = False
        if not res.confirmed:
            self._requested_mode = None  # whatever mode comes now is the vehicle's own doing
        self.events.append(VehicleEvent(time.monotonic(), "handover", res.how, 4 if res.confirmed else 2))
        if self.on_hand_back is not None:
            with contextlib.suppress(Exception):
                self.on_hand_back(res)
        return res

    def _on_sample(self, sample: LoopSample) -> None:
        if sample.watchdog is not self._last_watchdog:
            self.events.append(
                VehicleEvent(sample.mono_s, "watchdog", f"app watchdog {self._last_watchdog.name} -> {sample.watchdog.name}"
                             f" (telemetry {sample.telemetry_age_s:.2f} s old)", 4)
            )
            self._last_watchdog = sample.watchdog
        if sample.fence and not self._fence_tripped and not self._fence_handling:
            self._fence_tripped = sample.fence
            ev = VehicleEvent(sample.mono_s, "geofence", f"geofence at t={sample.t_s:.1f} s: {sample.fence}", 4)
            self.events.append(ev)
            self.fence_breaches.append(ev)
            if self.loop.tlog is not None:
                with contextlib.suppress(Exception):
                    self.loop.tlog.write_marker(sample.t_s, "FENCE", 1.0)
                    self.loop.tlog.write_statustext(f"geofence: {sample.fence}", severity=4)
        if self._step is not None:
            self._step.add(sample)

    def failsafes(self) -> list[VehicleEvent]:
        """Events that mean something took over from the app: failsafe texts, mode
        changes away from OFFBOARD (ArduPilot: GUIDED_NOGPS) we did not ask for, the app's
        own watchdog."""
        left_app_mode = self.mode_name(FlightMode.OFFBOARD) + " -> "
        out = []
        for e in self.events:
            low = e.text.lower()
            if e.kind in ("watchdog", "takeover", "reboot", "handover") or (e.kind == "statustext" and ("failsafe" in low or "lost" in low or e.severity <= 3)) or e.kind == "mode" and e.text.startswith(left_app_mode) and e.severity <= 4:
                out.append(e)
        return out

    def _begin(self, name: str) -> StepStats:
        self._end(True)
        # what the step flies: the DOB switch asked for (the loop applies it at its next period)
        dob = (self._dob_wanted and not self._dob_inhibit
               and bool(getattr(self.loop.controller, "has_dob", False)))
        st = StepStats(len(self.steps), name, dob)
        self.steps.append(st)
        self._step = st
        return st

    def _end(self, completed: bool, error: str = "") -> None:
        if self._step is not None:
            self._step.completed = completed
            self._step.error = error
        self._step = None

    # -- state -----------------------------------------------------------------------
    @property
    def position_ned_m(self) -> Vec3 | None:
        st = self.link.snapshot.state
        return st.position_ned_m if st else None

    @property
    def armed(self) -> bool:
        return self.link.snapshot.status.armed

    def set_dob(self, enabled: bool) -> None:
        """Switch the DOB correction on or off (bumpless, at the next period).

        While the DOB is inhibited (:meth:`inhibit_dob`) an ``enabled`` request is
        remembered and applied by :meth:`allow_dob`, not now."""
        self._dob_wanted = bool(enabled)
        self.loop.set_dob(self._dob_wanted and not self._dob_inhibit)

    @property
    def dob_inhibited(self) -> str:
        """Why the DOB is held off whatever a step asks (``""``: it is not)."""
        return self._dob_inhibit

    def inhibit_dob(self, reason: str, severity: int = 5) -> None:
        """Fly the cascade alone (the DOB ramped out, bumplessly) until :meth:`allow_dob`,
        whatever the steps ask meanwhile; ``reason`` is reported (an event, STATUSTEXT in
        the tlog). Used before the vehicle's own model is known and by the model guard."""
        self._dob_inhibit = reason or "DOB held off"
        self.loop.set_dob(False)
        self.report("model", self._dob_inhibit, severity)

    def allow_dob(self, reason: str = "") -> None:
        """End :meth:`inhibit_dob`: the DOB comes back (ramped) if the steps want it."""
        was = self._dob_inhibit
        self._dob_inhibit = ""
        self.loop.set_dob(self._dob_wanted)
        if was and reason:
            self.report("model", reason, 6)

    def report(self, kind: str, text: str, severity: int = 6) -> None:
        """An event of the app's own (the summary's ``events``; STATUSTEXT in the tlog)."""
        self.events.append(VehicleEvent(time.monotonic(), kind, text, severity))
        if self.loop.tlog is not None:
            with contextlib.suppress(Exception):
                self.loop.tlog.write_statustext(text, severity=severity)
        log.info("%s", text)

    def _check_flying(self) -> None:
        if self.taken_over:
            raise TakenOver(self.taken_over)
        if self._fence_tripped and not self._fence_handling:
            raise GeofenceStop(f"geofence: {self._fence_tripped}")
        if self.loop.watchdog is Watchdog.STOPPED:
            raise FlightAborted("telemetry lost: the app stopped its setpoint stream (vehicle failsafe in charge)")
        if self.loop.failure:
            raise FlightAborted(self.loop.failure)
        if self.handed_back is not None or self._hand_back_task is not None:
            how = self.handed_back.how if self.handed_back is not None else "handing over"
            raise FlightAborted(f"the app handed the vehicle back ({how})")
        if not self.loop.running:
            raise FlightAborted("the control loop is not running")
        if not self._flying:
            return
        status = self.link.snapshot.status
        if not status.armed:
            raise FlightAborted(f"the vehicle disarmed{self._why()}")
        if status.mode not in (FlightMode.OFFBOARD, FlightMode.UNKNOWN):
            raise FlightAborted(f"the vehicle left {self.mode_name(FlightMode.OFFBOARD)} for "
                                f"{self.mode_name(status.mode)}{self._why()}")

    def _why(self, within_s: float = 3.0) -> str:
        """The vehicle's latest STATUSTEXT of the last ``within_s`` (s), as a reason."""
        now = time.monotonic()
        texts = [e.text for e in self.events if e.kind == "statustext" and now - e.t_mono_s <= within_s]
        return f" ({texts[-1]})" if texts else ""

    async def _wait(self, done: Callable[[LoopSample], bool], timeout_s: float, what: str, *,
                    vehicle_timeout_s: float | None = None) -> LoopSample:
        """Wait for ``done(sample)`` while checking every period that the flight is healthy.

        ``vehicle_timeout_s``: give up after that much vehicle time (a starved real-time
        SITL's clock runs slow); ``timeout_s`` of wall clock then only caps it.
        """
        self._check_flying()
        problem: list[FlightAborted] = []
        last = self.loop.last_sample
        t0 = last.t_s if last is not None else math.nan
        late: list[bool] = []

        def pred(s: LoopSample) -> bool:
            try:
                self._check_flying()
            except FlightAborted as exc:
                problem.append(exc)
                return True
            if done(s):
                return True
            if vehicle_timeout_s is not None and math.isfinite(t0) and math.isfinite(s.t_s) \
                    and s.t_s - t0 >= vehicle_timeout_s:
                late.append(True)
                return True
            return False

        try:
            sample = await self.loop.wait_for(pred, timeout_s)
        except TimeoutError:
            raise FlightAborted(f"{what}: not done within {timeout_s:.0f} s (wall clock)") from None
        except RuntimeError as exc:
            raise FlightAborted(f"{what}: {self.loop.failure or exc}") from None
        if problem:
            raise type(problem[0])(f"{what}: {problem[0]}")
        if late:
            raise FlightAborted(f"{what}: not done within {vehicle_timeout_s:.0f} s of vehicle time")
        return sample

    async def _fly(self, name: str, reference: Reference | ReferenceLike, duration_s: float, *,
                   done: Callable[[LoopSample], bool] | None = None, timeout_s: float | None = None,
                   start_at_t_s: float | None = None, engage: bool = False) -> StepStats:
        """Follow ``reference``; finish when its time has passed and ``done`` holds.

        ``engage``: the controller takes over with the reference (take-off).
        ``start_at_t_s``: the reference starts (and the controller engages) in the control
        period after the first one whose vehicle time is at or past it, not at once; the
        current reference goes on until then (see :meth:`takeoff`).
        """
        if not self.loop.engaged and not engage:
            raise FlightAborted(f"{name}: not flying; call takeoff() first (or take_over() an airborne vehicle)")
        wait_s = 0.0
        if start_at_t_s is not None:
            last = self.loop.last_sample
            t_now = last.t_s if last is not None else math.nan
            if math.isfinite(t_now) and t_now >= start_at_t_s:
                raise FlightAborted(f"{name}: vehicle time {t_now:.3f} s is already past start_at_t_s = "
                                    f"{start_at_t_s:.3f} s (arming or the step before took longer)")
            wait_s = start_at_t_s - t_now if math.isfinite(t_now) else 0.0
        st = self._begin(name)
        started = [start_at_t_s is None]

        def start() -> None:
            self.loop.set_reference(reference)
            if engage:
                self.loop.engage()

        def trigger(s: LoopSample) -> None:
            # runs inside the loop's period: the reference (and the engage) take effect at
            # the next period, whatever the event loop does meanwhile
            if not started[0] and start_at_t_s is not None and math.isfinite(s.t_s) \
                    and s.t_s >= start_at_t_s - 1e-9:
                started[0] = True
                start()

        remove_trigger = self.loop.add_sample_listener(trigger) if start_at_t_s is not None else None
        if start_at_t_s is None:
            start()
        wall = timeout_s if timeout_s is not None else 30.0 + 5.0 * (duration_s + wait_s)

        def finished(s: LoopSample) -> bool:
            if not started[0]:
                return False
            el = self.loop.reference_elapsed_s
            return math.isfinite(el) and el >= duration_s and (done is None or done(s))

        try:
            await self._wait(finished, wall, name)
        except BaseException as exc:
            self._end(False, str(exc) or type(exc).__name__)
            raise
        finally:
            if remove_trigger is not None:
                remove_trigger()
        self._end(True)
        return st

    def _here(self) -> Vec3:
        sp = self.loop.setpoint
        st = self.link.snapshot.state
        if self.loop.engaged or st is None:
            return sp.position_ned_m
        return st.position_ned_m

    # -- actions ------------------------------------------------------------------------
    async def start_offboard(self, *, stream_s: float = 0.5, timeout_s: float = 10.0) -> None:
        """Stream idle setpoints, switch to OFFBOARD, arm (PX4's order). Idempotent.

        Raises :class:`CommandDenied` with the vehicle's reason if mode or arming is refused.
        """
        if self._flying:
            return
        others = self.link.other_autopilots
        if others and getattr(getattr(self.link, "hub", None), "target_system_requested", 1) is None:
            raise CommandDenied("arm", 2, f"several vehicles on this link (systems "
                                f"{', '.join(str(s) for s in sorted([self.link.target_system, *others]))}): "
                                "say which one to fly with --system-id (target_system)")
        if self.taken_over:
            raise TakenOver(f"{self.taken_over}; call resume() once it is safe to fly it again")
        pre = self.preflight
        if pre is not None and not pre.report.safe and pre.policy != "accept":
            raise UnsafeFailsafe(pre.report)
        st0 = await self.link.next_state(-math.inf, timeout_s=timeout_s)
        # PX4 accepts OFFBOARD only after setpoints have streamed (> 2 Hz) for a while.
        t_need = st0.t_s + stream_s
        mono_need = time.monotonic() + min(stream_s, 0.5)
        await self.loop.wait_for(lambda s: s.t_s >= t_need and time.monotonic() >= mono_need, timeout_s)
        self._requested_mode = FlightMode.OFFBOARD
        self._disarm_expected = False
        await self.link.set_mode(FlightMode.OFFBOARD)
        if not self.link.snapshot.status.armed:
            await self.link.arm()
        status = lambda: self.link.snapshot.status  # noqa: E731
        await self._wait_vehicle_s(HEARTBEAT_CONFIRM_S, lambda: status().armed and status().mode in (
            FlightMode.OFFBOARD, FlightMode.UNKNOWN))
        self._flying = True

    def resume(self) -> None:
        """The operator takes the vehicle back after a take-over or a watchdog stop: the
        next :meth:`start_offboard` (or :meth:`hold_here`) may fly it again."""
        self.taken_over = ""
        self._flying = False
        self.handed_back = None
        self._hand_back_task = None
        self.link.suspend_heartbeat(False)
        self.loop.resume()

    async def take_over(self) -> None:
        """Start flying an already airborne vehicle: hold where it is now (OFFBOARD, armed)."""
        if self.loop.engaged:
            return
        state = await self.link.next_state(-math.inf, timeout_s=10.0)
        if self.ground_down_m is None and self.link.snapshot.status.landed_state is LandedState.ON_GROUND:
            self.ground_down_m = state.position_ned_m[2]
        self.loop.setpoint = Setpoint(state.position_ned_m, yaw_rad=frames.yaw_from_quat(state.q_wxyz))
        await self.start_offboard()
        self.loop.engage()

    async def takeoff(self, alt_m: float = 2.0, *, climb_speed_m_s: float = 0.5, settle_s: float = 1.0,
                      timeout_s: float | None = None, start_at_t_s: float | None = None) -> StepStats:
        """Arm in OFFBOARD and climb ``alt_m`` (m) above the current point, then settle.

        ``start_at_t_s`` (vehicle time, s): the controller engages and the climb starts in
        the control period after the first one at or past that time, from where the
        vehicle is in that period (:func:`climb_reference`), however long arming took.
        Benchmarks use it so that every controller meets the same wind at the same moment
        of a lockstep SITL's time. :class:`FlightAborted` if arming ended after it.
        """
        if not (math.isfinite(alt_m) and 0.2 <= alt_m <= 100.0):
            raise ValueError(f"takeoff alt_m = {alt_m}: must be within [0.2, 100] m")
        if start_at_t_s is not None and not math.isfinite(start_at_t_s):
            raise ValueError(f"takeoff start_at_t_s = {start_at_t_s}: must be a finite vehicle time")
        state = await self.link.next_state(-math.inf, timeout_s=10.0)
        start = state.position_ned_m
        if self.ground_down_m is None:
            self.ground_down_m = start[2]
        if self.geofence is not None and not self.loop.engaged:
            self.loop.set_geofence(self.geofence, start)  # centred on the take-off point
        if not self.loop.engaged:
            self.loop.setpoint = Setpoint(start, yaw_rad=frames.yaw_from_quat(state.q_wxyz))
        await self.start_offboard()
        if start_at_t_s is not None and not self.loop.engaged:
            climb = _ClimbFromEngage(self.link, alt_m, climb_speed_m_s)
            return await self._fly("takeoff", climb, climb.duration_s + settle_s, timeout_s=timeout_s,
                                   start_at_t_s=start_at_t_s, engage=True)
        here = self._here() if self.loop.engaged else start
        top = (here[0], here[1], start[2] - alt_m)
        ref = LineReference(here, top, speed_m_s=1.0, climb_speed_m_s=climb_speed_m_s,
                            yaw_rad=self.loop.setpoint.yaw_rad)
        self.loop.set_reference(ref)
        self.loop.engage()
        return await self._fly("takeoff", ref, ref.duration_s + settle_s, timeout_s=timeout_s)

    async def goto(self, north_m: float, east_m: float, down_m: float, *, speed_m_s: float = 1.0,
                   climb_speed_m_s: float = 0.5, tolerance_m: float = 0.3, settle_s: float = 1.0,
                   timeout_s: float | None = None) -> StepStats:
        """Fly a straight line to the NED point (m) within the speed limits (m/s)."""
        target = (float(north_m), float(east_m), float(down_m))
        if not all(math.isfinite(v) for v in target):
            raise ValueError(f"goto target {target} has a non-finite value")
        ref = LineReference(self._here(), target, speed_m_s=speed_m_s, climb_speed_m_s=climb_speed_m_s,
                            yaw_rad=self.loop.setpoint.yaw_rad)

        def near(s: LoopSample) -> bool:
            return s.state is not None and math.dist(s.state.position_ned_m, target) <= tolerance_m

        return await self._fly("goto", ref, ref.duration_s + settle_s, done=near, timeout_s=timeout_s)

    async def follow(self, reference: ReferenceLike, duration_s: float, *, name: str = "follow",
                     done: Callable[[LoopSample], bool] | None = None, start_at_t_s: float | None = None,
                     timeout_s: float | None = None) -> StepStats:
        """Follow any reference (``reference.setpoint(t)``, t = vehicle time since it
        started, s) for ``duration_s`` (vehicle time, s), then until ``done(sample)`` holds
        (checked each control period, inside it): a path of the caller's own (the bench's
        figure-8), the excitation of :func:`hexdob_gcs.flight.excite.excite`. The step is
        named ``name`` in :attr:`steps`. ``start_at_t_s`` as in :meth:`takeoff`: the current
        reference goes on until the period after the first one at or past that vehicle
        time. ``timeout_s``: wall clock (default 30 s + 5 × the duration)."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"{name} duration_s = {duration_s}: must be >= 0")
        return await self._fly(name, reference, duration_s, done=done, start_at_t_s=start_at_t_s,
                               timeout_s=timeout_s)

    async def hold(self, duration_s: float) -> StepStats:
        """Hold the current reference point for ``duration_s`` (vehicle time, s)."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"hold duration_s = {duration_s}: must be >= 0")
        return await self._fly("hold", HoldReference(self._here(), self.loop.setpoint.yaw_rad), duration_s)

    def set_geofence(self, fence: Geofence | None) -> None:
        """Fly inside ``fence`` (a cylinder around the take-off point; None: no fence).

        At the fence the app stops pushing outwards (the setpoint is kept inside), the
        current step fails with :class:`GeofenceStop`, and :func:`run_mission` then holds
        at the fence for ``fence.land_after_s`` and lands (:meth:`fence_hold_and_land`).
        Set before :meth:`takeoff`; set while flying, it is centred on the take-off point
        if known, else where the vehicle is.
        """
        self.geofence = fence
        if fence is None:
            self.loop.set_geofence(None)
        elif self.loop.engaged:
            st = self.link.snapshot.state
            here = st.position_ned_m if st is not None else self.loop.setpoint.position_ned_m
            ground = self.ground_down_m if self.ground_down_m is not None else here[2]
            self.loop.set_geofence(fence, (here[0], here[1], ground))

    async def fence_hold_and_land(self) -> StepStats:
        """Hold at the fence (the contained setpoint) for ``land_after_s``, then land."""
        fence = self.geofence
        wait_s = fence.land_after_s if fence is not None else 0.0
        self._fence_handling = True
        try:
            point = self.loop.setpoint
            await self._fly("fence hold", HoldReference(point.position_ned_m, point.yaw_rad), wait_s)
            return await self.land()
        finally:
            self._fence_handling = False
            self._fence_tripped = ""

    async def hold_here(self) -> None:
        """Hold where the vehicle is now (the console's hold key), taking it back into the
        app's mode if the operator had lost it (a take-over, a watchdog stop)."""
        state = self.link.snapshot.state
        if state is None:
            raise FlightAborted("hold: no position telemetry from the vehicle yet")
        if self.taken_over or self.loop.watchdog is Watchdog.STOPPED:
            self.resume()
        self.loop.setpoint = Setpoint(state.position_ned_m, yaw_rad=frames.yaw_from_quat(state.q_wxyz))
        if not self.loop.engaged:
            await self.start_offboard()
            self.loop.engage()
        elif self.link.snapshot.status.mode not in APP_MODES:
            self._requested_mode = FlightMode.OFFBOARD
            await self.link.set_mode(FlightMode.OFFBOARD)
            self._flying = True

    async def disarm(self, force: bool = False) -> None:
        """Disarm (``force``: even in the air, motors stop at once) and stop flying."""
        self._disarm_expected = True
        self.loop.disengage(landed=True)
        await self.link.disarm(force=force)
        self._flying = False

    async def path(self, shape: str = "figure8", *, size_m: float = 1.5, period_s: float = 16.0,
                   laps: int = 1) -> StepStats:
        """Fly a closed path (``figure8``, ``circle``, ``line``) from the current point."""
        ref = PathReference(self._here(), shape, size_m, period_s, laps, self.loop.setpoint.yaw_rad)
        return await self._fly(f"path:{shape}", ref, ref.duration_s)

    async def figure8(self, size_m: float = 1.5, period_s: float = 16.0, laps: int = 1) -> StepStats:
        """A figure-8: ``size_m`` north either side, half of it east, one lap per ``period_s``."""
        return await self.path("figure8", size_m=size_m, period_s=period_s, laps=laps)

    async def land(self, *, descent_speed_m_s: float = 0.5, disarm: bool = True,
                   timeout_s: float = 60.0) -> StepStats:
        """Descend at ``descent_speed_m_s`` to the ground, then disarm (see the module doc).

        Raises :class:`FlightAborted` if the vehicle does not touch down within
        ``timeout_s`` (vehicle time; the wall clock caps it at 30 s + 3 × that) or is
        still armed at the end.
        """
        here = self._here()
        ground = self.ground_down_m if self.ground_down_m is not None else here[2] + 100.0
        # aim a little below the ground so the vehicle settles on it, not above it
        bottom = (here[0], here[1], ground + 0.3)
        ref = LineReference(here, bottom, speed_m_s=1.0, climb_speed_m_s=descent_speed_m_s,
                            yaw_rad=self.loop.setpoint.yaw_rad)
        self.loop.set_fence_floor(False)  # the fence's floor must not hold the descent
        touchdown = Touchdown(self.ground_down_m)
        hover = float(getattr(self.loop.controller, "hover_thrust_norm", 0.5))

        dob_on = [bool(getattr(self.loop.controller, "dob_enabled", False))]

        def touched_down(s: LoopSample) -> bool:
            on_ground = self.link.snapshot.status.landed_state is LandedState.ON_GROUND
            st = s.state
            if st is None:
                return on_ground
            if dob_on[0] and self.ground_down_m is not None and st.position_ned_m[2] > self.ground_down_m - 0.3:
                # Near the ground, contact and ground effect are "disturbances" the DOB
                # would fight with tilt at touchdown: ramp its correction out.
                self.loop.set_dob(False)
                dob_on[0] = False
            at_floor = (s.diag is not None and s.diag.thrust_saturated and s.target is not None
                        and s.target.thrust_norm < hover)
            return touchdown.update(st.t_s, st.position_ned_m[2], st.velocity_ned_m_s[2], at_floor, on_ground)

        st = self._begin("land")
        self.loop.set_reference(ref)
        try:
            sample = await self._wait(touched_down, 30.0 + 3.0 * timeout_s, "land", vehicle_timeout_s=timeout_s)
            st.touchdown_t_s = sample.t_s
            if touchdown.how == "thrust":
                log.info("touchdown: the thrust at its lower limit for %.0f s, %.2f m above the take-off "
                         "height by the estimate", TOUCHDOWN_LOW_THRUST_S,
                         (touchdown.ground_down_m or 0.0) - (sample.state.position_ned_m[2] if sample.state else 0.0))
            # on the ground: level, minimum thrust, for as long as the vehicle's own land
            # detector takes (it refuses to disarm before)
            self._disarm_expected = True
            self.loop.disengage(landed=True)
            if disarm:
                await self._disarm_on_the_ground()
        except BaseException as exc:
            self._end(False, str(exc) or type(exc).__name__)
            raise
        self._end(True)
        return st

    async def _wait_vehicle_s(self, duration_s: float, done: Callable[[], bool]) -> bool:
        """Wait up to ``duration_s`` of vehicle time for ``done()``; True if it came true."""
        if done():
            return True
        t0 = self.loop.last_sample.t_s if self.loop.last_sample is not None else math.nan
        with contextlib.suppress(TimeoutError, RuntimeError):
            await self.loop.wait_for(
                lambda s: done() or (math.isfinite(t0) and math.isfinite(s.t_s) and s.t_s - t0 >= duration_s),
                30.0 + 3.0 * duration_s)
        return done()

    async def _disarm_on_the_ground(self) -> None:
        """Minimum thrust until ON_GROUND, disarm; else LAND mode and its own disarm."""
        status = lambda: self.link.snapshot.status  # noqa: E731
        await self._wait_vehicle_s(LAND_DETECT_S, lambda: not status().armed
                                   or status().landed_state is LandedState.ON_GROUND)
        if status().armed:
            try:
                await self.link.disarm()
            except CommandDenied as exc:
                self.events.append(VehicleEvent(time.monotonic(), "land", f"disarm refused ({exc}): "
                                                "switching to LAND to let the vehicle disarm itself", 4))
                log.warning("disarm refused after touchdown (%s): LAND mode, waiting for its own disarm", exc)
                self._requested_mode = FlightMode.LAND
                try:
                    await self.link.set_mode(FlightMode.LAND)
                except (CommandDenied, LinkError) as exc2:
                    raise FlightAborted(f"landed, but the vehicle refused both the disarm ({exc}) and "
                                        f"LAND ({exc2}): it is still armed") from None
                await self._wait_vehicle_s(LAND_MODE_DISARM_S, lambda: not status().armed)
            else:
                await self._wait_vehicle_s(HEARTBEAT_CONFIRM_S, lambda: not status().armed)
        if status().armed:
            raise FlightAborted(f"landed, but the vehicle is still armed{self._why()}")
        self._flying = False

    async def release(self, mode: str | None = None) -> HandBack | None:
        """Hand the vehicle back to its own hold or LAND (``mode`` or ``on_exit``) while the
        targets still stream (:func:`hexdob_gcs.flight.handover.hand_back`); None when
        there is nothing to hand back (on the ground, taken over, ``on_exit = "none"``)."""
        if self._hand_back_task is not None:
            return await asyncio.shield(self._hand_back_task)  # the loop gave up already
        mode = self.on_exit if mode is None else mode
        if mode == "none" or not self._flying or self.taken_over:
            return None  # after a take-over the mode is someone else's: never touch it
        return await self._hand_back("the app stops", mode)

    def close(self) -> None:
        for r in self._remove:
            r()


def climb_reference(start_ned_m: Vec3, alt_m: float, climb_speed_m_s: float,
                    yaw_rad: float = 0.0) -> LineReference:
    """The take-off climb of :meth:`Vehicle.takeoff` with ``start_at_t_s``: straight up
    ``alt_m`` (m) from ``start_ned_m`` (NED, m) at ``climb_speed_m_s`` (m/s), at rest at
    both ends (the in-process bench engine flies the same one)."""
    top = (start_ned_m[0], start_ned_m[1], start_ned_m[2] - alt_m)
    return LineReference(start_ned_m, top, speed_m_s=1.0, climb_speed_m_s=climb_speed_m_s, yaw_rad=yaw_rad)


class _ClimbFromEngage:
    """:func:`climb_reference` from where the vehicle is in the first period it is flown
    (the link's newest state then, at its heading): with ``start_at_t_s`` the engage
    moment is known only when it comes."""

    def __init__(self, link: VehicleLink, alt_m: float, climb_speed_m_s: float) -> None:
        self._link = link
        self._alt_m = alt_m
        self._climb_m_s = climb_speed_m_s
        self.line: LineReference | None = None
        self.duration_s = climb_reference((0.0, 0.0, 0.0), alt_m, climb_speed_m_s).duration_s

    def setpoint(self, t_s: float) -> Setpoint:
        if self.line is None:
            st = self._link.snapshot.state
            if st is None:  # cannot happen once the loop has run a period
                raise RuntimeError("take-off: no state to climb from")
            self.line = climb_reference(st.position_ned_m, self._alt_m, self._climb_m_s,
                                        frames.yaw_from_quat(st.q_wxyz))
        return self.line.setpoint(t_s)
