"""The MAVSDK 4 backend (the native ctypes binding, ``mavsdk.asyncio``).

What goes through which MAVSDK plugin, and why:

- **Telemetry in**: MAVSDK 4.1's ``MavlinkDirect`` plugin, subscribed to the messages the
  hub needs (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, HIGHRES_IMU, DEBUG_VECT,
  HEARTBEAT, STATUSTEXT, COMMAND_ACK, ...). It hands over every field, including the
  vehicle's ``time_boot_ms``/``time_usec`` that the telemetry plugin's position stream
  drops, HIGHRES_IMU (the DOB's acceleration) and DEBUG_VECT (the SITL's truth), which the
  telemetry plugin does not expose at all. So states are assembled exactly as in the
  pymavlink backend. What MavlinkDirect does not give: sequence numbers and CRC
  failures, so ``LinkStatus.packets_lost`` stays 0 with this backend and ``bad_packets``
  counts only messages rejected as malformed or non-finite; nor raw bytes (the packet
  listener re-encodes the decoded messages with pymavlink).
- **Commands**: the action plugin (arm, disarm, force disarm = kill, PX4 hold and land);
  the offboard plugin (PX4 OFFBOARD = ``offboard.start()``); DO_SET_MODE for every other
  mode and every ArduPilot mode through ``MavlinkDirect.send_command`` (MAVSDK maps
  OFFBOARD to ArduPilot GUIDED, not GUIDED_NOGPS). Retries are MAVSDK's own.
- **Setpoints**: ``offboard.set_attitude`` (MAVSDK re-sends the last one at 20 Hz by
  itself from then on).
- **Stopping that resend** (:meth:`MavsdkLink.stop_setpoints`): measured on MAVSDK 4.1.0
  against a loopback peer, ``offboard.stop()`` does stop the resend but also commands
  HOLD (and takes 2 s to time out if the vehicle does not answer); destroying the
  offboard plugin instance stops it at once without any mode command, which is what
  lets the vehicle's own offboard-loss failsafe act. The link does the latter and makes
  a fresh plugin instance on the next send.

All blocking MAVSDK calls are made through its ``*_async`` callbacks (results handed to
the event loop with ``call_soon_threadsafe``), never polled; ``Mavsdk.destroy()`` is
always called on close.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from pymavlink.dialects.v20.common import MAV_CMD_SET_MESSAGE_INTERVAL

from hexdob_gcs import frames
from hexdob_gcs.link.base import (
    CommandDenied,
    ConnectTimeout,
    LinkError,
)
from hexdob_gcs.link.codec import MavCodec, mavlink2
from hexdob_gcs.link.flavours import (
    ARDUPILOT_STREAM_CHECK_S,
    GUID_OPTIONS_THRUST_BIT,
    set_mode_params,
)
from hexdob_gcs.link.hub import _HANDLERS, MAV_PARAM_TYPE_REAL32, TelemetryHub, encode_param
from hexdob_gcs.link.hub_link import HubLink
from hexdob_gcs.link.meter import LinkMeter
from hexdob_gcs.link.pymavlink_link import cancel_tasks, check_target
from hexdob_gcs.link.streams import StreamKeeper
from hexdob_gcs.link.urls import Transport, parse_url
from hexdob_gcs.types import (
    AttitudeTarget,
    Autopilot,
    CommandResult,
    FlightMode,
    VehicleInfo,
)

log = logging.getLogger(__name__)

_WANTED = frozenset(_HANDLERS) | {"PARAM_VALUE", "TIMESYNC"}
#: MAVLink 2 frame bytes of each message at its full length (header 10 + payload + CRC 2): what
#: the link meter counts as received, MAVSDK handing over no raw bytes (trailing zeros are
#: not sent on the wire, so this is an upper bound)
_FRAME_BYTES = {cls.msgname: 12 + cls.unpacker.size for cls in mavlink2.mavlink_map.values()}
RX_BYTES_NOTE = "received bytes/s estimated from the messages' lengths (MAVSDK hides the raw bytes)"
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512

# MAVSDK's Action/Offboard result names -> the MAV_RESULT they stand for (-1: no ack)
_RESULT_OF = {
    "BUSY": 1,
    "COMMAND_DENIED": 2,
    "COMMAND_DENIED_LANDED_STATE_UNKNOWN": 2,
    "COMMAND_DENIED_NOT_LANDED": 2,
    "UNSUPPORTED": 3,
    "FAILED": 4,
    "TIMEOUT": -1,
    "NO_SYSTEM": -1,
    "CONNECTION_ERROR": -1,
    "NO_SETPOINT_SET": 2,
}


_mavsdk_log = logging.getLogger("mavsdk")
_logs_routed = False


def route_mavsdk_logs() -> None:
    """Send MAVSDK's own log lines to Python logging (logger ``mavsdk``) instead of stdout.

    MAVSDK prints coloured lines to stdout by default, which corrupts a full-screen
    console and a ``--json`` output. Idempotent; process-wide (MAVSDK has one log sink).
    """
    global _logs_routed
    if _logs_routed:
        return
    from mavsdk.logging import LogLevel, log_subscribe

    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING,
              LogLevel.ERROR: logging.ERROR}

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:
        _mavsdk_log.log(levels.get(level, logging.INFO), "%s", message)
        return True  # handled: MAVSDK does not print it

    log_subscribe(handler)
    _logs_routed = True


def _mavsdk_url(url: str) -> str:
    u = parse_url(url)
    if u.transport is Transport.TCP:
        return f"tcpout://{u.host}:{u.port}"
    return u.mavsdk()


class MavsdkLink(HubLink):
    """A vehicle link on MAVSDK 4. See :func:`hexdob_gcs.link.open_link`.

    Its packet listeners see every message the link used (re-encoded with pymavlink) and
    every target sent.
    """

    backend = "mavsdk"

    def __init__(
        self,
        url: str,
        *,
        autopilot: Autopilot | None = None,
        source_system: int = 245,
        source_component: int = 190,
        target_system: int | None = None,
        target_component: int = 1,
        heartbeat_rate_hz: float = 1.0,
        stream_rate_hz: float = 100.0,
        set_guid_options: bool = True,
        stream_check_s: float = ARDUPILOT_STREAM_CHECK_S,
        route_logs: bool = True,
        signing_key: bytes | None = None,
        signing_link_id: int = 1,
    ) -> None:
        if signing_key is not None:
            raise LinkError(
                "the MAVSDK backend cannot sign MAVLink 2 messages (the mavsdk 4 Python binding has no "
                "signing API); use --backend pymavlink with --signing-key")
        self._route_logs = route_logs
        self.url = url
        self.mavsdk_url = _mavsdk_url(url)
        self.source_system = source_system
        self.source_component = source_component
        self.target_component = target_component
        self.stream_rate_hz = stream_rate_hz
        self.set_guid_options = set_guid_options
        if heartbeat_rate_hz != 1.0:
            log.warning("MAVSDK sends its own heartbeat at 1 Hz; heartbeat_rate_hz is ignored")
        self.hub = TelemetryHub(target_system, target_component, autopilot, url=url)
        self.hub.own_system = source_system
        # MAVSDK sends its own heartbeats, setpoint resends and retries unseen: no tx count
        self.hub.meter = LinkMeter(tx_bytes_known=False, rx_bytes_note=RX_BYTES_NOTE)
        self.hub.send_timesync = self._send_timesync
        self._rx_bytes_pending = 0  # MAVSDK's thread only
        self._codec = MavCodec(source_system, source_component)  # only to re-encode for logs
        self._mav: Any = None
        self._system: Any = None
        self._raw_system: Any = None
        self._direct: Any = None
        self._direct_handle: Any = None
        self._action: Any = None
        self._offboard: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._init_packet_taps()
        self._system_ready = asyncio.Event()
        self._closing = False
        self._opened = False
        self._streams_started = False
        self._other_systems: set[int] = set()
        self._boot_mono = time.monotonic()
        self._stream_keeper = StreamKeeper(self.hub, self._request_interval, lambda: stream_rate_hz, stream_check_s)

    # -- lifecycle -----------------------------------------------------------------

    async def open(self) -> None:
        if self._opened:
            return
        from mavsdk.asyncio import Configuration, Mavsdk, MavsdkConnectionError

        self._loop = asyncio.get_running_loop()
        if self._route_logs:
            route_mavsdk_logs()
        self._mav = Mavsdk(Configuration.create_manual(self.source_system, self.source_component, True))
        try:
            await self._mav.add_any_connection(self.mavsdk_url)
        except MavsdkConnectionError as exc:
            self._mav.destroy()
            self._mav = None
            raise LinkError(f"MAVSDK cannot open {self.mavsdk_url} (from {self.url}): {exc}") from exc
        self._opened = True
        self._boot_mono = time.monotonic()
        self._tasks.append(asyncio.create_task(self._discover(), name="mavsdk-discover"))

    async def close(self) -> None:
        if not self._opened:
            return
        self._opened = False
        self._closing = True
        await cancel_tasks(self._tasks)
        self._tasks.clear()
        if self._direct is not None and self._direct_handle is not None:
            with contextlib.suppress(Exception):
                self._direct.unsubscribe_message(self._direct_handle)
        for plugin in (self._direct, self._action, self._offboard):
            if plugin is not None:
                with contextlib.suppress(Exception):
                    plugin.destroy()
        self._direct = self._action = self._offboard = None
        if self._mav is not None:
            self._mav.destroy()  # always: MAVSDK's teardown can abort otherwise
            self._mav = None

    async def _discover(self) -> None:
        """Attach to the target system (or, with none given, the first autopilot) as soon
        as MAVSDK has seen it."""
        assert self._mav is not None
        want = self.hub.target_system_requested
        new_systems = self._mav.on_new_system()
        try:
            while True:
                for s in await self._mav.get_systems():
                    sysid = int(await s.get_system_id())
                    if sysid == want or (want is None and await s.has_autopilot()):
                        if want is None:
                            self.hub.target_system = sysid
                            log.info("vehicle found: system %d on %s", sysid, self.url)
                        self._attach(s)
                        return
                    if sysid not in self._other_systems:
                        self._other_systems.add(sysid)
                        self.hub.note_heard(sysid, -1)
                await new_systems.__anext__()
        finally:
            await new_systems.aclose()

    def _attach(self, system: Any) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        self._system = system
        self._raw_system = system._system
        self._direct = MavlinkDirect(self._raw_system)
        self._action = Action(self._raw_system)
        self._direct_handle = self._direct.subscribe_message("", self._on_direct_thread)
        self._system_ready.set()

    def _on_direct_thread(self, msg: Any, _user_data: Any = None) -> None:
        """MAVSDK's callback thread: filter cheaply, hand the rest to the event loop."""
        if self._closing:
            return
        name = msg.message_name
        self._rx_bytes_pending += _FRAME_BYTES.get(name, 12)
        if name not in _WANTED:
            return
        loop = self._loop
        if loop is None:
            return
        rx_bytes, self._rx_bytes_pending = self._rx_bytes_pending, 0
        with contextlib.suppress(RuntimeError):  # loop closed during teardown
            loop.call_soon_threadsafe(
                self._on_direct, name, msg.system_id, msg.component_id, msg.fields_json,
                time.monotonic(), rx_bytes,
            )

    def _on_direct(self, name: str, sysid: int, compid: int, fields_json: str, arrival_mono_s: float,
                   rx_bytes: int = 0) -> None:
        hub = self.hub
        hub.meter.note_rx_bytes(arrival_mono_s, rx_bytes)
        try:
            fields = json.loads(fields_json)
        except ValueError:
            self.hub.status.bad_packets += 1
            self.hub.rejected_messages += 1
            return
        hub.handle(name, SimpleNamespace(**fields), int(sysid), int(compid), arrival_mono_s)
        if self._packet_listeners:
            self._log_packet("in", name, fields, int(sysid), int(compid))
        if (
            not self._streams_started
            and hub.heartbeat is not None
            and hub.autopilot is Autopilot.ARDUPILOT
            and self._opened
        ):
            self._streams_started = True
            self._tasks.append(asyncio.create_task(self._ardupilot_streams(), name="ardupilot-streams"))

    def _log_packet(self, direction: str, name: str, fields: dict[str, Any], sysid: int, compid: int) -> None:
        cls = mavlink2.mavlink_map.get(int(fields.get("message_id", -1)))
        if cls is None:
            return
        try:
            args = [
                fields[f].encode("ascii", "replace") if t == "char" and isinstance(fields[f], str) else fields[f]
                for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)
            ]
            msg = cls(*args)
            data = self._codec.pack_as(msg, sysid, compid, 0)
        except Exception:  # a field MAVSDK spells differently: skip that record
            return
        self._emit_packet(direction, data)

    # -- waiting -------------------------------------------------------------------

    async def wait_vehicle(self, timeout_s: float = 10.0) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        try:
            async with asyncio.timeout(timeout_s):
                await self._system_ready.wait()
        except TimeoutError:
            raise ConnectTimeout(
                f"MAVSDK ({self.mavsdk_url}): " + self.hub.describe_timeout(timeout_s)
            ) from None
        try:
            await self.hub.wait_heartbeat(max(0.0, deadline - loop.time()))
        except ConnectTimeout as exc:
            raise ConnectTimeout(f"MAVSDK ({self.mavsdk_url}): {exc}") from None

    # -- MAVSDK calls as futures -----------------------------------------------------

    def _require_system(self, what: str) -> None:
        if self._raw_system is None:
            raise CommandDenied(what, -1, f"no vehicle on {self.url} yet (call wait_vehicle first)")

    async def _call(self, start: Callable[[Callable[..., None]], None], timeout_s: float = 15.0) -> tuple[Any, ...]:
        """Run a MAVSDK ``*_async(callback)`` call; return the callback's arguments."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[tuple[Any, ...]] = loop.create_future()

        def done(*args: Any) -> None:
            def settle() -> None:
                if not fut.done():
                    fut.set_result(args)

            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(settle)

        start(done)
        async with asyncio.timeout(timeout_s):
            return await fut

    async def _plugin_result(self, name: str, command: int, since: float, result: Any) -> None:
        """Turn a MAVSDK Action/Offboard result into success or CommandDenied with the reason."""
        rname = getattr(result, "name", str(result))
        if rname == "SUCCESS":
            self.hub.emit(CommandResult(command=command, result=0))
            return
        ack = self.hub.ack_since(command, since)
        code = int(ack.result) if ack is not None else _RESULT_OF.get(rname, 4)
        reason = await self.hub.reason_since(since)
        if rname == "NO_SETPOINT_SET":
            reason = "MAVSDK: send an attitude target before switching to OFFBOARD"
        elif code == -1:
            reason = f"no COMMAND_ACK (MAVSDK {rname})" + (f"; vehicle said: {reason}" if reason else "")
        self.hub.emit(CommandResult(command=command, result=code, text=reason))
        raise CommandDenied(name, code, reason or f"MAVSDK {rname}")

    async def command_long(self, command: int, params: tuple[float, ...], name: str | None = None) -> CommandResult:
        """COMMAND_LONG through MavlinkDirect.send_command (MAVSDK retries); CommandDenied if refused."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        name = name or f"command {command}"
        self._require_system(name)
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        fields = {
            "target_system": self.target_system,
            "target_component": self.target_component,
            "command": command,
            "confirmation": 0,
            **{f"param{i + 1}": p[i] for i in range(7)},
        }
        msg = MavlinkMessage(
            "COMMAND_LONG", self.source_system, self.source_component, self.target_system,
            self.target_component, json.dumps(fields),
        )
        since = self.hub.clock()
        result, ack_msg, *_ = await self._call(lambda cb: self._direct.send_command_async(msg, cb))
        ack = None
        if getattr(result, "name", "") == "SUCCESS" and ack_msg is not None and ack_msg.fields_json:
            with contextlib.suppress(ValueError):
                ack = SimpleNamespace(**json.loads(ack_msg.fields_json))
        return await self.hub.command_outcome(command, name, since, ack, 4)

    # -- commands ------------------------------------------------------------------

    async def arm(self) -> None:
        self._require_system("arm")
        since = self.hub.clock()
        (result, *_) = await self._call(lambda cb: self._action.arm_async(cb))
        await self._plugin_result("arm", MAV_CMD_COMPONENT_ARM_DISARM, since, result)
        await self.hub.wait_heartbeat_where(lambda hb: hb.armed, 1.5)

    async def disarm(self, force: bool = False) -> None:
        self._require_system("disarm")
        since = self.hub.clock()
        if force:
            (result, *_) = await self._call(lambda cb: self._action.kill_async(cb))
        else:
            (result, *_) = await self._call(lambda cb: self._action.disarm_async(cb))
        await self._plugin_result("disarm", MAV_CMD_COMPONENT_ARM_DISARM, since, result)
        await self.hub.wait_heartbeat_where(lambda hb: not hb.armed, 1.5)

    async def set_mode(self, mode: FlightMode) -> None:
        name = f"set mode {mode.value}"
        self._require_system(name)
        ap = self.autopilot
        try:
            p = set_mode_params(ap, mode, armed=self.snapshot.status.armed)
        except ValueError as exc:
            raise CommandDenied(name, 3, str(exc)) from None
        since = self.hub.clock()
        if ap is Autopilot.ARDUPILOT:
            if mode is FlightMode.OFFBOARD:
                await self._ensure_normalized_thrust(name)
            await self.command_long(MAV_CMD_DO_SET_MODE, (p.base_mode, p.p2, p.p3), name=name)
        elif mode is FlightMode.OFFBOARD:
            off = self._offboard_plugin()
            (result, *_) = await self._call(lambda cb: off.start_async(cb))
            await self._plugin_result(name, MAV_CMD_DO_SET_MODE, since, result)
        elif mode is FlightMode.HOLD:
            (result, *_) = await self._call(lambda cb: self._action.hold_async(cb))
            await self._plugin_result(name, MAV_CMD_DO_SET_MODE, since, result)
        elif mode is FlightMode.LAND:
            (result, *_) = await self._call(lambda cb: self._action.land_async(cb))
            await self._plugin_result(name, 21, since, result)
        else:
            await self.command_long(MAV_CMD_DO_SET_MODE, (p.base_mode, p.p2, p.p3), name=name)
        ok = await self.hub.wait_heartbeat_where(lambda hb: hb.custom_mode == p.expected_custom_mode, 1.5)
        if not ok:
            log.warning("%s accepted but the heartbeat still shows %s", name, self.hub.mode_text())

    async def _ensure_normalized_thrust(self, name: str) -> None:
        value = self.hub.params.get("GUID_OPTIONS")
        if value is None:
            value = await self.get_param("GUID_OPTIONS")
        if value is None:
            raise CommandDenied(name, 4, "could not read GUID_OPTIONS, so the thrust semantics are unknown")
        if int(value) & GUID_OPTIONS_THRUST_BIT:
            return
        if not self.set_guid_options:
            raise CommandDenied(
                name,
                2,
                f"GUID_OPTIONS={int(value)}: ArduPilot would read thrust as a climb rate; "
                "set GUID_OPTIONS bit 3 (+8) or open the link with set_guid_options=True",
            )
        new = int(value) | GUID_OPTIONS_THRUST_BIT
        log.warning("setting GUID_OPTIONS %d -> %d so thrust is normalized", int(value), new)
        got = await self.set_param("GUID_OPTIONS", float(new))
        if got is None or not int(got) & GUID_OPTIONS_THRUST_BIT:
            raise CommandDenied(name, 4, f"could not set GUID_OPTIONS to {new} (vehicle has {got})")

    def _send_direct(self, name: str, fields: dict[str, Any]) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        msg = MavlinkMessage(
            name, self.source_system, self.source_component, self.target_system, self.target_component,
            json.dumps(fields),
        )
        self._direct.send_message(msg)

    def _send_timesync(self) -> None:
        """One TIMESYNC request through MavlinkDirect (tc1 = 0, ts1 = the app's clock, ns)."""
        if self._direct is None:
            return
        ts1 = self.hub.meter.timesync_request(time.monotonic())
        with contextlib.suppress(Exception):  # a link that cannot send: the meter says no answer
            self._send_direct("TIMESYNC", {"tc1": 0, "ts1": ts1, "target_system": self.target_system,
                                           "target_component": self.target_component})

    async def wait_vehicle_info(self, timeout_s: float) -> VehicleInfo | None:
        """The vehicle's AUTOPILOT_VERSION. MAVSDK asks for it on connecting, often before
        this link listens to MavlinkDirect: when it has not been seen, ask again
        (MAV_CMD_REQUEST_MESSAGE 148, sent without waiting for an ack), up to ``timeout_s``."""
        info = await self.hub.wait_info(min(0.2, timeout_s))
        if info is not None or self.target_system < 0:
            return info
        with contextlib.suppress(Exception):  # a link that cannot send: no identity, not an error
            self._send_direct("COMMAND_LONG", {
                "target_system": self.target_system, "target_component": self.target_component,
                "command": MAV_CMD_REQUEST_MESSAGE, "confirmation": 0, "param1": 148.0, "param2": 0.0,
                "param3": 0.0, "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0})
        return await self.hub.wait_info(timeout_s)

    async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
        """Read one parameter (PARAM_REQUEST_READ via MavlinkDirect); None if no answer."""
        self._require_system("get param")
        tries = 3
        self.hub.params.pop(name, None)
        for _ in range(tries):
            self._send_direct(
                "PARAM_REQUEST_READ",
                {"target_system": self.target_system, "target_component": self.target_component,
                 "param_id": name, "param_index": -1},
            )
            value = await self.hub.wait_param(name, False, timeout_s / tries)
            if value is not None:
                return value
        return None

    async def set_param(self, name: str, value: float, timeout_s: float = 2.0) -> float | None:
        """Write one parameter (PARAM_SET via MavlinkDirect); the value the vehicle echoes."""
        self._require_system("set param")
        if name not in self.hub.param_types:
            # its type decides the wire form (PX4 sends integers bytewise): read it first
            await self.get_param(name, timeout_s=timeout_s / 2)
        tries = 3
        ptype = self.hub.param_types.get(name, MAV_PARAM_TYPE_REAL32)
        wire = encode_param(value, ptype, self.hub.params_bytewise)
        for _ in range(tries):
            self.hub.params.pop(name, None)
            self._send_direct(
                "PARAM_SET",
                {"target_system": self.target_system, "target_component": self.target_component,
                 "param_id": name, "param_value": wire, "param_type": ptype},
            )
            got = await self.hub.wait_param(name, False, timeout_s / tries)
            if got is not None:
                return got
        return None

    async def _ardupilot_streams(self) -> None:
        # MAVSDK asks for AUTOPILOT_VERSION itself on connecting: wait a moment for it, so
        # the SITL-only stream is asked for only from the bundled SITL.
        await self.hub.wait_info(3.0)
        value = await self.get_param("GUID_OPTIONS")
        if value is None:
            log.warning("ArduPilot did not answer GUID_OPTIONS: thrust semantics unknown")
        await self._stream_keeper.run()

    def _stream_plan_keeper(self) -> StreamKeeper:
        return self._stream_keeper

    async def _request_interval(self, msg_id: int, interval_us: float) -> int:
        try:
            await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), interval_us),
                                    name=f"stream {msg_id}")
        except CommandDenied as exc:
            return exc.result
        except TimeoutError:
            return -1
        return 0

    # -- setpoints -----------------------------------------------------------------

    def _offboard_plugin(self) -> Any:
        if self._offboard is None:
            from mavsdk.plugins.offboard import Offboard

            self._require_system("offboard")
            self._offboard = Offboard(self._raw_system)
        return self._offboard

    def send_attitude_target_nowait(self, target: AttitudeTarget, *,
                                    answers_t_s: float | None = None) -> float | None:
        """``offboard.set_attitude``; MAVSDK stamps the message itself (``answers_t_s``
        is only used for the log record)."""
        from mavsdk.plugins.offboard import Attitude

        q, thrust = check_target(target)
        roll, pitch, yaw = frames.euler_from_quat(q)
        off = self._offboard_plugin()
        # A direct call, not run_in_executor: it only packs and sends one UDP datagram,
        # and a thread hop per control period costs more than the call.
        att = Attitude(math.degrees(roll), math.degrees(pitch), math.degrees(yaw), thrust)
        handed = time.monotonic()
        off.set_attitude(att)
        if self._packet_listeners:
            fields = {
                "message_id": 82,
                "time_boot_ms": (int(round(answers_t_s * 1000.0)) if answers_t_s is not None and math.isfinite(answers_t_s)
                                 and answers_t_s >= 0.0 else int((time.monotonic() - self._boot_mono) * 1000)) & 0xFFFFFFFF,
                "target_system": self.target_system, "target_component": self.target_component,
                "type_mask": 7, "q": list(q), "body_roll_rate": 0.0, "body_pitch_rate": 0.0,
                "body_yaw_rate": 0.0, "thrust": thrust, "thrust_body": [0.0, 0.0, 0.0],
            }
            self._log_packet("out", "SET_ATTITUDE_TARGET", fields, self.source_system, self.source_component)
        return handed

    async def send_named_values(self, t_s: float, values: dict[str, float]) -> None:
        """NAMED_VALUE_FLOAT per value (MavlinkDirect), stamped with vehicle time ``t_s``."""
        if self._direct is None:
            return
        t_ms = int(max(0.0, t_s) * 1000) & 0xFFFFFFFF
        for key, value in values.items():
            v = float(value)
            if math.isfinite(v):
                with contextlib.suppress(Exception):
                    self._send_direct("NAMED_VALUE_FLOAT", {"time_boot_ms": t_ms, "name": key[:10], "value": v})

    async def stop_setpoints(self) -> None:
        """Stop MAVSDK's 20 Hz resend without a mode command (see the module notes)."""
        off, self._offboard = self._offboard, None
        if off is not None:
            off.destroy()
