"""MAVLink links of the SITL: the app's codec over the app's datagram endpoint.

- :func:`parse_link_url` takes the app's URL spellings (:func:`hexdob_gcs.link.urls.parse_url`)
  limited to UDP: ``udpin:H:P`` / ``udp:H:P`` binds ``H:P``, ``udpout:H:P`` sends to a
  fixed peer (also ``udpin://H:P`` / ``udpout://H:P``, the MAVSDK spelling); a bad one is
  a :class:`~hexdob_gcs.link.base.LinkError` naming the option, the value and the forms.
- :class:`UdpLink` carries one :class:`~hexdob_gcs.link.codec.MavCodec` (pymavlink's
  generated codec, sans-IO: one per link keeps per-link sequence numbers; malformed input
  is counted, never raised) over one :class:`~hexdob_gcs.link.transport.DatagramEndpoint`.
  ``udpout:H:P`` sends from an ephemeral local port (PX4 SITL's layout: MAVSDK listens
  on the peer port); ``udpin:H:P`` learns the peer from the first packet it receives
  (until then it has nobody to talk to and drops what it would send); a different sender
  takes over once the peer has been silent for 3 s.

The system is 1, component 1 (MAV_COMP_ID_AUTOPILOT1), MAVLink 2.
"""

from __future__ import annotations

import errno
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hexdob_gcs.link.base import LinkError, UnsupportedUrl
from hexdob_gcs.link.codec import MavCodec
from hexdob_gcs.link.transport import Address, DatagramEndpoint
from hexdob_gcs.link.urls import LinkUrl, Transport, parse_url

LOG = logging.getLogger("sitl.mavlink")

SYSTEM_ID = 1
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: MAVSDK finds no autopilot on another id
PEER_SILENT_S = 3.0  # udpin: after this long without a packet from the peer, a new sender takes over

MavMessage = Any  # pymavlink.dialects.v20.ardupilotmega.MAVLink_message (untyped library)

URL_FORMS = "udpin:HOST:PORT or udpout:HOST:PORT (e.g. udpout:127.0.0.1:14540)"


def parse_link_url(url: str, what: str = "--api") -> LinkUrl:
    """Parse a UDP link address of the SITL (``udpin:H:P``, ``udp:H:P``, ``udpout:H:P``, or
    their ``scheme://H:P`` spellings) with the app's parser.

    Raises
    ------
    LinkError
        naming the option, the bad value, why, and the accepted forms.
    """
    try:
        parsed = parse_url(url)
    except UnsupportedUrl as exc:
        raise LinkError(f"{what} {url!r}: {exc.reason}; use {URL_FORMS}") from None
    if parsed.transport not in (Transport.UDP_IN, Transport.UDP_OUT):
        raise LinkError(f"{what} {url!r}: unsupported scheme {parsed.transport.value!r}; use {URL_FORMS}")
    return parsed


def client_url_for(url: LinkUrl, address: str) -> str:
    """The pymavlink URL a client uses for a link of ours at ``address`` (``H:P``): we send
    to a fixed peer -> the client listens there; we listen -> the client sends to us."""
    return f"{'udpin' if url.transport is Transport.UDP_OUT else 'udpout'}:{address}"


DATAGRAM_MAX_BYTES = 1200
"""Largest coalesced telemetry datagram (B): under a 1500-byte Ethernet MTU with IP/UDP
headers, as PX4's and ArduPilot's UDP links keep theirs."""


@dataclass
class LinkStats:
    """Counters of one link the codec and the endpoint do not keep."""

    rx_datagrams: int = 0
    rx_parse_errors: int = 0  # the generated parser raised on pathological input
    peers_seen: set[tuple[str, int]] = field(default_factory=set)


class UdpLink:
    """One MAVLink UDP link (``api`` or ``gcs``) of the SITL.

    ``on_message(link, msg)`` is called for every decoded message, synchronously in the
    event loop's datagram callback (so a lockstep step happens before the next datagram).
    """

    def __init__(self, name: str, url: LinkUrl,
                 on_message: Callable[[UdpLink, MavMessage], None], signing_key: bytes | None = None) -> None:
        self.name = name
        self.url = url
        self.codec = MavCodec(SYSTEM_ID, COMPONENT_ID, signing_key=signing_key)
        self.stats = LinkStats()
        self._on_message = on_message
        self.endpoint = DatagramEndpoint.for_url(url, self._datagram, f"{name} link")
        self.local: tuple[str, int] | None = None
        self._peer_rx_mono_s = 0.0

    @property
    def peer(self) -> Address | None:
        """Whom we send to: the fixed ``udpout`` peer, or the ``udpin`` sender we follow."""
        return self.endpoint.peer

    async def open(self) -> None:
        """Bind the socket (``OSError`` when it cannot be)."""
        await self.endpoint.open()
        self.local = self.endpoint.local_address

    def _datagram(self, data: bytes, addr: Address) -> None:
        source = (str(addr[0]), int(addr[1]))
        now = time.monotonic()
        ep = self.endpoint
        # learn the peer from its first packet; follow a new one only once the old peer
        # has been silent for PEER_SILENT_S (a restarted client gets a new port)
        if ep.learns_peer and source != ep.peer and (
                ep.peer is None or now - self._peer_rx_mono_s > PEER_SILENT_S):
            LOG.info("%s link: peer %s:%d learned from its packet", self.name, *source)
            ep.peer = source
        if source == ep.peer:
            self._peer_rx_mono_s = now
        self.stats.peers_seen.add(source)
        self.stats.rx_datagrams += 1
        try:
            msgs = self.codec.feed(data, datagram=True)
        except Exception:  # the generated parser can raise on pathological input
            self.stats.rx_parse_errors += 1
            return
        for msg in msgs:
            try:
                self._on_message(self, msg)
            except Exception:  # a handler bug must not kill the link or the plant
                LOG.exception("%s link: error handling %s", self.name, msg.get_type())

    @property
    def rx_bad(self) -> int:
        """Datagram contents rejected as malformed: bad CRC or length, bytes before a start
        byte (one per run), and datagrams the parser raised on. Signing rejects are apart."""
        cs = self.codec.stats
        return cs.bad_packets + cs.garbage_runs + self.stats.rx_parse_errors

    # sending
    def send(self, msg: MavMessage) -> None:
        """Encode and send; dropped (and counted) while the peer is unknown."""
        if not self.endpoint.can_send:
            self.endpoint.tx_dropped_no_peer += 1
            return
        self.endpoint.send(self.codec.pack(msg))

    def send_many(self, msgs: list[MavMessage]) -> None:
        """Encode and send several messages in as few datagrams as fit
        :data:`DATAGRAM_MAX_BYTES` (whole frames each), as ArduPilot's and PX4's own
        links coalesce what one loop iteration wrote: one wake-up of the reader per burst."""
        ep = self.endpoint
        if not ep.can_send:
            ep.tx_dropped_no_peer += len(msgs)
            return
        chunk = b""
        for msg in msgs:
            frame = self.codec.pack(msg)
            if chunk and len(chunk) + len(frame) > DATAGRAM_MAX_BYTES:
                ep.send(chunk)
                chunk = b""
            chunk += frame
        if chunk:
            ep.send(chunk)

    @property
    def has_peer(self) -> bool:
        return self.endpoint.peer is not None

    def address_for_clients(self) -> str:
        """Where a client goes: the peer it must listen on (udpout) or our bound port (udpin)."""
        if self.url.transport is Transport.UDP_OUT:
            return f"{self.url.host}:{self.url.port}"
        assert self.local is not None
        return f"{self.local[0]}:{self.local[1]}"

    def close(self) -> None:
        self.endpoint.close()


async def open_udp_link(name: str, url: LinkUrl, what: str,
                        on_message: Callable[[UdpLink, MavMessage], None],
                        signing_key: bytes | None = None) -> UdpLink:
    """Bind the socket of a link; raise :class:`LinkError` (port in use ...) with the fix."""
    link = UdpLink(name, url, on_message, signing_key)
    shown = url.pymavlink()
    try:
        await link.open()
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise LinkError(
                f"{what} {shown}: UDP port {url.port} on {url.host} is already in use (another SITL, "
                f"PX4 or MAVLink program?); stop it or choose another port") from None
        if exc.errno in (errno.EADDRNOTAVAIL, errno.EACCES):
            raise LinkError(f"{what} {shown}: cannot bind {url.host}:{url.port} ({exc.strerror})") from None
        raise LinkError(f"{what} {shown}: {exc.strerror or exc}") from None
    return link
