"""The SITL server: plant + onboard flight logic + MAVLink links, in one asyncio loop.

:class:`SitlServer` is usable in-process (tests, benchmarks, the demo)::

    async with SitlServer(api="udpout:127.0.0.1:14540", gcs=None, wind="steady-5",
                          seed=1, lockstep=True) as sitl:
        ...  # connect a client to sitl.client_url

and is what ``hexdob-sitl`` / ``python -m sitl`` run. Clocks and lockstep are described in
:mod:`sitl.clock`; the MAVLink contract in ``design/MAVLINK.md`` and ``ARDUPILOT.md``.

Autopilot → client messages and their default rates (Hz, simulated time; PX4 face; the
ArduPilot face starts them all at 0 and honours SET_MESSAGE_INTERVAL and
REQUEST_DATA_STREAM): LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION, HIGHRES_IMU,
DEBUG_VECT "WIND_TRUE" 50; GLOBAL_POSITION_INT 10; EXTENDED_SYS_STATE 5; SYS_STATUS 2;
HOME_POSITION 0.5 on the API link; the GCS link gets 20 Hz position/attitude/WIND_TRUE,
10 Hz IMU, 5 Hz global position (PX4's lighter set). Both: HEARTBEAT 1 Hz of wall time
plus one at once after an arm or mode change; STATUSTEXT on events; COMMAND_ACK to the
requester's ids.

``python -m sitl.server --bench`` measures simulated seconds per wall second: plant only
(headless), plant + flight logic, and plant + flight logic + full MAVLink telemetry at
50 Hz sent over loopback UDP.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import socket
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hexdob_gcs.frames import euler_from_unit_quat, yaw_from_unit_quat
from hexdob_gcs.link.base import LinkError
from hexdob_gcs.link.flavours import BUNDLED_SITL_PRODUCT_ID, BUNDLED_SITL_VENDOR_ID
from sitl.autopilot import (
    ACCEPTED,
    DENIED,
    UNSUPPORTED,
    Estimate,
    FlightStack,
)
from sitl.clock import SimClock
from sitl.core import AUTOPILOT_TICK_S, HOME_ALT_M, SimCore
from sitl.mavlink_face import MavMessage, UdpLink, client_url_for, open_udp_link, parse_link_url
from sitl.param_table import ParamTable
from sitl.plant import Plant
from sitl.plant_config import PlantConfig, airframe_uid, load_plant_config

LOG = logging.getLogger("sitl")


# name -> (message id, PX4 default rate Hz)
STREAMS: dict[str, tuple[int, float]] = {
    "LOCAL_POSITION_NED": (32, 50.0),
    "ATTITUDE": (30, 50.0),
    "ATTITUDE_QUATERNION": (31, 50.0),
    "HIGHRES_IMU": (105, 50.0),
    "DEBUG_VECT": (250, 50.0),
    "GLOBAL_POSITION_INT": (33, 10.0),
    "EXTENDED_SYS_STATE": (245, 5.0),
    "SYS_STATUS": (1, 2.0),
    "HOME_POSITION": (242, 0.5),
}
STREAM_BY_ID = {mid: name for name, (mid, _) in STREAMS.items()}
# the GCS link (QGC, MAVProxy, a console) gets PX4's lighter "normal" set by default
GCS_RATES_HZ: dict[str, float] = {
    "LOCAL_POSITION_NED": 20.0, "ATTITUDE": 20.0, "ATTITUDE_QUATERNION": 20.0, "HIGHRES_IMU": 10.0,
    "DEBUG_VECT": 20.0, "GLOBAL_POSITION_INT": 5.0, "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 2.0,
    "HOME_POSITION": 0.5,
}
LOCKSTEP_SET = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE", "HIGHRES_IMU", "DEBUG_VECT")
MAX_STREAM_HZ = 1.0 / AUTOPILOT_TICK_S
# REQUEST_DATA_STREAM ids (ArduPilot's SRx groups) -> messages
DATA_STREAMS: dict[int, tuple[str, ...]] = {
    1: ("HIGHRES_IMU",),  # RAW_SENSORS
    2: ("SYS_STATUS", "EXTENDED_SYS_STATE"),  # EXTENDED_STATUS
    6: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HOME_POSITION"),  # POSITION
    10: ("ATTITUDE", "ATTITUDE_QUATERNION"),  # EXTRA1
    11: ("DEBUG_VECT",),  # EXTRA2
}

# MAV_SYS_STATUS_SENSOR bits: gyro, accel, mag, abs pressure, GPS, angular rate, attitude,
# yaw, z/alt, xy position, motor outputs, GEOFENCE, AHRS, battery, PREARM_CHECK
SENSOR_BITS = (1 | 2 | 4 | 8 | 32 | 0x400 | 0x800 | 0x1000 | 0x2000 | 0x4000 | 0x8000 | 0x100000
               | 0x200000 | 0x2000000 | 0x10000000)
CAPABILITIES = 2 | 4 | 8 | 128 | 256 | 8192  # PARAM_FLOAT MISSION_INT COMMAND_INT SET_ATT SET_POS MAVLINK2
CAP_BYTEWISE, CAP_C_CAST = 2048, 4096
HOME_LAT_DEG, HOME_LON_DEG = 47.397742, 8.545594  # PX4 SITL's Zürich field (HOME_ALT_M: sitl.core)
EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True)
class SitlOptions:
    """Everything the CLI can set (see ``hexdob-sitl --help``)."""

    api: str = "udpout:127.0.0.1:14540"
    gcs: str | None = "udpout:127.0.0.1:14550"
    wind: str = "calm"
    seed: int = 0
    speed: float = 1.0
    lockstep: bool = False
    lockstep_period_s: float = 0.01
    idle_s: float = 0.5
    autopilot: str = "px4"
    config: str | None = None
    attitude_delay_s: float | None = None
    duration_s: float | None = None
    signing_key: bytes | None = None  # MAVLink 2 signing on every link (32 bytes)
    compiled_physics: bool = False  # the plant's physics segment compiled by numba (same numbers)


class _Link:
    """A UDP link plus its stream schedule (in simulated time)."""

    def __init__(self, udp: UdpLink, rates_hz: dict[str, float]) -> None:
        self.udp = udp
        self.interval_s: dict[str, float] = {n: (1.0 / r if r > 0 else 0.0) for n, r in rates_hz.items()}
        self.next_s: dict[str, float] = dict.fromkeys(rates_hz, 0.0)
        self.drives_lockstep = False

    @property
    def name(self) -> str:
        return self.udp.name


class SitlServer:
    """The SITL in-process (see the module docstring). Construct, then ``await start()``
    (or ``async with``); ``await run()`` serves until :meth:`stop` or ``duration_s``."""

    def __init__(self, options: SitlOptions | None = None, **overrides: Any) -> None:
        opts = options or SitlOptions()
        if overrides:
            opts = dataclasses.replace(opts, **overrides)
        if opts.autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"--autopilot must be px4 or ardupilot, got {opts.autopilot!r}")
        self.opts = opts
        self.face = opts.autopilot
        cfg = load_plant_config(opts.config)
        if opts.attitude_delay_s is not None:
            cfg = dataclasses.replace(cfg, attitude=dataclasses.replace(
                cfg.attitude, attitude_delay_s=float(opts.attitude_delay_s)))
        self._wind_name = opts.wind
        # the simulated vehicle itself (plant, flight stack, parameters): sitl.core
        self.core = SimCore(cfg, opts.wind, opts.seed, face=self.face, params={
            "SIM_LOCKSTEP": 1.0 if opts.lockstep else 0.0,
            "SIM_LOCKSTEP_T": opts.lockstep_period_s,
            "SIM_IDLE_T": opts.idle_s,
            "SIM_SPEED": opts.speed,
        }, compiled_physics=opts.compiled_physics)
        self.clock = SimClock(speed=opts.speed, lockstep=opts.lockstep,
                              lockstep_period_s=opts.lockstep_period_s, idle_s=opts.idle_s)
        self.params.on_change(self._param_changed)
        # AUTOPILOT_VERSION.uid: the airframe's own, so the app's model store tells airframes apart
        self._uid = airframe_uid(cfg)
        self._links: list[_Link] = []
        self.api: _Link | None = None
        self.gcs: _Link | None = None
        self._stop: asyncio.Event | None = None  # created in start() (needs a loop)
        self._tasks: list[asyncio.Task[None]] = []
        self.counters: Counter[str] = Counter()
        self.ignored_messages: Counter[str] = Counter()
        self._started = False
        self._closed = False
        self._ran_to_duration = False
        self._ls_state_t_s = -math.inf  # lockstep: time of the latest state burst sent

    # ------------------------------------------------------------------ the vehicle (sitl.core)
    @property
    def cfg(self) -> PlantConfig:
        return self.core.cfg

    @property
    def plant(self) -> Plant:
        return self.core.plant

    @property
    def stack(self) -> FlightStack:
        return self.core.stack

    @property
    def params(self) -> ParamTable:
        return self.core.params

    @property
    def resets(self) -> int:
        """Lockstep starts from the ground that re-initialised the physics."""
        return self.core.resets

    @property
    def _steps_per_tick(self) -> int:
        return self.core.steps_per_tick

    @property
    def _tick_s(self) -> float:
        return self.core.tick_s

    @property
    def t_s(self) -> float:
        """Simulated time since boot (s): the time base of all telemetry."""
        return self.core.t_s

    def _reinit_plant(self) -> None:
        """Lockstep start on the ground: physics from config + seed, time kept monotonic."""
        self.core.reinit()
        # re-phase every stream on the new start: sensor reads draw from the generator, so
        # when they happen must not depend on how long the SITL idled before
        for link in self._links:
            for name in link.next_s:
                link.next_s[name] = self.t_s

    def _param_changed(self, name: str, value: float) -> None:
        # the plant's parameters (delay, wind) are the core's; the clock's are ours
        if name == "SIM_LOCKSTEP":
            on = value >= 0.5
            if on != self.clock.lockstep:
                self.clock.lockstep = on
                if not on:  # free-run from now on
                    self.clock.free_running = True
                    self.clock.anchor(self.t_s, time.monotonic())
                LOG.info("lockstep %s at t=%.3f s", "on" if on else "off", self.t_s)
        elif name == "SIM_LOCKSTEP_T":
            self.clock.lockstep_period_s = value
        elif name == "SIM_IDLE_T":
            self.clock.idle_s = value
        elif name == "SIM_SPEED":
            self.clock.set_speed(value, self.t_s, time.monotonic())

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> dict[str, Any]:
        """Open the links (raises :class:`LinkError`, e.g. port in use) and start serving."""
        if self._started:
            return self.ready_info()
        api_url = parse_link_url(self.opts.api, "--api")
        gcs_url = None if self.opts.gcs in (None, "", "none") else parse_link_url(str(self.opts.gcs), "--gcs")
        rates = {n: (r if self.face == "px4" else 0.0) for n, (_, r) in STREAMS.items()}
        api = await open_udp_link("api", api_url, "--api", self._on_message, self.opts.signing_key)
        self.api = _Link(api, rates)
        self._links.append(self.api)
        if gcs_url is not None:
            try:
                gcs = await open_udp_link("gcs", gcs_url, "--gcs", self._on_message, self.opts.signing_key)
            except LinkError:
                api.close()
                raise
            self.gcs = _Link(gcs, {n: (r if self.face == "px4" else 0.0) for n, r in GCS_RATES_HZ.items()})
            self._links.append(self.gcs)
        self._stop = asyncio.Event()
        self.clock.anchor(self.t_s, time.monotonic())
        self._started = True
        self._tasks = [asyncio.create_task(self._sim_loop(), name="sitl-sim"),
                       asyncio.create_task(self._heartbeat_loop(), name="sitl-heartbeat")]
        LOG.info("SITL up: %s face, wind %s, seed %d, %s", self.face, self._wind_name, self.opts.seed,
                 "lockstep" if self.opts.lockstep else f"speed {self.opts.speed:g}x")
        return self.ready_info()

    def ready_info(self) -> dict[str, Any]:
        """The ready line's content: where clients go."""
        assert self.api is not None
        return {
            "ready": True,
            "api": self.api.udp.address_for_clients(),
            "api_url": self.api.udp.url.pymavlink(),
            "api_local": f"{self.api.udp.local[0]}:{self.api.udp.local[1]}" if self.api.udp.local else None,
            "gcs": self.gcs.udp.address_for_clients() if self.gcs else None,
            "autopilot": self.face,
            "lockstep": self.opts.lockstep,
            "speed": self.opts.speed,
            "seed": self.opts.seed,
            "wind": self._wind_name,
        }

    @property
    def client_url(self) -> str:
        """pymavlink URL of the API link for a client (``udpin:H:P`` when we send to H:P)."""
        assert self.api is not None
        return client_url_for(self.api.udp.url, self.api.udp.address_for_clients())

    @property
    def mavsdk_url(self) -> str:
        return self.client_url.replace(":", "://", 1)

    @property
    def gcs_url(self) -> str | None:
        if self.gcs is None:
            return None
        return client_url_for(self.gcs.udp.url, self.gcs.udp.address_for_clients())

    def stop(self) -> None:
        """Ask :meth:`run` to return (safe from any task)."""
        if self._stop is not None:
            self._stop.set()

    async def run(self) -> int:
        """Serve until :meth:`stop` or ``duration_s`` of simulated time; then close."""
        if not self._started:
            await self.start()
        assert self._stop is not None
        await self._stop.wait()
        await self.close()
        return 0

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._stop is not None:
            self._stop.set()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        for link in self._links:
            link.udp.close()
        self.log_counts()

    async def __aenter__(self) -> SitlServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def stats(self) -> dict[str, Any]:
        """Counters of bad input and traffic (also logged on exit)."""
        c = self.stack.counters
        out: dict[str, Any] = {
            "sim_time_s": round(self.t_s, 3),
            "setpoints": c.setpoints,
            "setpoints_rejected": c.setpoints_rejected,
            "setpoints_clipped": c.setpoints_clipped,
            "setpoints_unsupported": c.setpoints_unsupported,
            "commands_denied": c.commands_denied,
            "arms": c.arms,
            "setpoints_armed": c.setpoints_armed,
            "param_sets_rejected": self.params.rejected_sets,
            "lag_events": self.clock.lag_events,
            "lockstep_resets": self.resets,
            **dict(self.counters),
        }
        for link in self._links:
            cs = link.udp.codec.stats
            out[f"{link.name}_rx_messages"] = cs.received
            out[f"{link.name}_rx_bad"] = link.udp.rx_bad
            out[f"{link.name}_rx_unsigned"] = cs.unsigned_rejected
            out[f"{link.name}_rx_bad_signature"] = cs.bad_signature
            out[f"{link.name}_tx_messages"] = cs.sent
            out[f"{link.name}_tx_errors"] = link.udp.endpoint.tx_errors
        if self.ignored_messages:
            out["ignored_messages"] = dict(self.ignored_messages)
        return out

    def log_counts(self) -> None:
        LOG.info("SITL exit counts: %s", json.dumps(self.stats(), sort_keys=True))

    # ------------------------------------------------------------------ simulation
    def _estimate(self) -> Estimate:
        return self.core.estimate()

    def _tick(self, steps: int | None = None) -> None:
        """One autopilot period (``steps`` physics steps, default 4 ms): flight logic,
        plant steps (:meth:`SimCore.tick`), then events and due telemetry."""
        self.core.tick(steps)
        self._after_tick()

    def _after_tick(self) -> None:
        self._after_change()
        self._emit_due()
        d = self.opts.duration_s
        if d is not None and self.t_s >= d and not self._ran_to_duration:
            self._ran_to_duration = True
            LOG.info("duration %.3f s of simulated time reached", d)
            self.stop()

    def advance(self, sim_s: float) -> None:
        """Advance simulated time by ``sim_s`` (rounded to whole physics steps) synchronously,
        in autopilot periods of at most 4 ms (the last one may be shorter)."""
        self.core.advance(sim_s, self._after_tick)

    def _after_change(self) -> None:
        for ev in self.stack.pop_events():
            self._statustext(ev.severity, ev.text)
        if self.stack.heartbeat_now:
            self.stack.heartbeat_now = False
            self._send_heartbeat_all()

    async def _sim_loop(self) -> None:
        clock = self.clock
        while True:
            now = time.monotonic()
            if clock.check_idle(self.t_s, now):
                # a client that drives lockstep paused: worth knowing when a flight differs
                self.counters["lockstep_idle_periods"] += 1
                LOG.info("lockstep: no setpoint for %.2f s of wall time at t=%.3f s; free-running",
                         clock.idle_s, self.t_s)
            if not clock.free_running:
                # lockstep: setpoints drive; wake up to notice idleness
                await asyncio.sleep(min(0.05, clock.idle_s / 4))
                continue
            target = clock.target_sim_s(self.t_s, now)
            n = 0
            while self.t_s + 0.5 * self._tick_s < target and clock.free_running:
                self._tick()
                n += 1
                if n % 8 == 0:
                    await asyncio.sleep(0)  # let datagrams in while catching up
                    if self._closed:
                        return
            wait = clock.wall_until(self.t_s + self._tick_s) - time.monotonic()
            await asyncio.sleep(min(max(wait, 0.0), 0.02))

    async def _heartbeat_loop(self) -> None:
        while True:
            self._send_heartbeat_all()
            await asyncio.sleep(1.0)

    # ------------------------------------------------------------------ telemetry
    def _emit_due(self) -> None:
        t = self.t_s
        for link in self._links:
            if not link.udp.has_peer:
                continue
            due: list[str] = []
            for name, interval in link.interval_s.items():
                if interval <= 0 or (link.drives_lockstep and self.clock.driven and name in LOCKSTEP_SET):
                    continue
                if t + 1e-9 >= link.next_s[name]:
                    # next due on the interval grid, without bursts after a pause
                    nxt = link.next_s[name] + interval
                    link.next_s[name] = nxt if nxt > t else t + interval
                    due.append(name)
            if due:
                self._send_streams(link, due)

    def _send_stream(self, link: _Link, name: str) -> None:
        msg = self._build(link, name)
        if msg is not None:
            link.udp.send(msg)

    def _send_streams(self, link: _Link, names: Iterable[str]) -> None:
        """The messages of one instant, coalesced into one datagram (or a few); the
        truth (DEBUG_VECT WIND_TRUE) in its own datagram after them, so that a loop
        answers the state before it reads the truth, as it did message by message (the
        oracle and the d̂-error alignment rely on that, and so does the in-process engine)."""
        names = list(names)
        msgs = [m for m in (self._build(link, n) for n in names if n != "DEBUG_VECT") if m is not None]
        if msgs:
            link.udp.send_many(msgs)
        if "DEBUG_VECT" in names:
            self._send_stream(link, "DEBUG_VECT")
            if self.params["SIM_WIND_VEL"] >= 0.5:  # the true air velocity, asked for (after WIND_TRUE)
                link.udp.send(link.udp.codec.mav.debug_vect_encode(b"WIND_VEL", *self.core.wind_velocity_truth()))

    def _build(self, link: _Link, name: str) -> MavMessage | None:
        b = link.udp.codec.mav
        core = self.core
        t = self.t_s
        t_ms = round(t * 1000) & 0xFFFFFFFF
        t_us = round(t * 1e6)
        # the fields of the vehicle's own messages come from sitl.core (one sensor read
        # per instant, shared with the in-process engine)
        if name == "LOCAL_POSITION_NED":
            return b.local_position_ned_encode(*core.local_position_ned())
        if name == "ATTITUDE":
            att = core.samples().att
            r, pch, y = euler_from_unit_quat(att.q_wxyz)
            w = att.rates_frd_rad_s
            return b.attitude_encode(t_ms, r, pch, y, w[0], w[1], w[2])
        if name == "ATTITUDE_QUATERNION":
            return b.attitude_quaternion_encode(*core.attitude_quaternion())
        if name == "HIGHRES_IMU":
            return b.highres_imu_encode(*core.highres_imu())
        if name == "DEBUG_VECT":
            tw, wx, wy, wz = core.wind_truth()
            return b.debug_vect_encode(b"WIND_TRUE", tw, wx, wy, wz)
        s = core.samples()  # every message reads the instant's sensors once (as before)
        if name == "GLOBAL_POSITION_INT":
            pos = s.pos
            p, v = pos.position_ned_m, pos.velocity_ned_m_s
            lat, lon = _latlon(p[0], p[1])
            yaw = math.degrees(yaw_from_unit_quat(s.att.q_wxyz)) % 360.0
            return b.global_position_int_encode(
                t_ms, int(lat * 1e7), int(lon * 1e7), int((HOME_ALT_M - p[2]) * 1000),
                int(-p[2] * 1000), _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100),
                int(yaw * 100) % 36000)
        if name == "EXTENDED_SYS_STATE":
            return b.extended_sys_state_encode(0, self.stack.landed_state(self.plant.on_ground))
        if name == "SYS_STATUS":
            return b.sys_status_encode(SENSOR_BITS, SENSOR_BITS, SENSOR_BITS, 120, 16000, 300 if
                                       self.stack.armed else 50, 90, 0, 0, 0, 0, 0, 0)
        if name == "HOME_POSITION":
            h = self.stack.home_ned_m
            lat, lon = _latlon(h[0], h[1])
            return b.home_position_encode(int(lat * 1e7), int(lon * 1e7), int((HOME_ALT_M - h[2]) * 1000),
                                          h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)
        return None

    def _heartbeat(self, link: _Link) -> MavMessage:
        st = self.stack
        return link.udp.codec.mav.heartbeat_encode(
            13, 12 if self.face == "px4" else 3, st.base_mode, st.custom_mode, st.system_status)

    def _send_heartbeat_all(self) -> None:
        for link in self._links:
            link.udp.send(self._heartbeat(link))

    def _statustext(self, severity: int, text: str) -> None:
        LOG.info("STATUSTEXT %d: %s", severity, text)
        for link in self._links:
            link.udp.send(link.udp.codec.mav.statustext_encode(severity, text.encode()[:50]))

    def _ack(self, link: _Link, msg: MavMessage, command: int, result: int) -> None:
        link.udp.send(link.udp.codec.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    # ------------------------------------------------------------------ input
    def _link_of(self, udp: UdpLink) -> _Link:
        return self.api if self.api is not None and udp is self.api.udp else self.gcs  # type: ignore[return-value]

    def _on_message(self, udp: UdpLink, msg: MavMessage) -> None:
        link = self._link_of(udp)
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if int(msg.type) == 6:  # MAV_TYPE_GCS: the ArduPilot face's GCS failsafe counts it
                self.stack.on_gcs_heartbeat(self.t_s, msg.get_srcSystem())
            if "first_heartbeat_" + link.name not in self.counters:
                self.counters["first_heartbeat_" + link.name] = 1
                LOG.info("%s link: client %d/%d (type %d) says hello", link.name, msg.get_srcSystem(),
                         msg.get_srcComponent(), msg.type)
            return
        handler = _HANDLERS.get(kind)
        if handler is None:
            self.ignored_messages[kind] += 1
            return
        handler(self, link, msg)

    @staticmethod
    def _for_us(msg: MavMessage) -> bool:
        return int(getattr(msg, "target_system", 0)) in (0, 1) and int(
            getattr(msg, "target_component", 0)) in (0, 1)

    def _h_setpoint(self, link: _Link, msg: MavMessage) -> None:
        if int(getattr(msg, "target_system", 0)) not in (0, 1):
            return
        t = self.t_s
        if msg.get_type() == "SET_ATTITUDE_TARGET":
            self.stack.on_attitude_target(t, list(msg.q), float(msg.thrust), int(msg.type_mask))
        else:
            if int(msg.coordinate_frame) != 1:
                self.stack.counters.setpoints_unsupported += 1
                return
            self.stack.on_local_target(t, int(msg.type_mask), (msg.x, msg.y, msg.z),
                                       (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz), float(msg.yaw))
        if not self.clock.lockstep:
            return
        wall = time.monotonic()
        started = self.clock.on_setpoint(t, wall)
        if (not started and self.params["SIM_LS_ECHO"] >= 0.5 and link.drives_lockstep
                and abs(int(getattr(msg, "time_boot_ms", -1)) * 1e-3 - self._ls_state_t_s)
                > 0.5 * self.clock.lockstep_period_s):
            # Echo protocol: this target answers an older state (a re-send after a lost
            # datagram, a duplicate): applied above, but it must not step the plant, or two
            # targets would circulate for good. Send the latest state again in case that
            # is what was lost.
            self.counters["lockstep_stale_targets"] += 1
            self._send_streams(link, LOCKSTEP_SET)
            return
        if started and self.plant.on_ground:
            # the setpoint (already applied at this same time) survives: time is continuous
            self._reinit_plant()
        for other in self._links:
            other.drives_lockstep = other is link
        self.advance(self.clock.lockstep_period_s)
        self.counters["lockstep_steps"] += 1
        self._ls_state_t_s = self.t_s
        self._send_streams(link, LOCKSTEP_SET)

    def _h_command(self, link: _Link, msg: MavMessage) -> None:
        if not self._for_us(msg):
            return
        cmd = int(msg.command)
        if msg.get_type() == "COMMAND_INT":
            p = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                 float(msg.x), float(msg.y), float(msg.z)]
        else:
            p = [float(getattr(msg, f"param{i}")) for i in range(1, 8)]
        result = self._command(link, msg, cmd, p)
        if result is not None:
            self._ack(link, msg, cmd, result)
        self._after_change()
        if cmd == 512 and result == ACCEPTED:
            self._send_requested(link, p[0], p[1])
        elif cmd in (520,) and result == ACCEPTED:
            link.udp.send(self._autopilot_version(link))
        elif cmd == 410 and result == ACCEPTED:
            self._send_stream(link, "HOME_POSITION")

    def _nan(self, *values: float) -> bool:
        bad = any(not math.isfinite(v) for v in values)
        if bad:
            self.stack.counters.nan_params += 1
        return bad

    def _command(self, link: _Link, msg: MavMessage, cmd: int, p: list[float]) -> int | None:
        """The MAV_RESULT of COMMAND_LONG/INT ``cmd`` with parameters ``p`` (None: no ACK)."""
        handler = _COMMANDS.get(cmd)
        if handler is None:
            self.counters["unknown_commands"] += 1
            LOG.debug("unsupported command %d from %d/%d", cmd, msg.get_srcSystem(), msg.get_srcComponent())
            return UNSUPPORTED
        return handler(self, link, p)

    def _cmd_arm(self, link: _Link, p: list[float]) -> int | None:  # COMPONENT_ARM_DISARM
        if self._nan(p[0]) or p[0] not in (0.0, 1.0):
            return DENIED
        force = math.isfinite(p[1]) and int(p[1]) == 21196
        return self.stack.arm(self.t_s, p[0] == 1.0, force, self.plant.on_ground)[0]

    def _cmd_set_mode(self, link: _Link, p: list[float]) -> int | None:  # DO_SET_MODE
        if self._nan(p[0], p[1]):
            return DENIED
        if self.face == "px4":
            sub = int(p[2]) if math.isfinite(p[2]) else 0
            return self.stack.set_mode_px4(self.t_s, int(p[1]), sub)[0]
        return self.stack.set_mode_ardupilot(self.t_s, int(p[1]))[0]

    def _cmd_set_interval(self, link: _Link, p: list[float]) -> int | None:  # SET_MESSAGE_INTERVAL
        if self._nan(p[0], p[1]):
            return DENIED
        return self._set_interval(link, int(p[0]), p[1])

    def _cmd_get_interval(self, link: _Link, p: list[float]) -> int | None:  # GET_MESSAGE_INTERVAL
        if self._nan(p[0]):
            return DENIED
        mid = int(p[0])
        name = STREAM_BY_ID.get(mid)
        if name is None and mid != 0:
            return UNSUPPORTED
        iv = 1_000_000 if mid == 0 else int(link.interval_s[name] * 1e6) if name else 0
        link.udp.send(link.udp.codec.mav.message_interval_encode(mid, iv if iv > 0 else -1))
        return ACCEPTED

    def _cmd_request_message(self, link: _Link, p: list[float]) -> int | None:  # REQUEST_MESSAGE
        if self._nan(p[0]):
            return DENIED
        mid = int(p[0])
        return ACCEPTED if mid in (148, 0) or mid in STREAM_BY_ID else UNSUPPORTED

    def _cmd_accept(self, link: _Link, p: list[float]) -> int | None:
        return ACCEPTED  # REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION: answered after the ACK

    def _cmd_takeoff(self, link: _Link, p: list[float]) -> int | None:  # NAV_TAKEOFF
        # PX4: p7 = AMSL altitude, ArduPilot: p7 = relative
        alt: float | None = None
        if math.isfinite(p[6]):
            alt = p[6] - HOME_ALT_M if self.face == "px4" else p[6]
        if self.face == "ardupilot" and self.stack.ap_mode_number != 4:
            self.stack.counters.commands_denied += 1
            return DENIED
        return self.stack.takeoff(self.t_s, alt)[0]

    def _cmd_land(self, link: _Link, p: list[float]) -> int | None:  # NAV_LAND
        return self.stack.land(self.t_s)[0]

    def _cmd_terminate(self, link: _Link, p: list[float]) -> int | None:
        # DO_FLIGHTTERMINATION (MAVSDK kill): motors off at once, even in the air
        if self._nan(p[0]):
            return DENIED
        if p[0] >= 0.5:
            return self.stack.arm(self.t_s, False, True, self.plant.on_ground)[0]
        return ACCEPTED

    def _set_interval(self, link: _Link, mid: int, interval_us: float) -> int:
        if mid == 0:  # HEARTBEAT stays at 1 Hz wall time
            return ACCEPTED
        name = STREAM_BY_ID.get(mid)
        if name is None:
            if self.face == "ardupilot":
                # as ArduCopter 4.8: DENIED, and it says so every time it is asked
                self._statustext(6, f"No ap_message for mavlink id ({mid})")
                return DENIED
            return UNSUPPORTED
        if interval_us < 0:
            link.interval_s[name] = 0.0
        elif interval_us == 0:
            r = STREAMS[name][1]
            link.interval_s[name] = 1.0 / r
        else:
            link.interval_s[name] = max(interval_us * 1e-6, 1.0 / MAX_STREAM_HZ)
        link.next_s[name] = self.t_s
        return ACCEPTED

    def _send_requested(self, link: _Link, p1: float, p2: float) -> None:
        mid = int(p1)
        if mid == 148:
            link.udp.send(self._autopilot_version(link))
        elif mid == 0:
            link.udp.send(self._heartbeat(link))
        elif mid in STREAM_BY_ID:
            self._send_stream(link, STREAM_BY_ID[mid])

    def _autopilot_version(self, link: _Link) -> MavMessage:
        # ArduCopter 4.8 sets both parameter-encoding bits (and casts); PX4 only BYTEWISE
        caps = CAPABILITIES | (CAP_BYTEWISE if self.face == "px4" else CAP_BYTEWISE | CAP_C_CAST)
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255 if self.face == "px4" else \
            (4 << 24) | (6 << 16) | (0 << 8) | 255
        return link.udp.codec.mav.autopilot_version_encode(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, BUNDLED_SITL_VENDOR_ID,
            BUNDLED_SITL_PRODUCT_ID, self._uid)

    def _h_param(self, link: _Link, msg: MavMessage) -> None:
        kind = msg.get_type()
        if int(msg.target_system) not in (0, 1):
            return
        if kind == "PARAM_REQUEST_LIST":
            for name in self.params.names:
                self._param_value(link, name)
            return
        if kind == "PARAM_REQUEST_READ":
            rname = _param_id(msg.param_id) if int(msg.param_index) < 0 else self.params.name_at(
                int(msg.param_index))
            if rname is not None and rname in self.params:
                self._param_value(link, rname)
            else:
                self.counters["param_unknown"] += 1
            return
        # PARAM_SET
        name = _param_id(msg.param_id)
        if name not in self.params:
            self.params.rejected_sets += 1
            self.counters["param_unknown"] += 1
            self._statustext(4, f"Parameter {name} not found")
            return
        value = self.params.from_wire(name, float(msg.param_value), int(msg.param_type))
        ok, why = self.params.set(name, value)
        if not ok:
            LOG.warning("PARAM_SET refused: %s", why)
            if not math.isfinite(value):
                self.stack.counters.nan_params += 1
        self._param_value(link, name)

    def _param_value(self, link: _Link, name: str) -> None:
        pt = self.params
        link.udp.send(link.udp.codec.mav.param_value_encode(
            name.encode(), pt.wire_value(name), pt.wire_type(name), len(pt), pt.index_of(name)))

    def _h_misc(self, link: _Link, msg: MavMessage) -> None:
        kind = msg.get_type()
        b = link.udp.codec.mav
        if kind == "TIMESYNC":
            if int(msg.tc1) == 0:
                link.udp.send(b.timesync_encode(round(self.t_s * 1e9), int(msg.ts1)))
        elif kind == "MISSION_REQUEST_LIST":
            if self._for_us(msg):
                link.udp.send(b.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                     int(getattr(msg, "mission_type", 0))))
        elif kind == "FILE_TRANSFER_PROTOCOL":
            # no file system: ACK session resets, NAK the rest (FileNotFound for opens) so
            # clients such as MAVProxy fall back to PARAM_REQUEST_LIST at once
            if int(msg.target_system) not in (0, 1) or int(msg.target_component) not in (0, 1):
                return
            raw = bytes(msg.payload)
            if len(raw) < 12:
                self.counters["ftp_bad"] += 1
                return
            seq, session, opcode = struct.unpack_from("<HBB", raw)
            if opcode in (1, 2):  # TerminateSession, ResetSessions
                reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, 128, 0, opcode, 0, 0, 0)
            else:
                err = 10 if opcode in (3, 4, 11) else 7  # FileNotFound / UnknownCommand
                reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, 129, 1, opcode, 0, 0, 0) + bytes([err])
            link.udp.send(b.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                          list(reply.ljust(251, b"\x00"))))
        elif kind == "REQUEST_DATA_STREAM":
            if int(msg.target_system) not in (0, 1):
                return
            rate = float(msg.req_message_rate)
            on = bool(msg.start_stop) and rate > 0
            ids = [msg.req_stream_id] if msg.req_stream_id != 0 else list(DATA_STREAMS)
            for sid in ids:
                for name in DATA_STREAMS.get(int(sid), ()):
                    link.interval_s[name] = 1.0 / min(rate, MAX_STREAM_HZ) if on else 0.0
                    link.next_s[name] = self.t_s


_HANDLERS: dict[str, Any] = {
    "SET_ATTITUDE_TARGET": SitlServer._h_setpoint,
    "SET_POSITION_TARGET_LOCAL_NED": SitlServer._h_setpoint,
    "COMMAND_LONG": SitlServer._h_command,
    "COMMAND_INT": SitlServer._h_command,
    "PARAM_REQUEST_LIST": SitlServer._h_param,
    "PARAM_REQUEST_READ": SitlServer._h_param,
    "PARAM_SET": SitlServer._h_param,
    "TIMESYNC": SitlServer._h_misc,
    "MISSION_REQUEST_LIST": SitlServer._h_misc,
    "REQUEST_DATA_STREAM": SitlServer._h_misc,
    "FILE_TRANSFER_PROTOCOL": SitlServer._h_misc,
}


#: COMMAND_LONG/INT id -> :class:`SitlServer` handler (``None`` result: no ACK)
_COMMANDS: dict[int, Callable[[SitlServer, _Link, list[float]], int | None]] = {
    400: SitlServer._cmd_arm,
    176: SitlServer._cmd_set_mode,
    511: SitlServer._cmd_set_interval,
    510: SitlServer._cmd_get_interval,
    512: SitlServer._cmd_request_message,
    520: SitlServer._cmd_accept,
    410: SitlServer._cmd_accept,
    22: SitlServer._cmd_takeoff,
    21: SitlServer._cmd_land,
    185: SitlServer._cmd_terminate,
}


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


def _latlon(north_m: float, east_m: float) -> tuple[float, float]:
    lat = HOME_LAT_DEG + math.degrees(north_m / EARTH_RADIUS_M)
    lon = HOME_LON_DEG + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(HOME_LAT_DEG))))
    return lat, lon


# ---------------------------------------------------------------------------- benchmark
BENCH_CASES = ("headless", "flight_logic", "telemetry_50hz")


def bench_case(case: str, sim_s: float = 20.0, wind: str = "steady-5", seed: int = 0) -> float:
    """Wall seconds to simulate ``sim_s`` s of hover at 10 m (1 kHz physics) in ``wind``.

    ``headless``: ``Plant.step`` only; ``flight_logic``: + the onboard hold at 250 Hz;
    ``telemetry_50hz``: + the full PX4 stream set (50 Hz position, attitude ×2, IMU,
    WIND_TRUE; 10 Hz global position; slow status) encoded and sent over loopback UDP
    to a socket that drains it. Must not be called from inside a running event loop.
    """
    if case not in BENCH_CASES:
        raise ValueError(f"case must be one of {BENCH_CASES}, got {case!r}")

    async def _go() -> float:
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        sink.setblocking(False)
        try:
            srv = SitlServer(api=f"udpout:127.0.0.1:{sink.getsockname()[1]}", gcs=None, wind=wind, seed=seed)
            if case == "telemetry_50hz":
                await srv.start()
                for t in srv._tasks:  # we drive it ourselves, as fast as it goes
                    t.cancel()
            srv.stack.arm(0.0, True, True, True)
            srv.plant.set_armed(True)
            srv.plant.reset_state((0.0, 0.0, -10.0))
            srv.stack.update(0.0, srv._estimate())
            srv.stack.set_mode_px4(0.0, 4, 3)
            srv.stack._airborne_since_arm = True
            n_ticks = round(sim_s / srv._tick_s)
            t0 = time.perf_counter()
            if case == "headless":
                srv.plant.set_attitude_target((1.0, 0.0, 0.0, 0.0), srv.plant.hover_thrust_norm)
                srv.plant.step(round(sim_s / srv.plant.dt_s))
            else:
                for i in range(n_ticks):
                    srv._tick()
                    if i % 64 == 0 and srv._links:
                        with contextlib.suppress(BlockingIOError):
                            while True:
                                sink.recv(65536)
                        await asyncio.sleep(0)
            wall = time.perf_counter() - t0
            await srv.close()
            return wall
        finally:
            sink.close()

    return asyncio.run(_go())


def run_bench(sim_s: float = 20.0, seed: int = 0, wind: str = "steady-5", repeat: int = 3) -> dict[str, float]:
    """Simulated seconds per wall second of each :data:`BENCH_CASES` case (see :func:`bench_case`),
    best of ``repeat`` runs (the machines are shared: the best run is the least disturbed)."""
    return {case: sim_s / min(bench_case(case, sim_s, wind, seed) for _ in range(max(1, repeat)))
            for case in BENCH_CASES}


def _bench_main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.server", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", action="store_true", help="measure simulated s per wall s")
    ap.add_argument("--sim-s", type=float, default=20.0, help="simulated seconds per case")
    ap.add_argument("--wind", default="steady-5")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs per case")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON here")
    args = ap.parse_args(argv)
    if not args.bench:
        ap.print_help()
        return 2
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    res = run_bench(args.sim_s, wind=args.wind, repeat=args.repeat)
    print(f"SITL speed, {args.sim_s:g} s hover in wind {args.wind!r}, 1 kHz physics "
          f"(simulated seconds per wall second, best of {args.repeat}):")
    print(f"  headless (Plant.step only)              {res['headless']:8.1f} x real time")
    print(f"  + onboard flight logic (250 Hz)          {res['flight_logic']:8.1f} x real time")
    print(f"  + full MAVLink telemetry at 50 Hz (UDP)  {res['telemetry_50hz']:8.1f} x real time")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(_bench_main())
