"""A flight session: open the link, build the controller and the control loop, yield the
:class:`~hexdob_gcs.flight.vehicle.Vehicle`, and on leaving hand a still-flying vehicle
back, stop the loop and close the link and the log (:func:`connect`).

::

    async with connect("udpin:127.0.0.1:14540") as vehicle:
        await vehicle.takeoff(2.0)
        await vehicle.land()
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hexdob_gcs import link as link_pkg
from hexdob_gcs.config import (
    ControllerConfig,
    VehicleConfig,
    load_controller_config,
    load_vehicle_config,
)
from hexdob_gcs.flight import failsafe as fs
from hexdob_gcs.flight import guard as model_guard
from hexdob_gcs.flight import ownmodel
from hexdob_gcs.flight.forwarding import ForwardTelemetry, forwarding
from hexdob_gcs.flight.limits import VehicleLimits, read_vehicle_limits, watchdog_stop_for
from hexdob_gcs.flight.linkmodel import LinkModelKeeper
from hexdob_gcs.flight.loop import ControlLoop, LoopSample
from hexdob_gcs.flight.vehicle import Vehicle
from hexdob_gcs.identify.store import ModelStore
from hexdob_gcs.link.base import VehicleLink
from hexdob_gcs.link.forward_io import Forwarder
from hexdob_gcs.link.streamplan import (
    OPTIONAL_STREAMS,
    RADIO_OVERHEAD_BYTES,
    LinkCapacity,
    StreamPlan,
    plan_streams,
)
from hexdob_gcs.link.streams import request_plan
from hexdob_gcs.link.urls import Transport, parse_url
from hexdob_gcs.named_controllers import make_controller
from hexdob_gcs.schema import ConfigError
from hexdob_gcs.tlog import TlogWriter
from hexdob_gcs.types import Autopilot

log = logging.getLogger(__name__)


@contextlib.asynccontextmanager
async def connect(
    url: str, backend: str = "pymavlink", controller: str = "dob", *, autopilot: str | None = None,
    rate_hz: float | None = None, clock: str = "auto", vehicle_config: str | Path | None = None,
    controller_config: str | Path | Sequence[str | Path] | None = None, override_tau: bool = False,
    tlog: str | Path | None = None, on_exit: str = "hold", connect_timeout_s: float = 10.0,
    system_id: int | None = None, vehicle_params: bool = True, watchdog_stop_s: float | None = None,
    link_options: dict[str, Any] | None = None, link: VehicleLink | None = None,
    controller_wrapper: Callable[[Any], Any] | None = None, failsafe: str = "check",
    source_system: int | None = None, model: str = "config", model_store: ModelStore | None = None,
    guard: bool = True, link_rate_bps: float | None = None, forward: Sequence[str] = (),
) -> AsyncIterator[Vehicle]:
    """Connect to a vehicle and yield a :class:`Vehicle` flown by the app.

    Parameters
    ----------
    url
        Connection URL (pymavlink or MAVSDK form, see :func:`hexdob_gcs.link.open_link`).
    backend
        ``"pymavlink"`` or ``"mavsdk"``.
    controller
        ``dob``, ``dob-thesis``, ``pid``, ``pid-noi`` or ``oracle``.
    rate_hz, clock
        Control rate (default: the config's ``loop_rate_hz``); the loop's clock (``choose_clock``).
    tlog, on_exit
        A ``.tlog`` of both directions plus d̂, u_r, u; what a flying vehicle is left in (``hold`` ...).
    controller_config
        A controller config file, or several (later keys win: the user's, then a model snippet).
    system_id
        The vehicle's MAVLink system id; ``None`` flies the only autopilot on the link.
    vehicle_params
        Read and fly the vehicle's own hover thrust and tilt limit (unless the config fixes them).
    watchdog_stop_s
        Telemetry age (s) at which the loop stops its stream; default: the vehicle's own
        offboard-loss timeout (:func:`watchdog_stop_for`).
    link, forward
        An already created (not opened) link to use instead of ``open_link(url, ...)``; forward
        endpoint URLs (:mod:`hexdob_gcs.flight.forwarding`), opened before the vehicle is awaited.
    failsafe
        The pre-flight failsafe check (:mod:`hexdob_gcs.flight.failsafe`; report in
        :attr:`Vehicle.preflight`): ``"check"`` refuses an unsafe one (:class:`UnsafeFailsafe`),
        ``"configure"`` sets, reads back and checks its parameters, ``"accept"`` flies anyway.
    source_system
        The app's own MAVLink system id; ``None``: the vehicle's GCS id on ArduPilot
        (``MAV_GCS_SYSID``, so its GCS failsafe sees the app), else 245.
    model, model_store, guard
        The DOB's model (:mod:`hexdob_gcs.flight.ownmodel`: ``"auto"``, ``"no-identify"``,
        ``"config"``) and its store (default: the user's), the choice in :attr:`Vehicle.model_choice`;
        watch for a model that does not fit the vehicle (:mod:`hexdob_gcs.flight.guard`).
    link_rate_bps
        A radio's air rate (bits/s, half duplex) when the URL is no serial device (whose
        baud says it): streams and loop rate fit it (:mod:`hexdob_gcs.link.streamplan`);
        too slow is refused before anything is sent (``LinkTooSlow``).
    controller_wrapper
        Called with the controller built for the vehicle; the loop flies what it returns
        (the bench wraps it with its recorder; the wrapper must delegate what it does not
        define, e.g. ``__getattr__`` to the controller).
    """
    plan = _Plan.of(controller, vehicle_config, controller_config, override_tau, rate_hz, failsafe, model)
    plan, streams = plan.fitting(url, link_rate_bps)  # LinkTooSlow before any I/O
    out = _TlogOut(tlog)
    ids = {"source_system": source_system} if source_system is not None else {}
    the_link = link if link is not None else link_pkg.open_link(url, backend, autopilot=autopilot,
                                                        target_system=system_id, **ids, **(link_options or {}))
    the_link.set_stream_plan(streams)
    with out:  # closed after the link
        async with the_link, forwarding(the_link, [*forward]) as fwd:
            out.attach_link(the_link)
            await the_link.wait_vehicle(timeout_s=connect_timeout_s)
            await _fit_streams(the_link, streams)
            preflight = await fs.preflight(the_link, failsafe, adopt_gcs_id=source_system is None)
            plan, choice = await plan.for_vehicle(the_link, model, controller_config, override_tau, model_store, url,
                                                  backend)
            own, ctl = await _controller_for(the_link, plan, vehicle_params, controller_wrapper)
            stop_s = watchdog_stop_s if watchdog_stop_s is not None else watchdog_stop_for(own, 0.3)
            loop = ControlLoop(the_link, ctl, rate_hz=plan.rate_hz, clock=clock, tlog=out.writer, watchdog_stop_s=stop_s,
                               tilt_max_deg=ctl.tilt_max_deg, thrust_max=plan.ctl_cfg.thrust_max_norm)
            out.attach_loop(loop, the_link)
            vehicle = _vehicle(the_link, loop, on_exit, preflight, choice, model_store, guard, fwd, streams)
            async with _loop_running(vehicle):
                yield vehicle


def stream_plan_for(url: str, link_rate_bps: float | None, rate_hz: float) -> StreamPlan | None:
    """The streams that fit the link of ``url`` (a serial device: its baud; else
    ``link_rate_bps`` as a half-duplex radio's air rate) at up to ``rate_hz``; None when the
    link is not limited. Raises :class:`LinkTooSlow` with the numbers."""
    cap: LinkCapacity | None = None
    if link_rate_bps is not None:
        if not (math.isfinite(link_rate_bps) and link_rate_bps > 0):
            raise ValueError(f"link_rate_bps = {link_rate_bps!r}: must be a positive rate in bits/s")
        bps = float(link_rate_bps) / 8.0
        cap = LinkCapacity(bps, bps, bps, RADIO_OVERHEAD_BYTES, f"{link_rate_bps:g} bit/s stated, half duplex")
    else:
        try:
            parsed = parse_url(url)
        except Exception:  # the link refuses a bad URL itself, with its own message
            return None
        if parsed.transport is Transport.SERIAL:
            cap = LinkCapacity.serial(parsed.baud, overhead_bytes=RADIO_OVERHEAD_BYTES)
    if cap is None:
        return None
    return plan_streams(cap, rate_hz, optional=OPTIONAL_STREAMS)


async def _fit_streams(link: VehicleLink, plan: StreamPlan | None) -> None:
    """Ask a vehicle that streams without asking (PX4, the bundled SITL) for the plan's
    streams; ArduPilot's stream keeper took the plan when the link opened."""
    if plan is None or link.snapshot.status.autopilot is Autopilot.ARDUPILOT:
        return
    refused = await request_plan(link, plan)
    if refused:
        log.warning("the vehicle refused stream rates of the link's plan: %s", "; ".join(refused))


def _vehicle(link: VehicleLink, loop: ControlLoop, on_exit: str, preflight: fs.Preflight,
             choice: ownmodel.ModelChoice, store: ModelStore | None, guard: bool,
             forwarder: Forwarder | None = None, streams: StreamPlan | None = None) -> Vehicle:
    """The :class:`Vehicle` flown by ``loop``, with its pre-flight report, the model it
    flies (:func:`ownmodel.attach`), with ``guard`` the model guard watching it, the
    app's d̂, u_r, u published to the ``forwarder``'s endpoints, the link's stream plan,
    and the keeper of the DOB's model on the link."""
    vehicle = Vehicle(link, loop, on_exit=on_exit)
    vehicle.preflight = preflight
    vehicle.stream_plan = streams
    if streams is not None and streams.note:
        vehicle.report("link", streams.note, 5)
    if forwarder is not None:
        vehicle.forwarder = forwarder
        loop.add_sample_listener(ForwardTelemetry(forwarder, link))
    ownmodel.attach(vehicle, choice, store)
    if guard:
        model_guard.install(vehicle)  # its listener ends with the loop
    ctl = loop.controller
    if getattr(ctl, "has_dob", False) and not getattr(ctl, "is_oracle", False):
        vehicle.link_keeper = LinkModelKeeper(ctl, link, choice.made_for, report=vehicle.report,
                                               inhibit=lambda why: vehicle.inhibit_dob(why, 4),
                                               allow=vehicle.allow_dob)
    return vehicle


@dataclass(frozen=True)
class _Plan:
    """What :func:`connect` checked before any I/O: the configs, the control rate (Hz)."""

    controller: str
    veh_cfg: VehicleConfig
    ctl_cfg: ControllerConfig
    rate_hz: float

    @classmethod
    def of(cls, controller: str, vehicle_config: str | Path | None,
           controller_config: str | Path | Sequence[str | Path] | None, override_tau: bool,
           rate_hz: float | None, failsafe: str, model: str = "config") -> _Plan:
        veh_cfg = load_vehicle_config(vehicle_config)
        ctl_cfg = load_controller_config(controller_config, override_tau=override_tau)
        rate = float(rate_hz if rate_hz is not None else ctl_cfg.loop_rate_hz)
        make_controller(controller, veh_cfg, ctl_cfg, 1.0 / rate)  # refuse a bad config before any I/O
        if failsafe not in fs.POLICIES:
            raise ValueError(f"failsafe = {failsafe!r}: use one of {', '.join(fs.POLICIES)}")
        if model not in ownmodel.POLICIES:
            raise ValueError(f"model = {model!r}: use one of {', '.join(ownmodel.POLICIES)}")
        return cls(controller, veh_cfg, ctl_cfg, rate)

    def fitting(self, url: str, link_rate_bps: float | None) -> tuple[_Plan, StreamPlan | None]:
        """This plan at a rate the link carries, and the link's stream plan
        (:func:`stream_plan_for`; None: not limited). Raises :class:`LinkTooSlow`."""
        streams = stream_plan_for(url, link_rate_bps, self.rate_hz)
        if streams is None:
            return self, None
        return dataclasses.replace(self, rate_hz=min(self.rate_hz, streams.state_hz)), streams

    async def for_vehicle(self, link: VehicleLink, policy: str, given: str | Path | Sequence[str | Path] | None,
                          override_tau: bool, store: ModelStore | None, url: str, backend: str
                          ) -> tuple[_Plan, ownmodel.ModelChoice]:
        """The model to fly on the vehicle on ``link`` (:func:`ownmodel.choose`) and the plan
        with a stored or shipped model merged into the controller config; when the
        controller config refuses that model, the plan as it was and the choice to identify
        instead."""
        choice = await ownmodel.choose(link, policy, given=given, store=store, url=url, backend=backend,
                                       loop_rate_hz=self.rate_hz)
        paths = ownmodel.controller_paths(choice, given)
        if paths is None:
            return self, choice
        try:
            ctl_cfg = load_controller_config(paths, override_tau=override_tau)
            make_controller(self.controller, self.veh_cfg, ctl_cfg, 1.0 / self.rate_hz)
        except (ConfigError, ValueError) as exc:
            err = exc if isinstance(exc, ConfigError) else ConfigError("controller", str(exc))
            return self, ownmodel.fallback(choice, err, policy)
        return dataclasses.replace(self, ctl_cfg=ctl_cfg), choice


async def _controller_for(link: VehicleLink, plan: _Plan, vehicle_params: bool,
                          wrapper: Callable[[Any], Any] | None) -> tuple[VehicleLimits, Any]:
    """The vehicle's own limits (when read) and the controller built for them (wrapped)."""
    ctl_cfg = plan.ctl_cfg
    vehicle_gains = ctl_cfg.position_gains == "vehicle"
    own = (await read_vehicle_limits(link, gains=vehicle_gains) if vehicle_params
           else VehicleLimits())
    ctl = make_controller(plan.controller, plan.veh_cfg, ctl_cfg, 1.0 / plan.rate_hz,
                          hover_thrust_norm=own.hover_thrust_norm, tilt_max_deg=own.tilt_max_deg,
                          xy_gains=own.xy_gains if vehicle_gains else None)
    if own.hover_thrust_norm is not None or own.tilt_max_deg is not None:
        log.info("vehicle's own hover thrust %s, tilt limit %s deg; flying with hover %.3f, tilt <= %.1f deg",
                 own.hover_thrust_norm, own.tilt_max_deg, ctl.hover_thrust_norm, ctl.tilt_max_deg)
    if own.xy_gains is not None and vehicle_gains:
        log.info("the vehicle's own position gains (%s): %s", own.xy_gains_from,
                 ", ".join(f"{g:g}" for g in own.xy_gains))
    return own, (wrapper(ctl) if wrapper is not None else ctl)


@contextlib.asynccontextmanager
async def _loop_running(vehicle: Vehicle) -> AsyncIterator[Vehicle]:
    """Run the vehicle's control loop while the body runs; after it (normally, on an
    exception or Ctrl-C) hand a still-flying vehicle back, stop the loop and the stream."""
    loop, the_link = vehicle.loop, vehicle.link
    task = asyncio.create_task(loop.run(), name="control-loop")
    keeper = vehicle.link_keeper
    keeping = asyncio.create_task(keeper.run(), name="link-model") if keeper is not None else None
    try:
        yield vehicle
    finally:
        if keeping is not None:
            keeping.cancel()
        try:
            await asyncio.shield(vehicle.release())
        except BaseException as exc:  # Ctrl-C during release: still stop cleanly below
            log.warning("release interrupted: %r", exc)
        loop.stop()
        with contextlib.suppress(BaseException):
            await asyncio.wait_for(asyncio.shield(task), 2.0)
        if not task.done():
            task.cancel()
        with contextlib.suppress(BaseException):
            await the_link.stop_setpoints()
        vehicle.close()


class _TlogOut:
    """The session's ``.tlog`` (none for ``path = None``): every raw packet of the link, or,
    for a backend without them, the states and targets of the loop's samples."""

    def __init__(self, path: str | Path | None) -> None:
        self.writer = TlogWriter(path) if path is not None else None
        self._removers: list[Callable[[], None]] = []

    def attach_link(self, link: VehicleLink) -> None:
        if self.writer is not None:
            self._removers.append(_attach_tlog(link, self.writer, _LinkQualityLog(link, self.writer)))

    def attach_loop(self, loop: ControlLoop, link: VehicleLink) -> None:
        if self.writer is not None and not _has_packet_tap(link):
            self._removers.append(loop.add_sample_listener(
                _fallback_logger(self.writer, _LinkQualityLog(link, self.writer))))

    def __enter__(self) -> _TlogOut:
        return self

    def __exit__(self, *exc: object) -> None:
        for r in self._removers:
            r()
        if self.writer is not None:
            self.writer.close()


def _has_packet_tap(link: VehicleLink) -> bool:
    return type(link).add_packet_listener is not VehicleLink.add_packet_listener


class _LinkQualityLog:
    """The link meter's figures into the tlog once a second (wall clock), and a
    STATUSTEXT when its revision moved; driven by the traffic it is called from."""

    PERIOD_S = 1.0

    def __init__(self, link: VehicleLink, writer: Any) -> None:
        self.link = link
        self.writer = writer
        self.next_s = -math.inf
        self.revision = 0

    def __call__(self) -> None:
        now = time.monotonic()
        if now < self.next_s:
            return
        self.next_s = now + self.PERIOD_S
        try:
            q = self.link.link_quality()
            state = self.link.snapshot.state
            self.writer.write_link_quality(state.t_s if state is not None else 0.0, q,
                                           moved=q.revision != self.revision)
            self.revision = q.revision
        except Exception:  # the log of the link must never stop the link
            log.exception("link quality not logged")


def _attach_tlog(link: VehicleLink, writer: Any, link_log: Callable[[], None]) -> Callable[[], None]:
    """Log every raw packet of the link (both directions) into ``writer``, and the link
    meter's figures once a second."""

    def on_packet(direction: str, data: bytes) -> None:
        writer.write_packet(data)
        link_log()

    return link.add_packet_listener(on_packet)


def _fallback_logger(writer: Any, link_log: Callable[[], None]) -> Callable[[LoopSample], None]:
    """For backends without raw packets: re-encode the states used and the targets sent
    (and the link meter's figures once a second)."""
    last_truth_t = [math.nan]

    def on_sample(s: LoopSample) -> None:
        link_log()
        if s.state is not None and s.diag is not None:
            writer.write_state(s.state)
        if s.target is not None and s.state is not None:
            writer.write_target(s.state.t_s, s.target)
        if s.truth is not None and s.truth.t_s != last_truth_t[0]:
            last_truth_t[0] = s.truth.t_s
            writer.write_truth(s.truth.t_s, s.truth.accel_ned_m_s2)

    return on_sample


