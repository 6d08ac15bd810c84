"""One bench flight: the function every bench mode flies its vehicle with.

A bench flight is a vehicle with its control loop, a take-off, a recorded part and a
landing. :func:`fly_bench` flies those steps in that order, with the mode's loop-sample
listeners on from before the loop's first period to the end; it times the recorded part,
reads the loop's statistics when the recorded part ended and again after the landing,
keeps the flight procedures' steps, and leaves the vehicle however the flight ended (the
vehicle's own context: :func:`hexdob_gcs.api.connect` releases it, :class:`LoopVehicle`
stops its loop). What differs between the modes is what they give it:

======================  ======================================  ===========================
mode                    vehicle                                 take-off / record / land
======================  ======================================  ===========================
``bench`` (table)       ``connect`` (lockstep SITL)             procedures, engage at a
                                                                fixed vehicle time; the
                                                                scenario's hold or path;
                                                                land (optional)
``--compute`` cases     ``connect`` (real-time SITL, peers)     :func:`takeoff_step`; hold;
                                                                :func:`land_step`
``--compute`` soak      ``connect`` (lockstep SITL)             :func:`takeoff_step`; hold;
                                                                :func:`land_step`
``--peer``              ``connect`` (ArduPilot)                 :func:`takeoff_step`; hold
                                                                in the wind; land in calm
``--link-faults``       :class:`LoopVehicle` through the        :meth:`LoopVehicle.engage`;
                        fault proxy                             until the plan is flown;
                                                                no landing
``--link-faults`` soak  :class:`LoopVehicle` through the        :meth:`LoopVehicle.engage`;
                        proxy process                           until ``sim_s``; none
======================  ======================================  ===========================
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

from hexdob_gcs.flight.linkmodel import LinkModelKeeper
from hexdob_gcs.flight.loop import ControlLoop, LoopSample, Watchdog
from hexdob_gcs.link.base import CommandDenied
from hexdob_gcs.types import FlightMode, Setpoint

log = logging.getLogger(__name__)

__all__ = [
    "BenchFlight",
    "BenchVehicle",
    "LoopVehicle",
    "arm",
    "engage_at",
    "fly_bench",
    "land_step",
    "takeoff_step",
]


class BenchVehicle(Protocol):
    """What a bench flight flies: a link and the control loop on it (a
    :class:`hexdob_gcs.api.Vehicle`, or a :class:`LoopVehicle`)."""

    @property
    def link(self) -> Any: ...

    @property
    def loop(self) -> ControlLoop: ...


V = TypeVar("V", bound=BenchVehicle)
R = TypeVar("R")


@dataclass
class BenchFlight(Generic[R]):
    """What :func:`fly_bench` returns.

    Attributes
    ----------
    recorded
        What the mode's ``record`` step returned.
    stats
        ``loop.stats()`` when the recorded part ended.
    stats_end
        ``loop.stats()`` at the end of the flight (after the landing; ``stats`` without one).
    landed, land_error
        The ``land`` step's outcome (``None``, ``""`` without a landing).
    steps
        The flight procedures' steps (:meth:`hexdob_gcs.api.StepStats.as_dict`), if any.
    record_wall_s
        Wall time of the recorded part (s).
    wall_s
        Wall time of the whole flight, the vehicle's set-up and release included (s).
    """

    recorded: R
    stats: dict[str, Any]
    stats_end: dict[str, Any]
    landed: bool | None = None
    land_error: str = ""
    steps: list[dict[str, Any]] = field(default_factory=list)
    record_wall_s: float = math.nan
    wall_s: float = math.nan


async def fly_bench(
    vehicle: AbstractAsyncContextManager[V],
    *,
    takeoff: Callable[[V], Awaitable[None]],
    record: Callable[[V], Awaitable[R]],
    land: Callable[[V], Awaitable[tuple[bool | None, str]]] | None = None,
    listeners: Sequence[Callable[[LoopSample], None]] = (),
    budget_s: float | None = None,
    on_timeout: Callable[[V], BaseException] | None = None,
) -> BenchFlight[R]:
    """Fly one bench flight (see the module docstring).

    Parameters
    ----------
    vehicle
        Entered for the flight: yields the vehicle with its loop running (or about to run:
        the listeners are added before the event loop runs any of its periods).
    takeoff, record, land
        The flight's steps, each given the vehicle; ``land`` returns ``(landed, error)``
        (:func:`land_step`); without it the flight ends after the recorded part.
    listeners
        Loop-sample listeners, on for the whole flight.
    budget_s
        Wall-time limit of take-off, record and landing together (s); beyond it the
        flight ends with ``on_timeout(vehicle)`` raised (default: the ``TimeoutError``).
    """
    t0 = time.monotonic()
    async with vehicle as v:
        removers = [v.loop.add_sample_listener(cb) for cb in listeners]
        try:
            flown = _fly_steps(v, takeoff, record, land)
            try:
                recorded, stats, landed, land_error, record_wall = (
                    await asyncio.wait_for(flown, budget_s) if budget_s is not None else await flown)
            except TimeoutError:
                if on_timeout is None:
                    raise
                raise on_timeout(v) from None
            stats_end = v.loop.stats() if land is not None else stats
            steps = [s.as_dict() for s in getattr(v, "steps", ())]
        finally:
            for remove in removers:
                remove()
    return BenchFlight(recorded, stats, stats_end, landed, land_error, steps, record_wall,
                       time.monotonic() - t0)


async def _fly_steps(v: V, takeoff: Callable[[V], Awaitable[None]], record: Callable[[V], Awaitable[R]],
                     land: Callable[[V], Awaitable[tuple[bool | None, str]]] | None
                     ) -> tuple[R, dict[str, Any], bool | None, str, float]:
    await takeoff(v)
    w0 = time.monotonic()
    recorded = await record(v)
    record_wall = time.monotonic() - w0
    stats = v.loop.stats()
    landed, land_error = await land(v) if land is not None else (None, "")
    return recorded, stats, landed, land_error, record_wall


def takeoff_step(alt_m: float, *, climb_speed_m_s: float, settle_s: float,
                 stream_s: float | None = None) -> Callable[[Any], Awaitable[None]]:
    """The procedures' take-off (:meth:`hexdob_gcs.api.Vehicle.takeoff`) to ``alt_m`` (m)
    above the take-off point, climbing at ``climb_speed_m_s`` (m/s), then ``settle_s`` (s)
    of hold; with ``stream_s``, :meth:`~hexdob_gcs.api.Vehicle.start_offboard` streams that
    long (s) first."""

    async def step(vehicle: Any) -> None:
        if stream_s is not None:
            await vehicle.start_offboard(stream_s=stream_s)
        await vehicle.takeoff(alt_m, climb_speed_m_s=climb_speed_m_s, settle_s=settle_s)

    return step


def land_step(descent_speed_m_s: float | None = None, *,
              catch: type[BaseException] | tuple[type[BaseException], ...] = Exception,
              named: bool = True) -> Callable[[Any], Awaitable[tuple[bool | None, str]]]:
    """The procedures' landing (:meth:`hexdob_gcs.api.Vehicle.land`, at ``descent_speed_m_s``
    m/s or its default): ``(True, "")``, or ``(False, why)`` for an exception of ``catch``
    (``"Type: message"``, or the message alone when not ``named``); ``catch=()`` lets every
    failure through."""

    async def step(vehicle: Any) -> tuple[bool | None, str]:
        try:
            if descent_speed_m_s is None:
                await vehicle.land()
            else:
                await vehicle.land(descent_speed_m_s=descent_speed_m_s)
        except catch as exc:  # the figures are the flight's; the landing is reported
            return False, f"{type(exc).__name__}: {exc}" if named else str(exc)
        return True, ""

    return step


def _log_report(kind: str, text: str, severity: int) -> None:
    log.log(logging.WARNING if severity <= 4 else logging.INFO, "%s: %s", kind, text)


class LoopVehicle:
    """A control loop on an opened link, without the flight procedures: the bench's
    flights that set their link up themselves (the link-fault flights) fly this.

    Entered, it runs the loop (``loop.run()`` as a task); left, it stops the loop and
    waits up to 5 s for it. :meth:`engage` arms, switches to OFFBOARD and lets the
    controller take over; :meth:`until` waits for the flight's end.
    """

    def __init__(self, link: Any, controller: Any, *, rate_hz: float, clock: str,
                 watchdog_stop_s: float, setpoint: Setpoint) -> None:
        self.link = link
        self.controller = controller
        self.loop = ControlLoop(link, controller, rate_hz=rate_hz, clock=clock, watchdog_stop_s=watchdog_stop_s)
        self.loop.setpoint = setpoint
        self.task: asyncio.Task[None] | None = None
        #: the DOB's model kept on the link measured now, as a flight of the app's keeps it
        self.link_keeper: LinkModelKeeper | None = None
        if getattr(controller, "has_dob", False) and not getattr(controller, "is_oracle", False):
            self.link_keeper = LinkModelKeeper(controller, link, report=_log_report)
        self._keeping: asyncio.Task[None] | None = None

    async def __aenter__(self) -> LoopVehicle:
        self.task = asyncio.create_task(self.loop.run())
        if self.link_keeper is not None:
            self._keeping = asyncio.create_task(self.link_keeper.run(), name="link-model")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._keeping is not None:
            self._keeping.cancel()
        self.loop.stop()
        if self.task is None:
            return
        try:
            await asyncio.wait_for(self.task, 5.0)
        except (TimeoutError, asyncio.CancelledError, Exception):
            self.task.cancel()

    async def engage(self, at_s: float | None, *, arm_tries: int | None = None) -> None:
        """Arm (asking again up to ``arm_tries`` times when no answer came, if given), switch
        to OFFBOARD while the loop streams idle targets, and engage the controller
        ``at_s`` of vehicle time after the loop's first state (:func:`engage_at`)."""
        assert self.task is not None, "enter the LoopVehicle first"
        if arm_tries is not None:
            await arm(self.link, arm_tries)
        await engage_at(self.link, self.loop, self.task, at_s)

    async def until(self, done: asyncio.Event, budget_s: float, *, watchdog_stop: bool = False) -> set[str]:
        """Wait at most ``budget_s`` (s) for ``done``, the loop's end or (``watchdog_stop``)
        its watchdog stop; what happened of ``"done"``, ``"loop ended"`` (a loop that failed
        raises its exception here) and ``"stopped"`` (empty: the budget ran out)."""
        assert self.task is not None, "enter the LoopVehicle first"
        waiters: dict[str, asyncio.Future[Any]] = {"done": asyncio.ensure_future(done.wait()),
                                                   "loop ended": self.task}
        if watchdog_stop:
            waiters["stopped"] = asyncio.ensure_future(
                self.loop.wait_for(lambda s: s.watchdog is Watchdog.STOPPED, budget_s))
        finished, _ = await asyncio.wait(waiters.values(), timeout=budget_s, return_when=asyncio.FIRST_COMPLETED)
        for w in waiters.values():
            if w is not self.task and w not in finished:
                w.cancel()
        out = {what for what, w in waiters.items() if w in finished}
        if "loop ended" in out:
            self.task.result()
        stopped = waiters.get("stopped")
        if stopped is not None and stopped in finished and (stopped.cancelled() or stopped.exception() is not None):
            out.discard("stopped")  # the wait for a stop ran out: no stop
        return out


async def arm(link: Any, tries: int = 3) -> None:
    """Arm, asking again when no answer came (a starved machine can miss the 2 s of one try)."""
    for i in range(tries):
        try:
            await link.arm()
            return
        except CommandDenied as exc:
            if exc.result != -1 or i == tries - 1:  # refused, or never answered: give up
                raise


async def engage_at(link: Any, loop: Any, task: asyncio.Task[Any], at_s: float | None,
                    timeout_s: float = 15.0) -> None:
    """Arm, switch to OFFBOARD while the loop streams idle targets, then engage the loop.

    For loops driven without the flight procedures (:class:`LoopVehicle`; the bench's own
    flights use :meth:`hexdob_gcs.api.Vehicle.takeoff` with ``start_at_t_s``). With
    ``at_s`` (lockstep), the controller takes over at the first period whose vehicle
    time is ``at_s`` after the first one the loop saw (deterministic, see
    :data:`hexdob_gcs.bench.runs.ENGAGE_AT_S`); otherwise at once.
    """
    first: list[float] = []
    ready = asyncio.Event()
    armed_ok = [False]
    engaged = asyncio.Event()

    def on_sample(s: Any) -> None:
        if not math.isfinite(s.t_s):
            return
        if not first:
            first.append(s.t_s)
        if at_s is not None and armed_ok[0] and not engaged.is_set() and s.t_s - first[0] >= at_s - 1e-9:
            loop.engage()
            engaged.set()
        if at_s is not None and not armed_ok[0] and first and s.t_s - first[0] >= at_s:
            ready.set()  # too late: the handshake did not finish in time

    remove = loop.add_sample_listener(on_sample)
    try:
        await _start_offboard(link, task, timeout_s)
        if at_s is None:
            loop.engage()
            return
        if ready.is_set():
            raise RuntimeError(f"arming and OFFBOARD took longer than {at_s} s of simulated time")
        armed_ok[0] = True
        await asyncio.wait_for(engaged.wait(), timeout_s)
    finally:
        remove()


async def _start_offboard(link: Any, loop_task: asyncio.Task[Any], timeout_s: float) -> None:
    """Arm and switch to OFFBOARD while the loop streams setpoints (PX4 wants them first)."""
    await link.arm()
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        if loop_task.done():
            loop_task.result()
        try:
            await link.set_mode(FlightMode.OFFBOARD)
            return
        except Exception as exc:  # refused until setpoints stream: retry
            last = exc
            await asyncio.sleep(0.05)
    raise RuntimeError(f"OFFBOARD not accepted within {timeout_s} s: {last}")
