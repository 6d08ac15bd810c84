"""MAVLink transport of the SITL: pymavlink's generated codec, sans-IO, over asyncio UDP.

- :class:`MavCodec` wraps pymavlink's ``MAVLink`` object (ArduPilotMega dialect, a
  superset of common) as a pure encoder/decoder: bytes in → messages out, message in →
  bytes out. It never touches a socket, so one codec per link keeps per-link sequence
  numbers, and malformed input is counted instead of raised.
- :class:`UdpLink` is an ``asyncio.DatagramProtocol`` carrying one codec. ``udpout:H:P``
  sends to a fixed peer from an ephemeral local port (PX4 SITL's layout: MAVSDK listens
  on the peer port); ``udpin:H:P`` binds ``H:P`` and learns the peer from the first packet
  it receives (until then it has nobody to talk to and drops what it would send); a
  different sender takes over once the peer has been silent for 3 s.
- :func:`parse_url` accepts pymavlink-style ``udpin:H:P`` / ``udpout:H:P`` (and the
  ``udpin://H:P`` / ``udpout://H:P`` MAVSDK spelling, ``udp:`` = ``udpin:``).

The system is 1, component 1 (MAV_COMP_ID_AUTOPILOT1), MAVLink 2.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

LOG = logging.getLogger("sitl.mavlink")

SYSTEM_ID = 1
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: MAVSDK finds no autopilot on another id
PEER_SILENT_S = 3.0  # udpin: after this long without a packet from the peer, a new sender takes over

MavMessage = Any  # pymavlink.dialects.v20.ardupilotmega.MAVLink_message (untyped library)


class LinkError(RuntimeError):
    """A link could not be opened (bad URL, port in use): the message says which and why."""


@dataclass(frozen=True, slots=True)
class LinkUrl:
    """A parsed link address: ``mode`` is ``"udpin"`` (bind, learn peer) or ``"udpout"``."""

    mode: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_url(url: str, what: str = "--api") -> LinkUrl:
    """Parse ``udpin:H:P`` / ``udpout:H:P`` (also ``udpin://H:P``, ``udp:H:P`` = udpin).

    Raises
    ------
    LinkError
        naming the option, the bad value and the accepted forms.
    """
    text = url.strip()
    forms = "udpin:HOST:PORT or udpout:HOST:PORT (e.g. udpout:127.0.0.1:14540)"
    scheme, sep, rest = text.partition(":")
    if not sep:
        raise LinkError(f"{what} {url!r}: not a link address; use {forms}")
    rest = rest.removeprefix("//")
    scheme = {"udp": "udpin"}.get(scheme.lower(), scheme.lower())
    if scheme not in ("udpin", "udpout"):
        raise LinkError(f"{what} {url!r}: unsupported scheme {scheme!r}; use {forms}")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise LinkError(f"{what} {url!r}: missing HOST:PORT; use {forms}")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkError(f"{what} {url!r}: port {port_text!r} is not a number; use {forms}") from None
    if not 0 <= port <= 65535 or (scheme == "udpout" and port == 0):
        raise LinkError(f"{what} {url!r}: port {port} out of range (1..65535); use {forms}")
    return LinkUrl(scheme, host, port)


@dataclass
class CodecStats:
    """Counters of one codec (malformed input is counted, never raised)."""

    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad: int = 0  # bad prefix, CRC, length, unknown message id with bad payload
    rx_unsigned: int = 0  # signing on: dropped for carrying no signature
    rx_bad_signature: int = 0  # signing on: dropped for a wrong signature or a replayed timestamp
    tx_messages: int = 0


class MavCodec:
    """pymavlink's generated MAVLink 2 object used only as an encoder/decoder.

    Parameters
    ----------
    system_id, component_id : int
        Identity stamped on every packet this codec encodes.
    signing_key : bytes, optional
        MAVLink 2 signing (32 bytes, ``hexdob_gcs.link.signing.load_signing_key``): every
        packet is signed, and only correctly signed messages are decoded; unsigned ones,
        wrongly signed ones and replays are dropped and counted, never acted on.
    """

    def __init__(self, system_id: int = SYSTEM_ID, component_id: int = COMPONENT_ID,
                 signing_key: bytes | None = None) -> None:
        self.mav: Any = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.stats = CodecStats()
        if signing_key is not None:
            from hexdob_gcs.link.signing import enable_signing

            enable_signing(self.mav, signing_key, link_id=0)

    def decode(self, data: bytes) -> list[MavMessage]:
        """Messages in one datagram; bad bytes are counted and dropped, never raised."""
        self.stats.rx_datagrams += 1
        out: list[MavMessage] = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # the generated parser can raise on pathological input
            msgs = []
            self.stats.rx_bad += 1
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                if "signature" in str(getattr(m, "reason", "")).lower():
                    bad = int(self.mav.signing.badsig_count)
                    if bad > self.stats.rx_bad_signature:
                        self.stats.rx_bad_signature = bad
                    else:
                        self.stats.rx_unsigned += 1
                    continue
                self.stats.rx_bad += 1
            else:
                out.append(m)
        # a datagram is self-contained: never let a torn frame swallow the next one
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        self.stats.rx_messages += len(out)
        return out

    def encode(self, msg: MavMessage) -> bytes:
        """Pack one message (MAVLink 2) with this codec's sequence number."""
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.tx_messages += 1
        return buf

    @property
    def builder(self) -> Any:
        """The pymavlink object, for its ``*_encode`` message constructors."""
        return self.mav


DATAGRAM_MAX_BYTES = 1200
"""Largest coalesced telemetry datagram (B): under a 1500-byte Ethernet MTU with IP/UDP
headers, as PX4's and ArduPilot's UDP links keep theirs."""


@dataclass
class LinkStats:
    """Transport counters of one link."""

    tx_datagrams: int = 0
    tx_dropped_no_peer: int = 0
    tx_errors: int = 0
    peers_seen: set[tuple[str, int]] = field(default_factory=set)


class UdpLink(asyncio.DatagramProtocol):
    """One MAVLink UDP link (``api`` or ``gcs``) of the SITL.

    ``on_message(link, msg)`` is called for every decoded message, synchronously in the
    event loop's datagram callback (so a lockstep step happens before the next datagram).
    """

    def __init__(self, name: str, url: LinkUrl,
                 on_message: Callable[[UdpLink, MavMessage], None], signing_key: bytes | None = None) -> None:
        self.name = name
        self.url = url
        self.codec = MavCodec(signing_key=signing_key)
        self.stats = LinkStats()
        self._on_message = on_message
        self.transport: asyncio.DatagramTransport | None = None
        self.peer: tuple[str, int] | None = (url.host, url.port) if url.mode == "udpout" else None
        self.local: tuple[str, int] | None = None
        self._peer_rx_mono_s = 0.0

    # asyncio callbacks
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        sock = transport.get_extra_info("sockname")
        self.local = (str(sock[0]), int(sock[1]))

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        source = (str(addr[0]), int(addr[1]))
        now = time.monotonic()
        # learn the peer from its first packet; follow a new one only once the old peer
        # has been silent for PEER_SILENT_S (a restarted client gets a new port)
        if self.url.mode == "udpin" and source != self.peer and (
                self.peer is None or now - self._peer_rx_mono_s > PEER_SILENT_S):
            LOG.info("%s link: peer %s:%d learned from its packet", self.name, *source)
            self.peer = source
        if source == self.peer:
            self._peer_rx_mono_s = now
        self.stats.peers_seen.add(source)
        for msg in self.codec.decode(data):
            try:
                self._on_message(self, msg)
            except Exception:  # a handler bug must not kill the link or the plant
                LOG.exception("%s link: error handling %s", self.name, msg.get_type())

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable when nobody listens yet on a udpout peer: expected, counted
        self.stats.tx_errors += 1

    # sending
    def send(self, msg: MavMessage) -> None:
        """Encode and send; dropped (and counted) while the peer is unknown."""
        if self.transport is None or self.peer is None:
            self.stats.tx_dropped_no_peer += 1
            return
        try:
            self.transport.sendto(self.codec.encode(msg), self.peer)
            self.stats.tx_datagrams += 1
        except OSError:
            self.stats.tx_errors += 1

    def send_many(self, msgs: list[MavMessage]) -> None:
        """Encode and send several messages in as few datagrams as fit
        :data:`DATAGRAM_MAX_BYTES` (whole frames each), as ArduPilot's and PX4's own
        links coalesce what one loop iteration wrote: one wake-up of the reader per burst."""
        if self.transport is None or self.peer is None:
            self.stats.tx_dropped_no_peer += len(msgs)
            return
        chunk = b""
        for msg in msgs:
            frame = self.codec.encode(msg)
            if chunk and len(chunk) + len(frame) > DATAGRAM_MAX_BYTES:
                self._sendto(chunk)
                chunk = b""
            chunk += frame
        if chunk:
            self._sendto(chunk)

    def _sendto(self, data: bytes) -> None:
        assert self.transport is not None
        try:
            self.transport.sendto(data, self.peer)
            self.stats.tx_datagrams += 1
        except OSError:
            self.stats.tx_errors += 1

    @property
    def has_peer(self) -> bool:
        return self.peer is not None

    def address_for_clients(self) -> str:
        """Where a client goes: the peer it must listen on (udpout) or our bound port (udpin)."""
        if self.url.mode == "udpout":
            return f"{self.url.host}:{self.url.port}"
        assert self.local is not None
        return f"{self.local[0]}:{self.local[1]}"

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


async def open_udp_link(name: str, url: LinkUrl, what: str,
                        on_message: Callable[[UdpLink, MavMessage], None],
                        signing_key: bytes | None = None) -> UdpLink:
    """Bind the socket of a link; raise :class:`LinkError` (port in use ...) with the fix."""
    loop = asyncio.get_running_loop()
    link = UdpLink(name, url, on_message, signing_key)
    try:
        if url.mode == "udpin":
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((url.host, url.port))  # no SO_REUSEADDR: a taken port must be reported
            except OSError:
                sock.close()
                raise
            await loop.create_datagram_endpoint(lambda: link, sock=sock)
        else:
            await loop.create_datagram_endpoint(lambda: link, local_addr=("0.0.0.0" if url.host not in (
                "127.0.0.1", "localhost") else "127.0.0.1", 0))
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise LinkError(
                f"{what} {url}: UDP port {url.port} on {url.host} is already in use (another SITL, "
                f"PX4 or MAVLink program?); stop it or choose another port") from None
        if exc.errno in (errno.EADDRNOTAVAIL, errno.EACCES):
            raise LinkError(f"{what} {url}: cannot bind {url.host}:{url.port} ({exc.strerror})") from None
        raise LinkError(f"{what} {url}: {exc.strerror or exc}") from None
    return link
