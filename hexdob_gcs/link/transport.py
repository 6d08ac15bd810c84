"""The one asyncio UDP datagram endpoint: every MAVLink mover of the project sends and
receives its datagrams through :class:`DatagramEndpoint` (and listens for TCP clients
through :class:`TcpListener`).

Its users are the app's pymavlink link (:mod:`hexdob_gcs.link.pymavlink_link`), the fault
proxy's UDP sides (:mod:`hexdob_gcs.proxy.transport`), the bundled SITL's links
(:mod:`sitl.mavlink_face`) and the peer launchers' connection (:mod:`sitl.peers.mavconn`).
What they share lives here: binding the socket where the URL says, handing every datagram
on with its sender, sending to one peer, counting what could not be sent.

Whom to answer is the user's choice, because each has a real reason of its own: a
``udpout`` URL fixes the peer; on ``udpin`` the app follows the address its vehicle last
spoke from, the proxy the sender of a CRC-valid frame, the SITL a new sender only after
the old one has been silent for a while, the launchers whoever spoke last. The user sets
:attr:`DatagramEndpoint.peer`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from collections.abc import Awaitable, Callable
from typing import Any

from hexdob_gcs.link.urls import LinkUrl, Transport

log = logging.getLogger(__name__)

Address = Any  # (host, port), or the 4-tuple of an IPv6 socket, as asyncio gives it
OnDatagram = Callable[[bytes, Address], None]


def is_loopback(host: str) -> bool:
    """True for a loopback host (``127.x.y.z``, ``localhost``, ``::1``)."""
    return host.startswith("127.") or host in ("localhost", "::1")


def bind_address(url: LinkUrl) -> tuple[str, int]:
    """Where a UDP endpoint for ``url`` binds: ``udpin`` its own ``host:port``; ``udpout`` an
    ephemeral port, on loopback when the peer is on loopback (nothing else can reach it),
    on every interface otherwise."""
    if url.transport is Transport.UDP_IN:
        return (url.host, url.port)
    return ("127.0.0.1" if is_loopback(url.host) else "0.0.0.0", 0)


class DatagramEndpoint(asyncio.DatagramProtocol):
    """One bound UDP socket: every datagram goes to ``on_datagram(data, addr)`` (in the
    event loop's callback, so the user sees it before the next one), :meth:`send` goes to
    :attr:`peer`.

    Parameters
    ----------
    on_datagram
        Called with the bytes and the sender's address of each datagram.
    peer
        Whom :meth:`send` sends to (a fixed ``udpout`` peer), or None until the user sets it.
    name
        For log lines (e.g. ``"api link"``, ``"vehicle side"``).
    """

    def __init__(self, on_datagram: OnDatagram, peer: Address | None = None, name: str = "udp",
                 url: LinkUrl | None = None) -> None:
        self.on_datagram = on_datagram
        self.peer: Address | None = peer
        self.name = name
        self.url = url
        self.last_addr: Address | None = None  # the sender of the latest datagram
        self.transport: asyncio.DatagramTransport | None = None
        self.tx_datagrams = 0
        self.tx_dropped_no_peer = 0
        self.tx_errors = 0  # sendto failures and ICMP errors (port unreachable ...)

    @classmethod
    def for_url(cls, url: LinkUrl, on_datagram: OnDatagram, name: str = "udp") -> DatagramEndpoint:
        """An endpoint (not yet open) for a ``udpin``/``udpout`` URL: the ``udpout`` peer set,
        :meth:`open` binding at :func:`bind_address`."""
        if url.transport not in (Transport.UDP_IN, Transport.UDP_OUT):
            raise ValueError(f"{url} is not a UDP URL")
        return cls(on_datagram, None if url.transport is Transport.UDP_IN else (url.host, url.port), name, url)

    @property
    def learns_peer(self) -> bool:
        """A ``udpin`` endpoint: its user picks the peer from what arrives."""
        return self.url is not None and self.url.transport is Transport.UDP_IN

    async def open(self, local_addr: tuple[str, int] | None = None, *, rcvbuf_bytes: int | None = None) -> None:
        """Bind ``local_addr`` (default: :func:`bind_address` of the URL); no address reuse: a
        taken port raises ``OSError`` (EADDRINUSE).

        ``rcvbuf_bytes`` asks for a receive buffer this large (capped by the kernel's
        ``net.core.rmem_max``), room for bursts while the event loop is busy elsewhere.
        """
        if local_addr is None:
            if self.url is None:
                raise ValueError("open() needs local_addr for an endpoint made without a URL")
            local_addr = bind_address(self.url)
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=local_addr)
        if rcvbuf_bytes is not None and self.transport is not None:
            sock = self.transport.get_extra_info("socket")
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)

    # asyncio callbacks
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.last_addr = addr
        self.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while nobody listens yet on the peer's port: expected, counted
        self.tx_errors += 1
        log.debug("%s: %s", self.name, exc)

    # sending
    @property
    def can_send(self) -> bool:
        """Open and with a peer to send to."""
        return self.transport is not None and self.peer is not None

    def send(self, data: bytes) -> str | None:
        """Send one datagram to :attr:`peer`: None when sent, else why not (``"no_peer"``
        while there is nobody to talk to, ``"send_error"``); both are counted."""
        tr, peer = self.transport, self.peer
        if tr is None or peer is None:
            self.tx_dropped_no_peer += 1
            return "no_peer"
        try:
            tr.sendto(data, peer)
        except OSError as exc:
            self.tx_errors += 1
            log.debug("%s: sendto %s: %s", self.name, peer, exc)
            return "send_error"
        self.tx_datagrams += 1
        return None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port), None before :meth:`open` and after :meth:`close`."""
        if self.transport is None:
            return None
        addr = self.transport.get_extra_info("sockname")
        return (str(addr[0]), int(addr[1]))

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self.transport is not None:
            self.transport.close()
            self.transport = None


async def open_udp(url: LinkUrl, on_datagram: OnDatagram, *, name: str = "udp",
                   rcvbuf_bytes: int | None = None) -> DatagramEndpoint:
    """:meth:`DatagramEndpoint.for_url`, opened. Raises ``OSError`` (the user words it)."""
    ep = DatagramEndpoint.for_url(url, on_datagram, name)
    await ep.open(rcvbuf_bytes=rcvbuf_bytes)
    return ep


OnClient = Callable[[asyncio.StreamReader, asyncio.StreamWriter], Awaitable[None] | None]


class TcpListener:
    """A listening TCP socket (``tcpin:``): :meth:`start` binds, each client goes to
    ``on_client(reader, writer)``; what a second client means is the user's (the app's
    link serves the first only, the proxy lets a new one replace the old)."""

    def __init__(self, server: asyncio.Server) -> None:
        self._server: asyncio.Server | None = server

    @classmethod
    async def start(cls, on_client: OnClient, host: str, port: int) -> TcpListener:
        """Listen on ``host:port``; ``OSError`` when it cannot (the user words it)."""
        return cls(await asyncio.start_server(on_client, host, port))

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port), None once closed."""
        if self._server is not None and self._server.sockets:
            addr = self._server.sockets[0].getsockname()
            return (str(addr[0]), int(addr[1]))
        return None

    async def close(self) -> None:
        """Stop listening (idempotent; connected clients are their user's to close)."""
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await self._server.wait_closed()
            self._server = None
