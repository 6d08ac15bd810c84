"""The live :class:`~hexdob_gcs.tui.backend.ConsoleBackend`: a real link and control loop.

The link, the controller and the :class:`~hexdob_gcs.flight.loop.ControlLoop` run in their
own thread with their own asyncio event loop, so the screen's rendering (a few ms per
frame) never sits between a telemetry message and the target it causes. The UI thread
only

- reads immutable values (``link.snapshot``, the latest :class:`LoopSample`, the
  :class:`TelemetryHistory` the sample listener fills at ≤ 25 Hz), and
- submits actions to the control thread (``run_coroutine_threadsafe``) and awaits them.

The same class flies headless (``hexdob-gcs demo --headless``): nothing here imports
textual.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable, Coroutine
from pathlib import Path
from typing import Any, TypeVar

from hexdob_gcs.flight.linkmodel import round_trip_spread
from hexdob_gcs.tui.backend import (
    ActionRefused,
    ConsoleEvent,
    ConsoleView,
    DobView,
    Limits,
    LinkView,
    LoopView,
    TelemetryHistory,
    next_tau_s,
)
from hexdob_gcs.types import CommandResult, LandedState, StatusText

log = logging.getLogger(__name__)

T = TypeVar("T")

TAKEOFF_CLIMB_M_S = 0.7
LAND_DESCENT_M_S = 0.5


def _short_gil_slices(interval_s: float = 0.001) -> None:
    """Let the control thread take the GIL within ~1 ms of waking up.

    CPython hands the GIL over every ``sys.getswitchinterval()`` (5 ms by default);
    while the screen renders in the main thread, a telemetry packet would otherwise wait
    up to that long. 1 ms costs a little throughput and bounds the added jitter.
    """
    if sys.getswitchinterval() > interval_s:
        sys.setswitchinterval(interval_s)


class LiveBackend:
    """Fly one vehicle through :func:`hexdob_gcs.api.connect` (link + controller + loop).

    Parameters
    ----------
    url : str
        Vehicle URL (pymavlink or MAVSDK form). Ignored when ``sitl`` is given.
    backend : str
        ``"pymavlink"`` or ``"mavsdk"``.
    controller : str
        Controller name for ``make_controller`` (``"dob"``, ``"pid"``, …).
    autopilot : str | None
        Force ``"px4"`` or ``"ardupilot"``; None detects from the heartbeat.
    rate_hz : float
        Control rate (Hz).
    clock : str
        ``ControlLoop`` clock (``"auto"``, ``"vehicle"``, ``"lockstep"``, ``"monotonic"``).
    sitl : dict | None
        Keyword arguments for :class:`sitl.launcher.SitlProcess`: start the bundled SITL
        in the control thread and connect to it (the demo).
    log_dir : str
        Where the log key writes ``.tlog`` files.
    connect_timeout_s : float
        How long to wait for the vehicle's first heartbeat.
    system_id : int | None
        The vehicle's MAVLink system id (None: the only autopilot on the link).
    identify : bool
        After every take-off, identify the inner loop (:meth:`identify`) before holding.
    model : str
        Which model the DOB flies (``connect(model=...)``, :mod:`hexdob_gcs.flight.ownmodel`):
        ``"auto"`` the vehicle's own, identified after the first take-off when the app has
        none; ``"no-identify"`` the cascade alone then; ``"config"`` the controller config's.
    """

    def __init__(
        self,
        url: str = "udpin:0.0.0.0:14540",
        *,
        backend: str = "pymavlink",
        controller: str = "dob",
        autopilot: str | None = None,
        rate_hz: float = 100.0,
        clock: str = "auto",
        sitl: dict[str, Any] | None = None,
        log_dir: str = ".",
        connect_timeout_s: float = 15.0,
        vehicle_config: str | None = None,
        controller_config: str | list[str] | None = None,
        system_id: int | None = None,
        history_window_s: float = 20.0,
        identify: bool = False,
        failsafe: str = "check",
        source_system: int | None = None,
        model: str = "auto",
        link_rate_bps: float | None = None,
        forward: list[str] | None = None,
    ) -> None:
        self.url = url
        self._quality_mono = -math.inf
        self._quality = (math.nan, math.nan)
        self.forward = list(forward or [])
        self.model_policy = model
        self.link_rate_bps = link_rate_bps
        self.failsafe = failsafe
        self.source_system = source_system
        self.backend_name = backend
        self.controller_name = controller
        self.autopilot = autopilot
        self.rate_hz = rate_hz
        self.clock = clock
        self.sitl_kwargs = sitl
        self.log_dir = Path(log_dir)
        self.connect_timeout_s = connect_timeout_s
        self.vehicle_config = vehicle_config
        self.controller_config = controller_config
        self.system_id = system_id
        self.identify_after_takeoff = identify
        self.history = TelemetryHistory(window_s=history_window_s)
        self.sitl: Any = None
        self.vehicle: Any = None
        self.link: Any = None
        self.loop: Any = None
        self.controller: Any = None
        self.limits = Limits()
        self._events: deque[ConsoleEvent] = deque(maxlen=2000)
        self._last_statustext: StatusText | None = None
        self._periods_s: deque[float] = deque(maxlen=250)
        self._latencies_s: deque[float] = deque(maxlen=250)
        self._vehicle_t: deque[float] = deque(maxlen=250)
        self._last_sample: Any = None
        self._activity = "connecting"
        self._mission = ""
        self._flight_task: asyncio.Task[None] | None = None
        self._tlog: Any = None
        self._aloop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._done: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._stop: asyncio.Event | None = None
        self._closing = False
        self.final_stats: dict[str, Any] | None = None

    # ---- lifecycle ------------------------------------------------------------------

    async def start(self) -> None:
        """Start the control thread; return once the vehicle answered and the loop runs."""
        _short_gil_slices()
        self._thread = threading.Thread(target=self._thread_main, name="hexdob-control", daemon=True)
        self._thread.start()
        await asyncio.wrap_future(self._ready)

    def start_blocking(self, timeout_s: float | None = None) -> None:
        """:meth:`start` for synchronous callers (headless demo)."""
        _short_gil_slices()
        self._thread = threading.Thread(target=self._thread_main, name="hexdob-control", daemon=True)
        self._thread.start()
        self._ready.result(timeout=timeout_s)

    def _thread_main(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # reported through the futures
            if not self._ready.done():
                self._ready.set_exception(exc)
        finally:
            if not self._done.done():
                self._done.set_result(None)

    async def _main(self) -> None:
        from hexdob_gcs.api import connect
        from hexdob_gcs.config import load_controller_config

        self._aloop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with contextlib.AsyncExitStack() as stack:
            try:
                url = self.url
                if self.sitl_kwargs is not None:
                    from sitl.launcher import SitlProcess

                    self._activity = "starting SITL"
                    self.sitl = await stack.enter_async_context(SitlProcess(**self.sitl_kwargs))
                    url = self.sitl.mavsdk_url if self.backend_name == "mavsdk" else self.sitl.client_url
                    self.url = url
                    self._event(f"SITL started (wind {self.sitl_kwargs.get('wind', 'default')}): {url}")
                self._activity = "connecting"
                self._event(f"waiting for a vehicle on {url} ({self.backend_name})…")
                # the app's own connect(): link, controller and loop exactly as `fly` has them
                self.vehicle = await stack.enter_async_context(connect(
                    url, self.backend_name, self.controller_name, autopilot=self.autopilot,
                    rate_hz=self.rate_hz, clock=self.clock, vehicle_config=self.vehicle_config,
                    controller_config=self.controller_config, on_exit="hold",
                    connect_timeout_s=self.connect_timeout_s, system_id=self.system_id,
                    failsafe=self.failsafe, source_system=self.source_system, model=self.model_policy,
                    link_rate_bps=self.link_rate_bps,
                    forward=self.forward))
                self.link = self.vehicle.link
                if self.vehicle.model_choice is not None:
                    for note in self.vehicle.model_choice.notes:
                        self._event(note, 4)
                    self._event(f"DOB model: {self.vehicle.model_choice.text}")
                if self.vehicle.preflight is not None:
                    for line in self.vehicle.preflight.text().splitlines():
                        self._event(line.strip())
                self.loop = self.vehicle.loop
                self.controller = self.loop.controller
                self.link.add_listener(self._on_link_event)
                ccfg = load_controller_config(self.controller_config)
                self.limits = Limits(self.loop.tilt_max_deg, ccfg.thrust_min_norm, self.loop.thrust_max)
                self.loop.add_sample_listener(self._on_sample)
                # PX4 accepts OFFBOARD only while setpoints stream: be ready once they do
                # (the loop first watches telemetry ~0.6 s to pick its clock)
                await self.loop.wait_for(lambda s: s.target is not None, 10.0)
                self._event(f"connected: {self.link.autopilot.value} vehicle, controller "
                            f"{self.controller_name}, loop {self.rate_hz:g} Hz")
                self._activity = "idle"
            except BaseException as exc:
                if not self._ready.done():
                    self._ready.set_exception(exc)
                raise
            self._ready.set_result(None)
            try:
                await self._stop.wait()
            finally:
                await self._shutdown()

    async def _shutdown(self) -> None:
        """Stop the flight task and close the log; ``connect()``'s exit then leaves a flying
        vehicle in HOLD (:meth:`hexdob_gcs.api.Vehicle.release`, never after a take-over)."""
        if self._flight_task is not None:
            self._flight_task.cancel()
        # connect()'s exit stops the loop; take the figures while it still runs
        self.final_stats = self.loop.stats()
        self._close_tlog()

    async def close(self) -> None:
        """Stop everything (bounded); safe to call twice or before :meth:`start` finished."""
        await asyncio.wrap_future(self._close_future())

    def close_blocking(self, timeout_s: float = 15.0) -> None:
        with contextlib.suppress(concurrent.futures.TimeoutError):
            self._close_future().result(timeout=timeout_s)

    def _close_future(self) -> concurrent.futures.Future[None]:
        if not self._closing and self._aloop is not None and self._stop is not None:
            self._closing = True
            with contextlib.suppress(RuntimeError):  # event loop already closed
                self._aloop.call_soon_threadsafe(self._stop.set)
        if self._thread is None:
            f: concurrent.futures.Future[None] = concurrent.futures.Future()
            f.set_result(None)
            return f
        return self._done

    def exit_report(self) -> list[str]:
        """Lines to print after the console closed: loop timing over the whole session."""
        s = self.final_stats
        if not s:
            return []
        from hexdob_gcs.flight.loop import clock_text

        j, lat = s["jitter_ms"], s["latency_ms"]
        return [
            f"control loop: {clock_text(s)}, {s['sent']} targets sent, "
            f"missed deadlines {s['missed_deadlines']}",
            f"  jitter ms median {j['median']:.3f} p99 {j['p99']:.3f} max {j['max']:.3f}; "
            f"latency ms median {lat['median']:.3f} p99 {lat['p99']:.3f} max {lat['max']:.3f}",
        ]

    # ---- listeners (control thread: must be cheap) -----------------------------------

    def _event(self, text: str, severity: int = 6) -> None:
        t = self._last_sample.t_s if self._last_sample is not None else math.nan
        self._events.append(ConsoleEvent(text, severity, t))
        log.debug("%s", text)

    def _on_link_event(self, ev: Any) -> None:
        if isinstance(ev, StatusText):
            self._last_statustext = ev
            self._event(f"[vehicle] {ev.text}", ev.severity)
        elif isinstance(ev, CommandResult) and not ev.accepted:
            why = f": {ev.text}" if ev.text else ""
            self._event(f"[vehicle] command {ev.command} refused (result {ev.result}){why}", 4)

    def _on_sample(self, s: Any) -> None:
        self._last_sample = s
        if math.isfinite(s.period_s):
            self._periods_s.append(s.period_s)
        if math.isfinite(s.latency_s):
            self._latencies_s.append(s.latency_s)
        if math.isfinite(s.t_s):
            self._vehicle_t.append(s.t_s)
        if s.diag is not None and s.state is not None:
            truth = s.truth.accel_ned_m_s2 if s.truth is not None else None
            d = s.diag
            self.history.push(s.t_s, d.d_hat_m_s2, truth, d.u_r_m_s2, d.u_m_s2, s.state.position_ned_m)

    # ---- the view (UI thread) ---------------------------------------------------------

    def drain_events(self) -> list[ConsoleEvent]:
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    def _loop_view(self) -> LoopView:
        if self.loop is None:
            return LoopView()
        ts = list(self._vehicle_t)
        rate = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 2 and ts[-1] > ts[0] else math.nan
        periods = sorted(abs(p - 1.0 / self.rate_hz) for p in list(self._periods_s))
        lats = sorted(list(self._latencies_s))

        def p99(v: list[float]) -> float:
            return v[min(len(v) - 1, int(0.99 * len(v)))] * 1e3 if v else math.nan

        monotonic = self.loop.clock == "monotonic"
        wd = {0: "ok", 1: "hold", 2: "stop"}.get(int(self.loop.watchdog), "?")
        return LoopView(bool(self.loop.running), rate, self.rate_hz,
                        p99(periods) if monotonic else math.nan, p99(lats), wd)

    def _link_quality(self, link: Any) -> tuple[float, float]:
        """The link's round trip and spread (s), read once a second (the meter's figures
        take milliseconds to compute)."""
        now = time.monotonic()
        if now - self._quality_mono >= 1.0:
            self._quality_mono = now
            try:
                self._quality = round_trip_spread(link.link_quality())
            except Exception:  # a link without a meter, or one that failed: not measured
                self._quality = (math.nan, math.nan)
        return self._quality

    def view(self) -> ConsoleView:
        link = self.link
        if link is None:
            return ConsoleView(link=LinkView(self.url), activity=self._activity)
        ls = link.link_status
        snap = link.snapshot
        s = self._last_sample
        ctrl = self.controller
        dob = DobView()
        if ctrl is not None:
            has = bool(getattr(ctrl, "has_dob", False))
            choice = getattr(self.vehicle, "model_choice", None)
            dob = DobView(has, bool(ctrl.dob_enabled) if has else False,
                          float(ctrl.q_tau_s) if has else math.nan,
                          float(ctrl.tau_min_s) if has else math.nan, ctrl.name,
                          choice.short if choice is not None else "",
                          float(ctrl.model_delay_s) if has else math.nan)
        state = snap.state
        rtt, jit = self._link_quality(link)
        plan = getattr(self.vehicle, "stream_plan", None)
        return ConsoleView(
            link=LinkView(self.url, ls.connected, ls.heartbeat_age_s, ls.messages_per_s, ls.packets_lost,
                          rtt, jit, float(plan.state_hz) if plan is not None else math.nan),
            status=snap.status,
            t_s=state.t_s if state else math.nan,
            position_ned_m=state.position_ned_m if state else None,
            setpoint_ned_m=s.setpoint.position_ned_m if s is not None and (s.engaged or s.diag) else None,
            diag=s.diag if s is not None else None,
            truth_accel_ned_m_s2=snap.truth.accel_ned_m_s2 if snap.truth else None,
            dob=dob,
            loop=self._loop_view(),
            limits=self.limits,
            history=self.history.view(),
            activity=self._activity,
            mission=self._mission,
            log_path=str(self._tlog.path) if self._tlog is not None else None,
            wind=self._wind_text(),
        )

    def _wind_text(self) -> str:
        """The wind line (ours, the autopilot's, the truth), "" before the first estimate."""
        watch = getattr(self.vehicle, "wind", None)
        return watch.console_text() if watch is not None and watch.rows else ""

    # ---- actions: run in the control thread --------------------------------------------

    async def _call(self, fn: Callable[[], Coroutine[Any, Any, T]]) -> T:
        if self._aloop is None or self.loop is None:
            raise ActionRefused("not connected to a vehicle yet")
        if self._closing:
            raise ActionRefused("the console is closing")
        fut = asyncio.run_coroutine_threadsafe(fn(), self._aloop)
        return await asyncio.wrap_future(fut)

    def call_blocking(self, fn: Callable[[], Coroutine[Any, Any, T]], timeout_s: float = 30.0) -> T:
        """Run an action coroutine in the control thread from synchronous code."""
        if self._aloop is None:
            raise ActionRefused("not connected to a vehicle yet")
        return asyncio.run_coroutine_threadsafe(fn(), self._aloop).result(timeout=timeout_s)

    def _refusal(self, exc: Exception) -> ActionRefused:
        """An ActionRefused with the vehicle's reason (ACK text, or a fresh STATUSTEXT)."""
        text = str(exc)
        st = self._last_statustext
        if st is not None and time.monotonic() - st.t_mono_s < 2.0 and st.text not in text:
            text += f" ({st.text})"
        return ActionRefused(text)

    async def _vehicle_cmd(self, aw: Awaitable[Any], timeout_s: float = 5.0) -> None:
        from hexdob_gcs.link.base import CommandDenied, LinkError

        try:
            await asyncio.wait_for(aw, timeout_s)
        except CommandDenied as exc:
            raise self._refusal(exc) from None
        except TimeoutError:
            raise self._refusal(TimeoutError(f"no answer from the vehicle within {timeout_s:g} s")) from None
        except LinkError as exc:
            raise self._refusal(exc) from None

    def _state_or_refuse(self) -> Any:
        state = self.link.snapshot.state
        if state is None:
            raise ActionRefused("no position telemetry from the vehicle yet")
        return state

    def _in_air(self) -> bool:
        st = self.link.snapshot.status
        return st.armed and st.landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING)

    def _start_flight_task(self, coro: Coroutine[Any, Any, None], activity: str) -> None:
        if self._flight_task is not None and not self._flight_task.done():
            self._flight_task.cancel()
        self._activity = activity
        self._flight_task = asyncio.get_running_loop().create_task(self._guard(coro))

    async def _guard(self, coro: Coroutine[Any, Any, None]) -> None:
        try:
            await coro
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # a failed step is logged, the loop keeps holding
            self._event(f"{self._activity} failed: {type(exc).__name__}: {exc}", 3)
            self._activity = "holding" if self._in_air() else "idle"
            self._mission = ""

    async def _wait(self, pred: Callable[[Any], bool], timeout_s: float) -> Any:
        return await self.loop.wait_for(pred, timeout_s)

    # The actions as coroutines on the control thread: act_<name> is what the console's
    # process backend (tui/proc.py) and the headless demo run; arm(), takeoff()... below
    # are the thread-safe forms the screen calls.
    async def act_arm(self) -> None:
        if self.link.snapshot.status.armed:
            raise ActionRefused("already armed")
        await self._vehicle_cmd(self.link.arm())

    async def act_disarm(self, force: bool) -> None:
        if not self.link.snapshot.status.armed:
            raise ActionRefused("already disarmed")
        if self._flight_task is not None:
            self._flight_task.cancel()
        await self._vehicle_cmd(self.vehicle.disarm(force=force))
        self._activity = "idle"

    async def act_takeoff(self, alt_m: float) -> None:
        """The app's own take-off (:meth:`hexdob_gcs.api.Vehicle.takeoff`), as ``fly`` flies it."""
        if not 0.2 <= alt_m <= 100.0:
            raise ActionRefused(f"take-off height {alt_m} m: use 0.2–100 m")
        if self._in_air():
            raise ActionRefused("already in the air (use h to hold, l to land)")
        if self.vehicle.taken_over or self.loop.watchdog != 0:
            self.vehicle.resume()
        self._state_or_refuse()
        # stream established, OFFBOARD, arm: refusals come back to the operator with the reason
        await self._vehicle_cmd(self.vehicle.start_offboard(), timeout_s=15.0)

        from hexdob_gcs.flight import ownmodel

        async def climb() -> None:
            await self.vehicle.takeoff(alt_m, climb_speed_m_s=TAKEOFF_CLIMB_M_S, settle_s=0.0)
            self._event(f"take-off: reached {alt_m:g} m, holding")
            self._activity = "holding"
            if self.identify_after_takeoff or ownmodel.pending(self.vehicle):
                await self._identify()

        self._start_flight_task(climb(), "taking off")

    async def act_hold(self) -> None:
        if not self.loop.engaged or not self.link.snapshot.status.armed:
            raise ActionRefused("not flying (take off first)")
        self._state_or_refuse()
        if self._flight_task is not None:
            self._flight_task.cancel()
        self._mission = ""
        self._activity = "holding"
        await self._vehicle_cmd(self.vehicle.hold_here())

    async def act_land(self) -> None:
        if not self.loop.engaged or not self._in_air():
            raise ActionRefused("not in the air")
        self._mission = ""

        async def land() -> None:
            await self.vehicle.land(descent_speed_m_s=LAND_DESCENT_M_S)
            self._event("landed and disarmed")
            self._activity = "landed"

        self._start_flight_task(land(), "landing")

    async def act_identify(self) -> None:
        """Start :meth:`_identify` as the flight task (the key and ``--identify``)."""
        if not self.loop.engaged or not self._in_air():
            raise ActionRefused("not in the air (take off first)")
        if not getattr(self.controller, "has_dob", False):
            raise ActionRefused(f"controller {self.controller_name!r} has no DOB to identify for")
        if self._flight_task is not None and not self._flight_task.done():
            raise ActionRefused(f"busy ({self._activity}): hold first (h), then identify")
        self._state_or_refuse()
        self._start_flight_task(self._identify(), "identifying")

    async def _identify(self) -> None:
        """Excite, fit in a worker, switch the DOB if the fit passes (:mod:`hexdob_gcs.flight.autoid`)."""
        from hexdob_gcs.flight import autoid, ownmodel

        self._activity = "identifying"
        n0 = len(self.vehicle.steps)
        r = await autoid.identify_in_flight(self.vehicle, apply=True, on_event=self._event)
        kept = await ownmodel.check_fit(self.vehicle, n0)  # a first fit: against the cascade alone
        if kept is not None and self.vehicle.model_choice is not None:
            self._event(f"DOB model: {self.vehicle.model_choice.text}", 6 if kept else 4)
        self._activity = "holding" if self._in_air() else "idle"
        self._event(f"identify: {r.status}", 6 if r.passed else 4)

    async def act_set_dob(self, enabled: bool) -> None:
        if not getattr(self.controller, "has_dob", False):
            raise ActionRefused(f"controller {self.controller_name!r} has no DOB")
        if enabled and self.vehicle.dob_inhibited:
            raise ActionRefused(f"the DOB is held off: {self.vehicle.dob_inhibited}; identify the vehicle (i)")
        self.vehicle.set_dob(enabled)
        # applied at the next period; wait for it so the screen shows the truth
        await self._wait(lambda s: s.diag is None or s.diag.dob_enabled == enabled, 2.0)

    async def act_step_tau(self, up: bool) -> float:
        from hexdob_gcs.control.stability import TauBelowBound

        ctrl = self.controller
        if not getattr(ctrl, "has_dob", False):
            raise ActionRefused(f"controller {self.controller_name!r} has no DOB")
        new = next_tau_s(float(ctrl.q_tau_s), up)
        if abs(new - float(ctrl.q_tau_s)) < 1e-9:
            raise ActionRefused(f"τ already at the end of the range ({new:.3f} s)")
        try:
            ctrl.set_q_tau(new)
        except TauBelowBound as exc:
            raise ActionRefused(
                f"τ {new:.3f} s refused: below the stability bound {exc.bound_s:.3f} s "
                f"(delay {exc.delay_s:g} s)") from None
        except Exception as exc:
            raise ActionRefused(f"τ {new:.3f} s refused: {exc}") from None
        return float(ctrl.q_tau_s)

    async def act_start_log(self, path: str | None) -> str:
        from hexdob_gcs.tlog import TlogWriter

        if self._tlog is not None:
            raise ActionRefused(f"already logging to {self._tlog.path}")
        if path is None:
            n = 1
            while (self.log_dir / f"console-{n:03d}.tlog").exists():
                n += 1
            path = str(self.log_dir / f"console-{n:03d}.tlog")
        try:
            self._tlog = TlogWriter(path)
        except OSError as exc:
            raise ActionRefused(f"cannot write {path}: {exc.strerror}") from None
        self.loop.tlog = self._tlog
        return str(self._tlog.path)

    def _close_tlog(self) -> None:
        w, self._tlog = self._tlog, None
        if w is not None:
            if self.loop is not None:
                self.loop.tlog = None
            w.close()

    async def act_stop_log(self) -> None:
        if self._tlog is None:
            raise ActionRefused("not logging")
        self._close_tlog()

    async def act_mission(self, path: str) -> None:
        from hexdob_gcs.flight.mission import load_mission
        from hexdob_gcs.schema import ConfigError

        try:
            mission = load_mission(path)
        except ConfigError as exc:
            raise ActionRefused(str(exc)) from None
        self._state_or_refuse()
        if self.link.snapshot.status.armed and not self._in_air():
            raise ActionRefused("armed on the ground: disarm or take off first")
        self._start_flight_task(self._run_mission(mission), "mission")
        self._mission = mission.defaults.name

    async def _run_mission(self, mission: Any) -> None:
        """Fly the mission with the same step runner as ``hexdob-gcs fly``."""
        from hexdob_gcs.api import run_mission

        name, n = mission.defaults.name, len(mission.steps)
        self._state_or_refuse()
        self._mission = f"{name} 1/{n}"
        self._event(f"mission {name}: {mission.step_name(0)}")

        def on_step(i: int, st: Any) -> None:
            self._event(f"mission {name}: {mission.step_name(i)} done, RMS {st.rms_err_m:.2f} m")
            if i + 1 < n:
                self._mission = f"{name} {i + 2}/{n}"
                self._event(f"mission {name}: {mission.step_name(i + 1)}")

        await run_mission(self.vehicle, mission, on_step=on_step)
        self._event(f"mission {mission.defaults.name}: done")
        self._mission = ""
        self._activity = "holding" if self._in_air() else "idle"

    async def wait_activity(self, activity: str, timeout_s: float) -> None:
        """(Control thread) wait until the console's activity reads ``activity``."""
        if self._activity == activity:
            return
        await self._wait(lambda s: self._activity == activity, timeout_s)

    async def hold_for(self, duration_s: float) -> None:
        """Wait ``duration_s`` of vehicle time (the SITL may run faster than real time)."""
        if duration_s <= 0:
            return
        t0 = self._last_sample.t_s if self._last_sample is not None else math.nan
        if not math.isfinite(t0):
            await asyncio.sleep(duration_s)
            return
        await self._wait(lambda s: math.isfinite(s.t_s) and s.t_s - t0 >= duration_s,
                         duration_s * 3.0 + 30.0)

    async def loop_stats(self) -> dict[str, Any]:
        """``ControlLoop.stats()`` taken in the control thread (its deques grow there)."""

        async def get() -> dict[str, Any]:
            return dict(self.loop.stats())

        return await self._call(get)

    # ---- the protocol ---------------------------------------------------------------

    async def arm(self) -> None:
        await self._call(self.act_arm)

    async def disarm(self, force: bool = False) -> None:
        await self._call(lambda: self.act_disarm(force))

    async def takeoff(self, alt_m: float) -> None:
        # the mission and the take-off watcher share the flight-task slot
        await self._call(lambda: self.act_takeoff(alt_m))

    async def hold(self) -> None:
        await self._call(self.act_hold)

    async def land(self) -> None:
        await self._call(self.act_land)

    async def set_dob(self, enabled: bool) -> None:
        await self._call(lambda: self.act_set_dob(enabled))

    async def step_tau(self, up: bool) -> float:
        return await self._call(lambda: self.act_step_tau(up))

    async def start_mission(self, path: str) -> None:
        await self._call(lambda: self.act_mission(path))

    async def start_log(self, path: str | None = None) -> str:
        return await self._call(lambda: self.act_start_log(path))

    async def stop_log(self) -> None:
        await self._call(self.act_stop_log)

    async def identify(self) -> None:
        await self._call(self.act_identify)
