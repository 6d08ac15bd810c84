"""The fixed-rate offboard control loop: telemetry in, validated attitude targets out.

One :class:`ControlLoop` drives one :class:`~hexdob_gcs.link.base.VehicleLink` with one
controller (``hexdob_gcs.control.controller.Controller``)::

    loop = ControlLoop(link, controller, rate_hz=100.0, clock="auto")
    task = asyncio.create_task(loop.run())
    loop.setpoint = Setpoint((0.0, 0.0, -2.0))
    ...
    loop.stop(); await task

Clocks
------
When a period runs is the clock's: ``telemetry`` (a period per new state, the default
against a real vehicle), ``lockstep`` (the bundled SITL in lockstep: one target per
answered state), ``vehicle`` (the vehicle's time grid), ``monotonic`` (wall-clock
deadlines), or ``auto`` (asks the vehicle). Each is a small strategy in
:mod:`hexdob_gcs.flight.clocks`, chosen once when :meth:`ControlLoop.run` starts; the loop
runs the one chosen.

The DOB's input
---------------
The controller is fed ``state.accel_ned_m_s2``, the inertial acceleration the link
computed from HIGHRES_IMU (specific force rotated to NED by the attitude, gravity added
back: :func:`hexdob_gcs.frames.inertial_accel_from_imu`). The loop adds **no filter**:
the DOB's own ``Q·Λn⁻¹`` (relative degree 1, bandwidth 1/τ) is the low-pass that acts on
the measured acceleration, and an extra filter here would add phase lag the stability
bound on τ does not account for. The loop only guards the input: a state with any
non-finite value is not given to the controller (the period sends a level hover instead).

Safety
------
- Every target is validated before it is sent (finite, unit quaternion, thrust within
  ``[thrust_min, thrust_max]``, tilt within ``tilt_max_deg`` + 0.5°). An invalid target
  from the controller is replaced by ``controller.hold_level(state)``; if that is
  invalid too, nothing is sent in that period. Both are counted in :meth:`stats`.
- Watchdog on the age of the latest telemetry (monotonic time since it arrived):
  older than ``watchdog_hold_s`` (0.3 s) -> the DOB is frozen
  (``controller.set_dob_frozen(True)``) and a level hover is commanded
  (``controller.hold_level``); older than ``watchdog_stop_s`` (1 s) -> the loop stops
  sending and calls ``link.stop_setpoints()`` (MAVSDK's automatic resend too), so the
  vehicle's own offboard-loss failsafe takes over. The stop latches: fresh telemetry
  afterwards does not resume the stream until :meth:`ControlLoop.resume` is called.
- While not :attr:`ControlLoop.engaged` (before arming, after landing) the loop streams a
  level, idle-thrust target: PX4 wants setpoints streaming before it accepts OFFBOARD,
  and the controller's integrators must not wind up on the ground. If the vehicle is
  armed and not known to be on the ground (connecting to one in flight), the streamed
  target is ``controller.hold_level`` (level, hover thrust) instead, never idle thrust.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import time
from collections.abc import Callable
from typing import Any, Protocol

from hexdob_gcs import frames
from hexdob_gcs.control.geofence import Geofence
from hexdob_gcs.control.geofence import breach as geofence_breach
from hexdob_gcs.control.geofence import contain as geofence_contain
from hexdob_gcs.control.period import Fallback, Outcome, control_period
from hexdob_gcs.flight.clocks import (
    CLOCKS,
    MAX_RATE_HZ,
    MIN_RATE_HZ,
    Clock,
    ClockDriver,
    choose_clock,
)
from hexdob_gcs.flight.loopstats import LoopCounters, LoopSample, Watchdog, clock_text, percentiles
from hexdob_gcs.link.base import VehicleLink
from hexdob_gcs.types import (
    AttitudeTarget,
    ControlDiagnostics,
    LandedState,
    Setpoint,
    VehicleRebooted,
    VehicleState,
)

log = logging.getLogger(__name__)

__all__ = ["CLOCKS", "ControlLoop", "ControllerLike", "LoopSample", "ReferenceLike", "Watchdog", "clock_text",
           "level_target", "state_is_finite", "target_problem"]


class ControllerLike(Protocol):
    """What the loop needs of a controller (``hexdob_gcs.control.controller.Controller``)."""

    name: str

    def update(
        self, dt_s: float, state: VehicleState, setpoint: Setpoint
    ) -> tuple[AttitudeTarget, ControlDiagnostics]: ...

    def hold_level(self, state: VehicleState | None) -> AttitudeTarget: ...

    def set_dob_enabled(self, enabled: bool) -> None: ...

    def set_dob_frozen(self, frozen: bool) -> None: ...

    def reset(self) -> None: ...


class ReferenceLike(Protocol):
    """A reference trajectory: setpoint as a function of elapsed vehicle time (s)."""

    def setpoint(self, t_s: float) -> Setpoint: ...


def _finite(*values: float) -> bool:
    # A finite sum has only finite terms; the term-by-term check runs only when the sum
    # is not finite (a NaN or inf, or finite values overflowing it).
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def state_is_finite(state: VehicleState) -> bool:
    """True when every number in ``state`` is finite."""
    return _finite(
        state.t_s,
        *state.position_ned_m,
        *state.velocity_ned_m_s,
        *state.q_wxyz,
        *state.rates_frd_rad_s,
        *state.accel_ned_m_s2,
    )


def target_problem(
    target: AttitudeTarget,
    *,
    tilt_max_deg: float,
    thrust_min: float = 0.0,
    thrust_max: float = 1.0,
) -> str | None:
    """Why ``target`` must not be sent, or ``None`` if it is fine.

    Checks: all numbers finite, ``|q| = 1`` within 1e-3, ``thrust_min <= thrust <=
    thrust_max``, tilt of ``q`` within ``tilt_max_deg`` + 0.5°.
    """
    q = target.q_wxyz
    if not _finite(*q, target.thrust_norm, target.roll_rad, target.pitch_rad, target.yaw_rad):
        return "non-finite value"
    if len(q) == 4:
        w, x, y, z = q
        n = math.sqrt(w * w + x * x + y * y + z * z)
    else:
        n = math.sqrt(sum(c * c for c in q))
    if abs(n - 1.0) > 1e-3:
        return f"quaternion norm {n:.4f} != 1"
    if not thrust_min <= target.thrust_norm <= thrust_max:
        return f"thrust {target.thrust_norm:.3f} outside [{thrust_min}, {thrust_max}]"
    tilt_deg = math.degrees(frames.tilt_rad(q))
    if tilt_deg > tilt_max_deg + 0.5:
        return f"tilt {tilt_deg:.1f} deg > limit {tilt_max_deg} deg"
    return None


def level_target(thrust_norm: float, yaw_rad: float = 0.0) -> AttitudeTarget:
    """A level attitude at heading ``yaw_rad`` with the given normalized thrust."""
    q = frames.quat_from_euler(0.0, 0.0, yaw_rad)
    return AttitudeTarget(
        (float(q[0]), float(q[1]), float(q[2]), float(q[3])), float(thrust_norm), 0.0, 0.0, yaw_rad
    )


def _check_arguments(rate_hz: float, clock: str, watchdog_hold_s: float, watchdog_stop_s: float,
                     thrust_min: float, idle_thrust_norm: float, thrust_max: float) -> None:
    """Refuse what :class:`ControlLoop` cannot run with (ValueError)."""
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        raise ValueError(f"rate_hz = {rate_hz}: must be within [{MIN_RATE_HZ}, {MAX_RATE_HZ}] Hz")
    if clock not in CLOCKS:
        raise ValueError(f"clock = {clock!r}: use one of {', '.join(CLOCKS)}")
    if not 0.0 < watchdog_hold_s < watchdog_stop_s:
        raise ValueError(
            f"watchdog_hold_s = {watchdog_hold_s}, watchdog_stop_s = {watchdog_stop_s}: "
            "need 0 < hold < stop"
        )
    if not 0.0 <= thrust_min <= idle_thrust_norm <= thrust_max <= 1.0:
        raise ValueError("need 0 <= thrust_min <= idle_thrust_norm <= thrust_max <= 1")


class ControlLoop:
    """Run a controller against a vehicle link at a fixed rate (see the module doc).

    Parameters
    ----------
    link
        An open, connected :class:`VehicleLink`.
    controller
        The controller (``make_controller(...)``).
    rate_hz
        Control rate, 10..250 Hz (default 100).
    clock
        ``"auto"``, ``"telemetry"``, ``"vehicle"``, ``"lockstep"`` or ``"monotonic"``
        (:mod:`hexdob_gcs.flight.clocks`).
    watchdog_hold_s, watchdog_stop_s
        Telemetry age (s) at which the loop freezes the DOB and levels, and at which it
        stops sending.
    tlog
        A :class:`hexdob_gcs.tlog.TlogWriter`; each period's d̂, u_r, u are logged with
        the vehicle time of its state.
    tilt_max_deg, thrust_min, thrust_max
        Limits every target is checked against before sending.
    idle_thrust_norm
        Thrust of the level target streamed while not engaged (default 0: on the
        ground, armed or not, the motors idle).
    """

    def __init__(
        self,
        link: VehicleLink,
        controller: ControllerLike,
        *,
        rate_hz: float = 100.0,
        clock: str = "auto",
        watchdog_hold_s: float = 0.3,
        watchdog_stop_s: float = 1.0,
        tlog: Any | None = None,
        tilt_max_deg: float = 45.0,
        thrust_min: float = 0.0,
        thrust_max: float = 1.0,
        idle_thrust_norm: float = 0.0,
    ) -> None:
        _check_arguments(rate_hz, clock, watchdog_hold_s, watchdog_stop_s, thrust_min, idle_thrust_norm,
                         thrust_max)
        self.link = link
        self.controller = controller
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.clock_requested = clock
        self._clock: Clock | None = None  # chosen in run() (flight.clocks.choose_clock)
        self.watchdog_hold_s = watchdog_hold_s
        self.watchdog_stop_s = watchdog_stop_s
        self.tlog = tlog
        self.tilt_max_deg = tilt_max_deg
        self.thrust_min = thrust_min
        self.thrust_max = thrust_max
        self.idle_thrust_norm = idle_thrust_norm
        #: called once with the reason when the loop gives up flying on its own decision
        #: (telemetry lost, the loop stalled or failed): the vehicle is handed back to its own
        #: hold (:func:`hexdob_gcs.flight.handover.hand_back`)
        self.on_give_up: Callable[[str], None] | None = None
        self.failure = ""  # why run() failed ("" while it runs, or after a clean stop)
        self.last_sample: LoopSample | None = None
        self._init_commands()
        self._init_running()
        self._init_fence()

    def _init_commands(self) -> None:
        """What missions and the console set (taken at the next period)."""
        self._setpoint = Setpoint((0.0, 0.0, 0.0))
        self._reference: ReferenceLike | None = None
        self._reference_t0: float | None = None
        self._engaged = False
        self._engage_pending = False
        self._landed = False
        self._dob_request: bool | None = None
        self._handed_over = ""  # why someone else flies the vehicle now ("" = we do)

    def _init_running(self) -> None:
        """The running loop's state: listeners, the watchdog, the last state and send."""
        self._listeners: list[Callable[[LoopSample], None]] = []
        self._background: set[asyncio.Task[None]] = set()
        self._stop = asyncio.Event()
        self._running = False
        self._watchdog = Watchdog.OK
        self._last_state: VehicleState | None = None
        self._last_arrival_mono = math.nan
        self._last_send_mono = math.nan
        self._resumed_mono = math.nan  # the operator's last resume(): the stall watchdog counts from it too
        self._last_latency_s = math.nan  # of this period's send (arrival -> hand-off)
        self._last_send_s = math.nan  # of this period's send (hand-off -> return)
        self._last_target: AttitudeTarget | None = None
        self._c = LoopCounters()
        self._time_reset = False  # the vehicle rebooted: its clock starts again
        self._started_mono = math.nan
        self._first_t_s = math.nan

    def _init_fence(self) -> None:
        self._fence: Geofence | None = None
        self._fence_center: tuple[float, float, float] | None = None
        self._fence_floor = False
        self.fence_condition = ""

    @property
    def clock(self) -> str | None:
        """The clock the loop runs on (:data:`CLOCKS`; ``None`` until :meth:`run` chose it)."""
        return self._clock.name if self._clock is not None else None

    @property
    def telemetry_rate_hz(self) -> float:
        """The vehicle's measured state rate (Hz; NaN unless the telemetry clock measured it)."""
        return self._clock.stream_rate_hz if self._clock is not None else math.nan

    # -- commands from missions / the console (take effect at the next period) ---------
    @property
    def setpoint(self) -> Setpoint:
        """The setpoint held (when no reference is set); settable at any time."""
        return self._setpoint

    @setpoint.setter
    def setpoint(self, sp: Setpoint) -> None:
        if not _finite(*sp.position_ned_m, *sp.velocity_ned_m_s, *sp.accel_ned_m_s2, sp.yaw_rad):
            raise ValueError(f"setpoint has a non-finite value: {sp}")
        self._setpoint = sp
        self._reference = None

    def set_reference(self, reference: ReferenceLike | None) -> None:
        """Follow ``reference.setpoint(t)`` with t = vehicle time since the next period."""
        self._reference = reference
        self._reference_t0 = None

    @property
    def reference_elapsed_s(self) -> float:
        """Vehicle time (s) since the current reference started (NaN if none)."""
        if self._reference is None or self._reference_t0 is None or self._last_state is None:
            return math.nan
        return self._last_state.t_s - self._reference_t0

    @property
    def engaged(self) -> bool:
        """True when the controller flies (or will from the next period on); False
        streams a level idle target."""
        return self._engaged or self._engage_pending

    def engage(self) -> None:
        """Start flying with the controller (reset first, so no ground wind-up)."""
        if not self._engaged:
            self._engage_pending = True
            self._landed = False

    def disengage(self, *, landed: bool = False) -> None:
        """Go back to streaming the level target (``landed``: idle thrust, whatever the
        vehicle's landed state says; used after a touchdown the app detected itself)."""
        self._engaged = False
        self._engage_pending = False
        self._landed = landed

    def set_dob(self, enabled: bool) -> None:
        """Switch the DOB correction on/off at the next period (the controller is bumpless)."""
        self._dob_request = bool(enabled)

    @property
    def watchdog(self) -> Watchdog:
        return self._watchdog

    def resume(self) -> None:
        """Clear a latched watchdog stop or hand-over (after the operator has seen what happened)."""
        self._handed_over = ""
        # No send while handed over or stopped is not a stall: the stall watchdog counts
        # from now, else it would stop the stream the resumed loop has not sent yet.
        self._resumed_mono = time.monotonic()
        if self._watchdog is Watchdog.STOPPED:
            self._watchdog = Watchdog.OK
            self.controller.set_dob_frozen(False)

    def hand_over(self, reason: str) -> None:
        """Someone else flies the vehicle now (the pilot, another ground station, the
        vehicle's own failsafe): stop sending at once, and stop any automatic resend, so
        the app never fights them. Latched until :meth:`resume`."""
        if self._handed_over:
            return
        self._handed_over = reason or "handed over"
        log.warning("control loop: %s: no more targets", self._handed_over)
        task = asyncio.get_running_loop().create_task(self._stop_setpoints_quietly())
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def _stop_setpoints_quietly(self) -> None:
        try:
            await asyncio.wait_for(self.link.stop_setpoints(), timeout=2.0)
        except Exception as exc:
            self._problem(f"stop_setpoints failed: {exc!r}")

    # -- geofence ---------------------------------------------------------------------
    def set_geofence(self, fence: Geofence | None, center_ned_m: tuple[float, float, float] | None = None) -> None:
        """Keep every setpoint inside ``fence`` around ``center_ned_m`` (the take-off point)
        and watch the vehicle's position against it (:attr:`fence_condition`)."""
        if fence is not None and center_ned_m is None:
            raise ValueError("a geofence needs its centre (the take-off point, NED)")
        self._fence = fence
        self._fence_center = center_ned_m
        self._fence_floor = False
        self.fence_condition = ""

    def set_fence_floor(self, active: bool) -> None:
        """Apply the fence's minimum height (off on the ground, in take-off and landing)."""
        self._fence_floor = bool(active)

    def _apply_fence(self, state: VehicleState, setpoint: Setpoint) -> Setpoint:
        fence, center = self._fence, self._fence_center
        assert fence is not None and center is not None
        if not self._fence_floor and fence.min_alt_m > 0.0 and (
                center[2] - state.position_ned_m[2] >= fence.min_alt_m + fence.margin_m):
            self._fence_floor = True  # climbed through the floor: from now on it holds
        pos, moved = geofence_contain(fence, center, setpoint.position_ned_m, floor=self._fence_floor,
                                      position_ned_m=state.position_ned_m, velocity_ned_m_s=state.velocity_ned_m_s)
        out = geofence_breach(fence, center, state.position_ned_m, floor=self._fence_floor)
        if moved:
            # the contained point, with nothing feeding forward across the fence
            setpoint = Setpoint(pos, yaw_rad=setpoint.yaw_rad)
            self._setpoint = setpoint  # what `setpoint` reads back: the point actually held
        word = f"vehicle {out}" if out else ("setpoint held inside the fence" if moved else "")
        if word and not self.fence_condition:
            log.warning("geofence: %s", word)
        self.fence_condition = word
        return setpoint

    @property
    def handed_over(self) -> str:
        """Why the loop stopped sending for someone else ("" while it flies)."""
        return self._handed_over

    def add_sample_listener(self, cb: Callable[[LoopSample], None]) -> Callable[[], None]:
        """Call ``cb(sample)`` after every period (must not block); returns a remover."""
        self._listeners.append(cb)

        def remove() -> None:
            if cb in self._listeners:
                self._listeners.remove(cb)

        return remove

    async def wait_for(self, predicate: Callable[[LoopSample], bool], timeout_s: float) -> LoopSample:
        """Wait (monotonic ``timeout_s``) for a period whose sample satisfies ``predicate``.

        Raises :class:`TimeoutError`, or :class:`RuntimeError` if the loop ends first.
        """
        fut: asyncio.Future[LoopSample] = asyncio.get_running_loop().create_future()

        def cb(sample: LoopSample) -> None:
            if not fut.done() and predicate(sample):
                fut.set_result(sample)

        remove = self.add_sample_listener(cb)
        stopper: asyncio.Future[Any] = asyncio.ensure_future(self._stop.wait())
        waiters: set[asyncio.Future[Any]] = {fut, stopper}
        try:
            done, _ = await asyncio.wait(waiters, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
            if fut in done:
                return fut.result()
            if stopper in done:
                raise RuntimeError("the control loop stopped")
            raise TimeoutError(f"no control period met the condition within {timeout_s:.1f} s")
        finally:
            remove()
            stopper.cancel()
            if not fut.done():
                fut.cancel()

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current period."""
        self._stop.set()

    @property
    def running(self) -> bool:
        return self._running

    # -- statistics --------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters and percentiles: period (jitter), latency, compute time, all in ms."""
        c = self._c
        period = percentiles([p * 1e3 for p in c.periods_s])
        jitter = [abs(p - self.period_s) * 1e3 for p in c.periods_s]
        elapsed_mono = time.monotonic() - self._started_mono if math.isfinite(self._started_mono) else math.nan
        elapsed_vehicle = (
            self._last_state.t_s - self._first_t_s if self._last_state is not None and math.isfinite(self._first_t_s) else math.nan
        )
        return {
            "clock": self.clock,
            "rate_hz": self.rate_hz,
            "periods": c.periods,
            "sent": c.sent,
            "send_errors": c.send_errors,
            "invalid_targets": c.invalid_targets,
            "unsent_periods": c.unsent_periods,
            "controller_errors": c.controller_errors,
            "bad_states": c.bad_states,
            "missed_deadlines": c.missed_deadlines,
            "watchdog_hold_events": c.watchdog_hold_events,
            "watchdog_stop_events": c.watchdog_stop_events,
            "loop_stalls": c.loop_stalls,
            "lockstep_resends_suppressed": c.lockstep_resends_suppressed,
            "lockstep_echo": self._clock is not None and self._clock.echo,
            "lockstep_resends": c.lockstep_resends,
            "deadline_fallbacks": c.deadline_fallbacks,
            "states_reused": c.states_reused,
            "burst_states": c.burst_states,
            "telemetry_rate_hz": self.telemetry_rate_hz,
            "controller_period_s": float(getattr(self.controller, "dt_s", self.period_s)),
            "rate_changes": c.rate_changes,
            "watchdog": self._watchdog.name,
            "handed_over": self._handed_over,
            "last_problem": c.last_problem,
            "period_ms": period,
            "jitter_ms": percentiles(jitter),
            "latency_ms": percentiles([x * 1e3 for x in c.latencies_s]),
            "send_ms": percentiles([x * 1e3 for x in c.sends_s]),
            "compute_ms": percentiles([x * 1e3 for x in c.compute_s]),
            "elapsed_wall_s": elapsed_mono,
            "elapsed_vehicle_s": elapsed_vehicle,
        }

    # -- running -----------------------------------------------------------------------
    async def run(self) -> None:
        """Run until :meth:`stop`. Never raises for bad telemetry or a failing send."""
        if self._running:
            raise RuntimeError("ControlLoop.run() is already running")
        self._running = True
        self._stop.clear()
        self._started_mono = time.monotonic()
        remove_listener = self.link.add_listener(self._on_link_event)
        # What exists now is the app's long-lived state (configs, links, models, the
        # console): out of every collection, so no period waits for a full one (23 ms seen
        # from a 120 MB heap; what the loop makes from here on is collected as ever).
        gc.freeze()
        try:
            clock = self._clock = await choose_clock(self.clock_requested, _ClockPort(self))
            log.info("control loop: %s clock at %.0f Hz", clock.name, self.rate_hz)
            supervisor = asyncio.create_task(self._supervise(), name="control-loop-supervisor")
            try:
                await clock.run()
            except Exception as exc:  # a bug, not the vehicle: hand it back, never exit silently
                self.failure = f"control loop failed: {exc!r}"
                log.exception("%s", self.failure)
                self._give_up(self.failure)
            finally:
                supervisor.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await supervisor
        finally:
            gc.unfreeze()
            remove_listener()
            self._running = False
            self._stop.set()

    def _on_link_event(self, event: Any) -> None:
        if isinstance(event, VehicleRebooted):
            # every vehicle time the loop keeps belongs to the old boot: start again, or
            # next_state(last_t) would ignore the new vehicle until its clock passed the old
            self._time_reset = True
            self._first_t_s = math.nan
            if self._clock is not None:
                self._clock.restart()

    async def _supervise(self) -> None:
        """Stall watchdog: the loop itself stuck (a send or a wait that never returns).

        MAVSDK would go on re-sending the last setpoint by itself, so a stuck loop must
        still stop the stream: after ``watchdog_stop_s`` without a send (while not
        already stopped) this task calls ``link.stop_setpoints()`` and latches STOPPED.
        (A controller that blocks the event loop itself cannot be caught from here.)
        """
        while not self._stop.is_set():
            try:
                await asyncio.wait_for(self._stop.wait(), timeout=0.1)
                return
            except TimeoutError:
                pass
            quiet = self._quiet_s(time.monotonic())
            if quiet is not None and quiet > self.watchdog_stop_s:
                self._watchdog = Watchdog.STOPPED
                self._c.watchdog_stop_events += 1
                self._c.loop_stalls += 1
                log.warning("control loop stalled for %.2f s: stopping the setpoint stream", quiet)
                self._give_up(f"the control loop stalled for {quiet:.1f} s")
                try:
                    await asyncio.wait_for(self.link.stop_setpoints(), timeout=2.0)
                except Exception as exc:
                    self._problem(f"stop_setpoints failed: {exc!r}")

    def _give_up(self, reason: str) -> None:
        """Tell the owner the loop stops flying on its own decision (never raises)."""
        if self.on_give_up is None:
            return
        try:
            self.on_give_up(reason)
        except Exception as exc:
            self._problem(f"on_give_up failed: {exc!r}")

    def _quiet_s(self, now_mono: float) -> float | None:
        """How long (s) the loop has not sent while it should have, or None when it is not
        its to send (stopped, handed over, not started yet). Counted from the last send or
        the last :meth:`resume`, whichever is later."""
        if self._watchdog is Watchdog.STOPPED or self._handed_over:
            return None
        if not math.isfinite(self._last_send_mono):
            return None
        resumed = self._resumed_mono if math.isfinite(self._resumed_mono) else -math.inf
        return now_mono - max(self._last_send_mono, resumed)

    def _telemetry_age(self) -> float:
        if not math.isfinite(self._last_arrival_mono):
            return math.inf
        return time.monotonic() - self._last_arrival_mono

    def _mark_arrival(self, state: VehicleState, arrival_mono: float) -> None:
        self._last_arrival_mono = arrival_mono
        if not math.isfinite(self._first_t_s):
            self._first_t_s = state.t_s

    async def _on_no_telemetry(self) -> None:
        """Watchdog path: telemetry is late (or never came)."""
        age = self._telemetry_age()
        if self._handed_over:
            self._emit_watchdog_sample(age, None)  # someone else flies: nothing to guard
            return
        if not math.isfinite(age):
            # Never had a state: keep priming (lockstep) at the control rate, idle only.
            if self._watchdog is Watchdog.OK:
                self._send_idle_or_hold(None, hold=self._vehicle_airborne())
            return
        if age > self.watchdog_stop_s:
            if self._watchdog is not Watchdog.STOPPED:
                self._watchdog = Watchdog.STOPPED
                self._c.watchdog_stop_events += 1
                log.warning("telemetry %.2f s old: stopping the setpoint stream (vehicle failsafe takes over)", age)
                self._give_up(f"telemetry lost for {age:.1f} s")
                try:
                    await self.link.stop_setpoints()
                except Exception as exc:
                    self._problem(f"stop_setpoints failed: {exc!r}")
            self._emit_watchdog_sample(age, None)
            return
        if age > self.watchdog_hold_s:
            if self._watchdog is Watchdog.OK:
                self._watchdog = Watchdog.HOLD
                self._c.watchdog_hold_events += 1
                log.warning("telemetry %.2f s old: freezing d_hat, commanding level hover", age)
                self.controller.set_dob_frozen(True)
            if self._watchdog is Watchdog.HOLD:
                target = self._send_idle_or_hold(self._last_state, hold=self._engaged or self._vehicle_airborne())
                self._emit_watchdog_sample(age, target)
            else:
                self._emit_watchdog_sample(age, None)
            return
        # young enough: a lockstep plant waiting for a target (or a lost datagram)
        if (self._watchdog is Watchdog.OK and self._last_target is not None and self._clock is not None
                and self._clock.quiet_resend()):
            self._send(self._last_target, self._last_state, math.nan)

    def _emit_watchdog_sample(self, age: float, target: AttitudeTarget | None) -> None:
        now = time.monotonic()
        sample = LoopSample(
            t_s=self._last_state.t_s if self._last_state else math.nan,
            state=self._last_state,
            setpoint=self._setpoint,
            target=target,
            diag=None,
            truth=self.link.snapshot.truth,
            period_s=now - self._last_send_mono if math.isfinite(self._last_send_mono) else math.nan,
            latency_s=math.nan,
            watchdog=self._watchdog,
            engaged=self._engaged,
            mono_s=now,
            telemetry_age_s=age,
        )
        self._c.periods += 1
        self._publish(sample)

    def _vehicle_airborne(self) -> bool:
        """Armed and not known to be on the ground: idle thrust would drop it."""
        if self._landed:
            return False
        status = self.link.snapshot.status
        return status.armed and status.landed_state is not LandedState.ON_GROUND

    def _send_idle_or_hold(self, state: VehicleState | None, hold: bool = False) -> AttitudeTarget | None:
        if hold:
            try:
                target = self.controller.hold_level(state)
            except Exception as exc:
                self._problem(f"hold_level failed: {exc!r}")
                return None
        else:
            yaw = frames.yaw_from_quat(state.q_wxyz) if state is not None else self._setpoint.yaw_rad
            target = level_target(self.idle_thrust_norm, yaw)
        problem = self._check(target)
        if problem is not None:
            self._c.invalid_targets += 1
            self._problem(f"hold/idle target invalid ({problem}): not sent")
            return None
        self._send(target, state, math.nan)
        return target

    def _check(self, target: AttitudeTarget) -> str | None:
        return target_problem(
            target, tilt_max_deg=self.tilt_max_deg, thrust_min=self.thrust_min, thrust_max=self.thrust_max
        )

    def _problem(self, text: str) -> None:
        if text != self._c.last_problem:
            log.warning("control loop: %s", text)
        self._c.last_problem = text

    def _send(self, target: AttitudeTarget, state: VehicleState | None, arrival_mono: float) -> bool:
        if self._watchdog is Watchdog.STOPPED or self._handed_over:
            return False  # latched: the vehicle's failsafe (or its pilot) is in charge
        if self._clock is not None and not self._clock.may_send(self._last_send_mono):
            return False  # lockstep: the plant has not answered the last target yet
        answers = state if state is not None else self._last_state
        try:
            handed = self.link.send_attitude_target_nowait(
                target, answers_t_s=answers.t_s if answers is not None else None)
        except Exception as exc:
            self._c.send_errors += 1
            self._problem(f"send failed: {exc!r}")
            return False
        now = time.monotonic()
        # The target is out when the link handed it to the operating system; a link that
        # does not say when is timed to the return of its call.
        out = handed if isinstance(handed, float) and handed <= now else now
        if math.isfinite(self._last_send_mono):
            self._c.periods_s.append(out - self._last_send_mono)
        self._last_send_mono = out
        self._last_send_s = now - out
        self._c.sends_s.append(self._last_send_s)
        if math.isfinite(arrival_mono):
            self._last_latency_s = out - arrival_mono
            self._c.latencies_s.append(self._last_latency_s)
        self._c.sent += 1
        self._last_target = target
        return True

    def _period_inputs(self, state: VehicleState) -> Setpoint:
        """The setpoint a period with a finite ``state`` flies (the reference's, within the
        fence); the oracle is given the SITL's true disturbance."""
        if self._reference is not None:
            if self._reference_t0 is None:
                self._reference_t0 = state.t_s
            try:
                sp = self._reference.setpoint(state.t_s - self._reference_t0)
            except Exception as exc:
                self._problem(f"reference failed: {exc!r}")
                sp = self._setpoint
            if _finite(*sp.position_ned_m, *sp.velocity_ned_m_s, *sp.accel_ned_m_s2, sp.yaw_rad):
                self._setpoint = sp
        setpoint = self._setpoint
        if self._fence is not None:
            setpoint = self._apply_fence(state, setpoint)
        if getattr(self.controller, "is_oracle", False):
            # The oracle cancels the SITL's true disturbance (benchmark reference only).
            truth = self.link.snapshot.truth
            ff = (truth.accel_ned_m_s2[0], truth.accel_ned_m_s2[1]) if truth is not None else None
            try:
                self.controller.set_disturbance_feedforward(ff)  # type: ignore[attr-defined]
            except Exception as exc:
                self._problem(f"oracle feedforward rejected: {exc!r}")
        return setpoint

    def _period(self, state: VehicleState, dt_s: float) -> None:
        t_begin = time.monotonic()
        self._last_latency_s = self._last_send_s = math.nan
        arrival = self._last_arrival_mono
        prev_period = t_begin - self._last_send_mono if math.isfinite(self._last_send_mono) else math.nan
        if self._watchdog is Watchdog.STOPPED:
            # Latched: telemetry is back but the vehicle's failsafe owns it until resume().
            self._last_state = state
            self._emit_watchdog_sample(self._telemetry_age(), None)
            return
        if self._watchdog is Watchdog.HOLD:
            self._watchdog = Watchdog.OK
            self.controller.set_dob_frozen(False)
            log.info("telemetry back: DOB unfrozen")
        if self._dob_request is not None:
            try:
                self.controller.set_dob_enabled(self._dob_request)
            except Exception as exc:
                self._problem(f"set_dob_enabled failed: {exc!r}")
            self._dob_request = None
        if self._engage_pending:
            self.controller.reset()
            self._engaged = True
            self._engage_pending = False

        finite = state_is_finite(state)
        setpoint = self._setpoint
        if finite:
            self._last_state = state
            setpoint = self._period_inputs(state)
        # The period's decision is hexdob_gcs.control.period's (the in-process engine's too).
        p = control_period(self.controller.update, state, setpoint, dt_s, state_ok=finite,
                           engaged=self._engaged, last_state=self._last_state, check=self._check)
        out, target = p.outcome, p.target
        if p.diag is not None:  # the controller ran
            self._c.compute_s.append(time.monotonic() - t_begin)
        if out is Outcome.SEND and target is not None:
            target = target if self._send(target, state, arrival) else None
        else:
            if out is Outcome.BAD_STATE:
                self._c.bad_states += 1
                self._problem("state has a non-finite value: sending a level hold")
            elif out is Outcome.CONTROLLER_ERROR:
                self._c.controller_errors += 1
                self._problem(f"controller.update failed: {p.problem}: sending a level hold")
            elif out is Outcome.INVALID_TARGET:
                self._c.invalid_targets += 1
                self._problem(f"controller target rejected ({p.problem}): sending a level hold")
            hold = p.fallback is Fallback.HOLD or self._vehicle_airborne()
            target = self._send_idle_or_hold(p.fallback_from, hold=hold)
        if target is None and p.diag is not None:
            self._c.unsent_periods += 1
        if self.tlog is not None and p.diag is not None:
            try:
                self.tlog.write_diagnostics(
                    state.t_s, p.diag, setpoint=setpoint, state=state, watchdog_level=int(self._watchdog)
                )
            except Exception as exc:
                self._problem(f"tlog write failed: {exc!r}")
        self._finish(state, setpoint, target, p.diag, prev_period, arrival)

    def _finish(
        self,
        state: VehicleState,
        setpoint: Setpoint,
        target: AttitudeTarget | None,
        diag: ControlDiagnostics | None,
        period_s: float,
        arrival: float,
    ) -> None:
        now = time.monotonic()
        self._c.periods += 1
        sample = LoopSample(
            t_s=state.t_s,
            state=state,
            setpoint=setpoint,
            target=target,
            diag=diag,
            truth=self.link.snapshot.truth,
            period_s=period_s,
            latency_s=self._last_latency_s if target is not None else math.nan,
            watchdog=self._watchdog,
            engaged=self._engaged,
            mono_s=now,
            telemetry_age_s=now - arrival if math.isfinite(arrival) else math.nan,
            fence=self.fence_condition,
            send_s=self._last_send_s if target is not None else math.nan,
        )
        self._publish(sample)

    def _publish(self, sample: LoopSample) -> None:
        self.last_sample = sample
        for cb in list(self._listeners):
            try:
                cb(sample)
            except Exception as exc:  # a listener must never break the loop
                self._problem(f"sample listener failed: {exc!r}")


class _ClockPort(ClockDriver):
    """What the loop's clock sees of it (:class:`hexdob_gcs.flight.clocks.ClockDriver`)."""

    def __init__(self, loop: ControlLoop) -> None:
        self._loop = loop
        self.link = loop.link
        self.controller = loop.controller
        self.rate_hz = loop.rate_hz
        self.period_s = loop.period_s
        self.watchdog_hold_s = loop.watchdog_hold_s

    @property
    def counters(self) -> LoopCounters:
        return self._loop._c

    @property
    def watchdog(self) -> Watchdog:
        return self._loop._watchdog

    @property
    def stopping(self) -> bool:
        return self._loop._stop.is_set()

    @property
    def time_reset_pending(self) -> bool:
        return self._loop._time_reset

    @property
    def has_last_target(self) -> bool:
        return self._loop._last_target is not None

    async def wait_stop(self, timeout_s: float) -> bool:
        try:
            await asyncio.wait_for(self._loop._stop.wait(), timeout=timeout_s)
        except TimeoutError:
            return False
        return True

    def take_time_reset(self) -> bool:
        loop = self._loop
        reset, loop._time_reset = loop._time_reset, False
        return reset

    def telemetry_age_s(self) -> float:
        return self._loop._telemetry_age()

    def mark_arrival(self, state: VehicleState, arrival_mono: float) -> None:
        self._loop._mark_arrival(state, arrival_mono)

    def fly_period(self, state: VehicleState, dt_s: float) -> None:
        if self._loop._stop.is_set():
            # stop() came while the clock waited for this state: the loop returns after the
            # current period, it does not start one more (no controller run, no target
            # after the stop; the telemetry clock's state hook refuses it the same way)
            return
        self._loop._period(state, dt_s)

    async def no_telemetry(self) -> None:
        await self._loop._on_no_telemetry()

    def prime(self) -> None:
        loop = self._loop
        loop._send_idle_or_hold(None, hold=loop._vehicle_airborne())

    def resend_last(self) -> bool:
        loop = self._loop
        if loop._last_target is None:
            return False
        return loop._send(loop._last_target, loop._last_state, math.nan)

    def problem(self, text: str) -> None:
        self._loop._problem(text)
