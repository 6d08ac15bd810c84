"""The pymavlink backend: pymavlink's codec over asyncio transports.

Bytes move on asyncio (a datagram endpoint for UDP, streams for TCP, a reader thread for
serial); :class:`~hexdob_gcs.link.codec.MavCodec` parses and packs; the
:class:`~hexdob_gcs.link.hub.TelemetryHub` turns messages into typed state. Nothing
polls: every wait is on an asyncio event with a deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20.common import MAV_CMD_SET_MESSAGE_INTERVAL

from hexdob_gcs.link.base import (
    CommandDenied,
    LinkError,
)
from hexdob_gcs.link.codec import MavCodec
from hexdob_gcs.link.flavours import (
    ARDUPILOT_STREAM_CHECK_S,
    GUID_OPTIONS_THRUST_BIT,
    set_mode_params,
)
from hexdob_gcs.link.hub import COMMAND_NAMES, MAV_PARAM_TYPE_REAL32, TelemetryHub, encode_param
from hexdob_gcs.link.hub_link import HubLink
from hexdob_gcs.link.signing import signing_timestamp
from hexdob_gcs.link.streams import StreamKeeper
from hexdob_gcs.link.transport import DatagramEndpoint, TcpListener
from hexdob_gcs.link.urls import LinkUrl, Transport, parse_url
from hexdob_gcs.types import (
    AttitudeTarget,
    Autopilot,
    CommandResult,
    FlightMode,
)

log = logging.getLogger(__name__)

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512
MAV_RESULT_IN_PROGRESS = 5
FORCE_DISARM_MAGIC = 21196.0
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
#: A heartbeat goes with a target at least this often in the vehicle's time (s).
HEARTBEAT_VEHICLE_S = 0.25
ATTITUDE_TARGET_IGNORE_BODY_RATES = 0b111

TCP_RECONNECT_S = 0.5  # first reconnect attempt after a TCP vehicle closed the connection
TCP_RECONNECT_MAX_S = 4.0
COMMAND_RETRY_S = 0.5  # as MAVSDK: 0.5 s per try, 4 tries
COMMAND_TRIES = 4
IN_PROGRESS_WAIT_S = 10.0


# -- transports ------------------------------------------------------------------------


class _Transport:
    """Moves bytes; calls ``on_bytes(data)`` on the event loop thread."""

    def __init__(self, url: LinkUrl, on_bytes: Callable[[bytes], None]) -> None:
        self.url = url
        self.on_bytes = on_bytes

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None


class _UdpTransport(_Transport):
    """UDP on the shared :class:`~hexdob_gcs.link.transport.DatagramEndpoint`.

    On ``udpin`` the link points :attr:`endpoint`'s peer at the address the *vehicle*
    last spoke from (a datagram holding a target message), not at whatever else writes
    to our port.
    """

    def __init__(self, url: LinkUrl, on_bytes: Callable[[bytes], None]) -> None:
        super().__init__(url, on_bytes)
        self.endpoint = DatagramEndpoint.for_url(url, self._datagram, f"udp {url}")

    def _datagram(self, data: bytes, addr: Any) -> None:
        self.on_bytes(data)

    async def open(self) -> None:
        try:
            await self.endpoint.open()
        except OSError as exc:
            raise LinkError(f"cannot open {self.url}: {exc}") from exc

    def send(self, data: bytes) -> None:
        self.endpoint.send(data)  # udpin: dropped until the vehicle speaks

    async def close(self) -> None:
        self.endpoint.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self.endpoint.local_address


class _TcpTransport(_Transport):
    """TCP client (``tcp:H:P``, e.g. ArduPilot's SERIAL ports) or server (``tcpin:``).

    A client whose peer closes the connection (the vehicle rebooted, a SITL restarted)
    reconnects by itself with exponential backoff (:data:`TCP_RECONNECT_S` doubling up to
    :data:`TCP_RECONNECT_MAX_S`) until the link is closed; ``reconnects`` counts it.
    """

    def __init__(self, url: LinkUrl, on_bytes: Callable[[bytes], None]) -> None:
        super().__init__(url, on_bytes)
        self._writer: asyncio.StreamWriter | None = None
        self._reader_task: asyncio.Task[None] | None = None
        self._server: TcpListener | None = None
        self._closing = False
        self.reconnects = 0

    async def open(self) -> None:
        if self.url.transport is Transport.TCP_IN:
            try:
                self._server = await TcpListener.start(self._on_client, self.url.host, self.url.port)
            except OSError as exc:
                raise LinkError(f"cannot listen on {self.url}: {exc}") from exc
            return
        try:
            reader, writer = await asyncio.wait_for(
                asyncio.open_connection(self.url.host, self.url.port), timeout=5.0
            )
        except (OSError, TimeoutError) as exc:
            raise LinkError(f"cannot connect to {self.url}: {exc or 'timeout'}") from exc
        self._start(reader, writer)

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._writer is not None:
            writer.close()  # one vehicle per link
            return
        self._start(reader, writer)

    def _start(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writer = writer
        self._reader_task = asyncio.create_task(self._read(reader), name=f"tcp-read {self.url}")

    async def _read(self, reader: asyncio.StreamReader) -> None:
        while True:
            try:
                data = await reader.read(65536)
            except OSError:  # connection reset
                data = b""
            if data:
                self.on_bytes(data)
                continue
            log.warning("tcp peer on %s closed the connection", self.url)
            self._writer = None
            if self.url.transport is Transport.TCP_IN or self._closing:
                return
            reader = await self._reconnect()

    async def _reconnect(self) -> asyncio.StreamReader:
        """Connect again, backing off; returns the new reader (sets the writer)."""
        wait_s = TCP_RECONNECT_S
        while True:
            await asyncio.sleep(wait_s)
            try:
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(self.url.host, self.url.port), timeout=5.0)
            except (OSError, TimeoutError) as exc:
                log.info("tcp %s: reconnect failed (%s); next try in %.1f s", self.url, exc or "timeout",
                         min(2 * wait_s, TCP_RECONNECT_MAX_S))
                wait_s = min(2 * wait_s, TCP_RECONNECT_MAX_S)
                continue
            self.reconnects += 1
            self._writer = writer
            log.warning("tcp %s: reconnected (%d)", self.url, self.reconnects)
            return reader

    def send(self, data: bytes) -> None:
        if self._writer is not None and not self._writer.is_closing():
            self._writer.write(data)

    async def close(self) -> None:
        self._closing = True
        if self._reader_task is not None:
            self._reader_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reader_task
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(Exception):
                await self._writer.wait_closed()
            self._writer = None
        if self._server is not None:
            await self._server.close()
            self._server = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self._server.local_address if self._server is not None else None


class _SerialTransport(_Transport):
    """pyserial in a reader thread (serial ports have no portable asyncio API)."""

    def __init__(self, url: LinkUrl, on_bytes: Callable[[bytes], None]) -> None:
        super().__init__(url, on_bytes)
        self._port: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    async def open(self) -> None:
        try:
            import serial  # type: ignore[import-untyped, unused-ignore]
        except ImportError as exc:
            raise LinkError(
                f"{self.url} is a serial port but pyserial is not installed: pip install pyserial"
            ) from exc
        try:
            self._port = serial.Serial(self.url.device, self.url.baud, timeout=0.05)
        except (OSError, ValueError, serial.SerialException) as exc:
            raise LinkError(f"cannot open serial port {self.url.device} at {self.url.baud} baud: {exc}") from exc
        loop = asyncio.get_running_loop()

        def reader() -> None:
            while not self._stop.is_set():
                try:
                    data = self._port.read(max(1, self._port.in_waiting))
                except Exception as exc:  # port unplugged
                    log.error("serial %s: %s", self.url.device, exc)
                    return
                if data:
                    loop.call_soon_threadsafe(self.on_bytes, bytes(data))

        self._thread = threading.Thread(target=reader, name=f"serial {self.url.device}", daemon=True)
        self._thread.start()

    def send(self, data: bytes) -> None:
        if self._port is not None:
            try:
                self._port.write(data)
            except Exception as exc:
                log.error("serial write %s: %s", self.url.device, exc)

    async def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            await asyncio.get_running_loop().run_in_executor(None, self._thread.join, 1.0)
        if self._port is not None:
            self._port.close()
            self._port = None


def _make_transport(url: LinkUrl, on_bytes: Callable[[bytes], None]) -> _Transport:
    if url.transport in (Transport.UDP_IN, Transport.UDP_OUT):
        return _UdpTransport(url, on_bytes)
    if url.transport in (Transport.TCP, Transport.TCP_IN):
        return _TcpTransport(url, on_bytes)
    return _SerialTransport(url, on_bytes)


async def cancel_tasks(tasks: list[asyncio.Task[None]], timeout_s: float = 2.0) -> None:
    """Cancel tasks and wait for them, bounded (re-cancelling any that swallowed it)."""
    pending = {t for t in tasks if not t.done()}
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while pending and loop.time() < deadline:
        for t in pending:
            t.cancel()
        _, pending = await asyncio.wait(pending, timeout=min(0.2, max(0.0, deadline - loop.time())))
    for t in tasks:
        if t.done() and not t.cancelled() and t.exception() is not None:
            log.error("link task %s failed: %r", t.get_name(), t.exception())
    if pending:
        log.error("link tasks did not stop: %s", [t.get_name() for t in pending])


def check_target(target: AttitudeTarget) -> tuple[tuple[float, float, float, float], float]:
    """Validated (unit quaternion, thrust in [0, 1]) of a target; ValueError if not finite."""
    vals = (*target.q_wxyz, target.thrust_norm)
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"refusing to send a non-finite attitude target: {target}")
    w, x, y, z = target.q_wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n < 1e-6:
        raise ValueError(f"refusing to send a zero quaternion: {target}")
    thrust = min(1.0, max(0.0, float(target.thrust_norm)))
    return (w / n, x / n, y / n, z / n), thrust


# -- the link --------------------------------------------------------------------------


class PymavlinkLink(HubLink):
    """A vehicle link on pymavlink's codec. See :func:`hexdob_gcs.link.open_link`."""

    backend = "pymavlink"
    stamps_targets = True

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
        signing_key: bytes | None = None,
        signing_link_id: int = 1,
    ) -> None:
        self.url = parse_url(url)
        self.codec = MavCodec(source_system, source_component, signing_key=signing_key, link_id=signing_link_id)
        self.signing_key = signing_key
        self.hub = TelemetryHub(target_system, target_component, autopilot, url=url)
        self.hub.own_system = source_system
        self.hub.send_timesync = self._send_timesync
        self._source_system = source_system
        self.target_component = target_component
        self.heartbeat_rate_hz = heartbeat_rate_hz
        self._hb_suspended = False
        self._hb_vehicle_t = -math.inf  # vehicle time of the last heartbeat sent with a target
        self.stream_rate_hz = stream_rate_hz
        self.set_guid_options = set_guid_options
        self._transport = _make_transport(self.url, self._on_bytes)
        self._tasks: list[asyncio.Task[None]] = []
        self._init_packet_taps()
        self._boot_mono = time.monotonic()
        self._opened = False
        self._greeted = False
        self._reboots_seen = 0
        self._streams = StreamKeeper(self.hub, self._request_interval, lambda: stream_rate_hz, stream_check_s)

    # -- plumbing ------------------------------------------------------------------

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound local (host, port) of a udpin/tcpin link (for tests and logs)."""
        return self._transport.local_address

    def _on_bytes(self, data: bytes) -> None:
        try:
            msgs = self.codec.feed(data, datagram=isinstance(self._transport, _UdpTransport))
        except Exception:  # pymavlink bug on hostile input: count it, keep the link alive
            self.hub.rejected_messages += 1
            log.exception("parser failed on %d bytes", len(data))
            return
        hub = self.hub
        hub.meter.note_rx_bytes(hub.clock(), len(data))
        tr = self._transport
        for msg in msgs:
            src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
            if self._packet_listeners:
                self._emit_packet("in", bytes(msg.get_msgbuf()))
            hub.handle(msg.get_type(), msg, src_sys, src_comp, seq=msg.get_seq())  # may adopt the vehicle's id
            if (
                isinstance(tr, _UdpTransport)
                and tr.endpoint.learns_peer
                and src_sys == hub.target_system
                and tr.endpoint.peer != tr.endpoint.last_addr
            ):
                ep = tr.endpoint
                if ep.peer is not None:
                    log.warning("vehicle moved from %s to %s", ep.peer, ep.last_addr)
                ep.peer = ep.last_addr
        stats = self.codec.stats
        hub.status.packets_lost = self.codec.lost_from(self.target_system, self.target_component)
        hub.status.bad_packets = stats.bad_packets + hub.rejected_messages
        hub.status.signing = self.codec.signing
        hub.status.unsigned_rejected = stats.unsigned_rejected
        hub.status.bad_signature = stats.bad_signature
        if not self._greeted and hub.heartbeat is not None:
            # udpin learns the peer from its first packet: answer the vehicle at once
            # rather than up to a heartbeat period later; and ask who it is.
            self._greeted = True
            self._send_heartbeat()
            self._tasks.append(asyncio.create_task(self._identify(), name="identify"))
        if hub.reboots != self._reboots_seen:
            # a rebooted vehicle forgot who asked for what: who it is, again (the stream
            # keeper asks for the streams again once it sees them missing)
            self._reboots_seen = hub.reboots
            self._tasks.append(asyncio.create_task(self._request_info(), name="identify-again"))
        if self._raw_tap is not None:
            self._tap_raw(data)

    def _send(self, msg: Any) -> float:
        """Pack and send ``msg``; the monotonic time (s) it was handed to the transport."""
        return self._send_bytes(self.codec.pack(msg))

    def _send_bytes(self, data: bytes) -> float:
        """Send one packed message; the monotonic time (s) it was handed to the transport."""
        handed = time.monotonic()
        self._transport.send(data)
        self.hub.meter.note_tx_bytes(handed, len(data))
        if self._packet_listeners:
            self._emit_packet("out", data)
        return handed

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (frames forwarded from another ground station,
        :mod:`hexdob_gcs.link.forward_io`): counted by the link meter, not packet-tapped
        (the ``.tlog`` keeps the app's own traffic)."""
        self._transport.send(data)
        self.hub.meter.note_tx_bytes(time.monotonic(), len(data))

    @property
    def heartbeat_suspended(self) -> bool:
        """The app's own GCS heartbeat is stopped on purpose (:meth:`suspend_heartbeat`)."""
        return self._hb_suspended

    def _send_timesync(self) -> None:
        """One TIMESYNC request (tc1 = 0, ts1 = the app's clock in ns), for the link meter.

        The vehicle's own TIMESYNC requests are not answered (see :mod:`hexdob_gcs.link.meter`).
        """
        ts1 = self.hub.meter.timesync_request(time.monotonic())
        self._send(self.codec.mav.timesync_encode(0, ts1))

    def _time_boot_ms(self) -> int:
        return int((time.monotonic() - self._boot_mono) * 1000) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
        if self._hb_suspended:
            return
        self._send(self.codec.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE))

    def set_source_system(self, system_id: int) -> bool:
        if not 1 <= int(system_id) <= 255:
            raise ValueError(f"source system {system_id}: a MAVLink system id is 1..255")
        self._source_system = int(system_id)
        self.codec.mav.srcSystem = int(system_id)
        self.hub.own_system = int(system_id)
        self._send_heartbeat()  # the vehicle hears the new id at once
        return True

    def suspend_heartbeat(self, suspended: bool) -> bool:
        if self._hb_suspended != bool(suspended):
            log.warning("GCS heartbeat %s", "stopped: the vehicle's GCS failsafe may act" if suspended
                        else "sent again")
        self._hb_suspended = bool(suspended)
        if not suspended:
            self._send_heartbeat()
        return True

    async def _heartbeats(self) -> None:
        period = 1.0 / self.heartbeat_rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            self._send_heartbeat()
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    async def _request_info(self) -> None:
        """AUTOPILOT_VERSION (REQUEST_MESSAGE 148), up to three tries."""
        for _ in range(3):
            self._send_command_long(MAV_CMD_REQUEST_MESSAGE, (148.0,))
            if await self.hub.wait_info(1.0) is not None:
                return

    async def _identify(self) -> None:
        """AUTOPILOT_VERSION, then ArduPilot's streams if needed."""
        await self._request_info()
        info = self.hub.info
        if info is not None:
            log.info("vehicle %d: vendor 0x%04x product 0x%04x, software %s%s", info.system_id,
                     info.vendor_id, info.product_id, info.version_text,
                     " (the bundled SITL)" if info.bundled_sitl else "")
        else:
            log.warning("vehicle sent no AUTOPILOT_VERSION: treating it as a real autopilot")
        if self.hub.autopilot is Autopilot.ARDUPILOT:
            if await self.get_param("GUID_OPTIONS", timeout_s=2.0) is None:
                log.warning("ArduPilot did not answer GUID_OPTIONS: thrust semantics unknown")
            await self._streams.run()

    def _stream_plan_keeper(self) -> StreamKeeper:
        return self._streams

    async def _request_interval(self, msg_id: int, interval_us: float) -> int:
        """SET_MESSAGE_INTERVAL; the MAV_RESULT (-1 without an ACK)."""
        try:
            await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), interval_us),
                                    name=f"stream {msg_id}")
        except CommandDenied as exc:
            return exc.result
        return 0

    # -- lifecycle -----------------------------------------------------------------

    async def open(self) -> None:
        if self._opened:
            return
        await self._transport.open()
        self._opened = True
        self._boot_mono = time.monotonic()
        self._tasks.append(asyncio.create_task(self._heartbeats(), name="gcs-heartbeat"))

    async def close(self) -> None:
        if not self._opened:
            return
        self._opened = False
        await cancel_tasks(self._tasks)
        self._tasks.clear()
        await self._transport.close()

    async def wait_vehicle(self, timeout_s: float = 10.0) -> None:
        await self.hub.wait_heartbeat(timeout_s)

    # -- commands ------------------------------------------------------------------

    def _send_command_long(self, command: int, params: tuple[float, ...], confirmation: int = 0) -> None:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self._send(
            self.codec.mav.command_long_encode(
                self.target_system, self.target_component, command, confirmation, *p[:7]
            )
        )

    async def command_long(
        self, command: int, params: tuple[float, ...], name: str | None = None
    ) -> CommandResult:
        """Send a COMMAND_LONG and wait for its COMMAND_ACK (0.5 s x 4 tries, as MAVSDK).

        Raises :class:`CommandDenied` with the vehicle's latest STATUSTEXT as the reason if
        it is refused, or with "no COMMAND_ACK" if the vehicle never answers.
        """
        name = name or COMMAND_NAMES.get(command, f"command {command}")
        hub = self.hub
        since = hub.clock()
        ack = None
        tries = 0
        for attempt in range(COMMAND_TRIES):
            tries += 1
            self._send_command_long(command, params, confirmation=attempt)
            ack = await hub.wait_ack(command, since, COMMAND_RETRY_S)
            if ack is not None:
                break
        if ack is not None and int(ack.result) == MAV_RESULT_IN_PROGRESS:
            got_at = hub.clock()
            while ack is not None and int(ack.result) == MAV_RESULT_IN_PROGRESS:
                ack = await hub.wait_ack(command, got_at + 1e-9, IN_PROGRESS_WAIT_S)
                got_at = hub.clock()
        return await hub.command_outcome(command, name, since, ack, tries)

    async def arm(self) -> None:
        await self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0), name="arm")
        await self.hub.wait_heartbeat_where(lambda hb: hb.armed, 1.5)

    async def disarm(self, force: bool = False) -> None:
        await self.command_long(
            MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_DISARM_MAGIC if force else 0.0), name="disarm"
        )
        await self.hub.wait_heartbeat_where(lambda hb: not hb.armed, 1.5)

    async def set_mode(self, mode: FlightMode) -> None:
        ap = self.autopilot
        name = f"set mode {mode.value}"
        try:
            p = set_mode_params(ap, mode, armed=self.snapshot.status.armed)
        except ValueError as exc:
            raise CommandDenied(name, 3, str(exc)) from None
        if ap is Autopilot.ARDUPILOT and mode is FlightMode.OFFBOARD:
            await self._ensure_normalized_thrust(name)
        await self.command_long(MAV_CMD_DO_SET_MODE, (p.base_mode, p.p2, p.p3), name=name)
        ok = await self.hub.wait_heartbeat_where(lambda hb: hb.custom_mode == p.expected_custom_mode, 1.5)
        if not ok:
            log.warning("%s accepted but the heartbeat still shows %s", name, self.hub.mode_text())

    async def _ensure_normalized_thrust(self, name: str) -> None:
        """ArduPilot reads thrust as a climb rate unless GUID_OPTIONS bit 3 is set: make sure."""
        value = self.hub.params.get("GUID_OPTIONS")
        if value is None:
            value = await self.get_param("GUID_OPTIONS", timeout_s=2.0)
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

    async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
        """Read one parameter (PARAM_REQUEST_READ, retried); None if no answer."""
        hub = self.hub
        hub.params.pop(name, None)
        tries = 3
        for _ in range(tries):
            self._send(
                self.codec.mav.param_request_read_encode(
                    self.target_system, self.target_component, name.encode("ascii"), -1
                )
            )
            value = await hub.wait_param(name, False, timeout_s / tries)
            if value is not None:
                return value
        return None

    async def set_param(self, name: str, value: float, timeout_s: float = 2.0) -> float | None:
        """Write one parameter (PARAM_SET, retried until PARAM_VALUE echoes); the echoed value."""
        if name not in self.hub.param_types:
            # its type decides the wire form (PX4 sends integers bytewise): read it first
            await self.get_param(name, timeout_s=timeout_s / 2)
        hub = self.hub
        tries = 3
        ptype = hub.param_types.get(name, MAV_PARAM_TYPE_REAL32)
        wire = encode_param(value, ptype, hub.params_bytewise)
        for _ in range(tries):
            hub.params.pop(name, None)
            self._send(
                self.codec.mav.param_set_encode(
                    self.target_system, self.target_component, name.encode("ascii"), wire, ptype
                )
            )
            got = await hub.wait_param(name, False, timeout_s / tries)
            if got is not None:
                return got
        return None

    async def setup_vehicle_signing(self, key: bytes | None = None, *, remove: bool = False) -> None:
        """Hand the signing key to the vehicle (SETUP_SIGNING; MAVProxy's ``signing setup``).

        Send it only over a link you trust (USB, a wired or a loopback link): the key
        travels in the clear. ``remove`` sends the all-zero key, which switches signing
        off on the vehicle (``signing remove``). The vehicle does not acknowledge it:
        check that its messages come signed afterwards (``link_status``).
        """
        k = bytes(32) if remove else (key if key is not None else self.signing_key)
        if k is None or len(k) != 32:
            raise LinkError("setup_vehicle_signing needs a 32-byte key (open the link with signing_key=...)")
        self._send(self.codec.mav.setup_signing_encode(self.target_system, self.target_component, list(k),
                                                       0 if remove else signing_timestamp()))

    async def request_message_interval(self, message_id: int, rate_hz: float) -> CommandResult:
        """SET_MESSAGE_INTERVAL for one message (waits for the ACK)."""
        return await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (float(message_id), 1e6 / rate_hz))

    # -- setpoints -----------------------------------------------------------------

    def send_attitude_target_nowait(self, target: AttitudeTarget, *,
                                    answers_t_s: float | None = None) -> float | None:
        """One SET_ATTITUDE_TARGET; ``time_boot_ms`` is the vehicle time of the state it
        answers when given (the bundled SITL's lockstep echo; logs on the vehicle clock),
        else the link's own clock."""
        q, thrust = check_target(target)
        t_ms = (int(round(answers_t_s * 1000.0)) & 0xFFFFFFFF if answers_t_s is not None
                and math.isfinite(answers_t_s) and answers_t_s >= 0.0 else self._time_boot_ms())
        if answers_t_s is not None and not answers_t_s - HEARTBEAT_VEHICLE_S < self._hb_vehicle_t <= answers_t_s:
            # a heartbeat at least every HEARTBEAT_VEHICLE_S of the vehicle's own time: a SITL
            # faster than real time counts its GCS failsafe on that clock
            self._hb_vehicle_t = answers_t_s
            self._send_heartbeat()
        return self._send_bytes(self.codec.pack_set_attitude_target(
            t_ms, self.target_system, self.target_component, ATTITUDE_TARGET_IGNORE_BODY_RATES, q, thrust))

    async def stop_setpoints(self) -> None:
        """Nothing to stop: this backend sends only what the caller sends."""

    async def send_named_values(self, t_s: float, values: dict[str, float]) -> None:
        t_ms = int(max(0.0, t_s) * 1000) & 0xFFFFFFFF
        for key, value in values.items():
            v = float(value)
            if not math.isfinite(v):
                continue
            self._send(self.codec.mav.named_value_float_encode(t_ms, key[:10].encode("ascii", "replace"), v))

    # -- any message (the onboard-log download, hexdob_gcs.logdl) ---------------------

    def send_message(self, msg: Any) -> float:
        """Pack and send one message built with ``self.codec.mav.<name>_encode(...)``; the
        monotonic time (s) it was handed to the transport."""
        return self._send(msg)
