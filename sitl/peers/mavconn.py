"""A small asyncio MAVLink connection for the peer launchers (TCP client or UDP listener).

The app's codec (:class:`hexdob_gcs.link.codec.MavCodec`, pymavlink's generated object,
sans-IO) parses bytes and packs messages; TCP moves them on an asyncio protocol, UDP on
the app's :class:`~hexdob_gcs.link.transport.DatagramEndpoint`; URLs are read by the
app's parser. Every wait is on a message with a deadline. The launchers use their own
connection, never the app's vehicle link (a peer must come up without the app's
link logic in the way).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any

from hexdob_gcs.link.base import UnsupportedUrl
from hexdob_gcs.link.codec import MavCodec
from hexdob_gcs.link.transport import DatagramEndpoint
from hexdob_gcs.link.urls import Transport, parse_url

Listener = Callable[[Any], None]
Pred = Callable[[Any], bool]


class MavConnClosed(ConnectionError):
    """The peer closed the connection (or it was never open)."""


class _Writer:
    """File-like object the ``MAVLink`` packer writes each packed message to."""

    def __init__(self, conn: MavConn) -> None:
        self.conn = conn

    def write(self, data: bytes) -> None:
        self.conn._write(data)


class MavConn(asyncio.Protocol):
    """One MAVLink 2 connection.

    Use :meth:`tcp`, :meth:`udp_listen`, :meth:`udp_connect` or :meth:`open_url`; send with
    ``conn.mav.<message>_send(...)`` (pymavlink's generated senders); read with
    :meth:`add_listener`, :meth:`wait` and :attr:`latest`.
    """

    def __init__(self, src_system: int, src_component: int) -> None:
        self.codec = MavCodec(src_system, src_component)
        self.mav: Any = self.codec.mav
        self.mav.file = _Writer(self)  # the generated *_send methods write here
        self.latest: dict[str, Any] = {}
        self.n_rx = 0
        self._listeners: list[Listener] = []
        self._waiters: list[tuple[Pred, asyncio.Future[Any]]] = []
        self._transport: asyncio.BaseTransport | None = None  # TCP
        self._udp: DatagramEndpoint | None = None
        self._fixed_peer = False
        self.closed = asyncio.Event()

    # ------------------------------------------------------------------ open / close

    @classmethod
    async def tcp(cls, host: str, port: int, *, src_system: int, src_component: int) -> MavConn:
        """Connect to a TCP server (ArduPilot's SERIALn); raises ``OSError`` when refused."""
        loop = asyncio.get_running_loop()
        conn = cls(src_system, src_component)
        await loop.create_connection(lambda: conn, host, port)
        return conn

    @classmethod
    async def udp_listen(cls, host: str, port: int, *, src_system: int, src_component: int) -> MavConn:
        """Bind a UDP port and take whatever MAVLink arrives (replies go to the last sender)."""
        conn = cls(src_system, src_component)
        await conn._open_udp((host, port), None)
        return conn

    @classmethod
    async def udp_connect(cls, host: str, port: int, *, src_system: int, src_component: int) -> MavConn:
        """Send to a UDP server (pymavlink's ``udpout``): the peer answers to our ephemeral port."""
        conn = cls(src_system, src_component)
        conn._fixed_peer = True
        await conn._open_udp((host, 0), (host, port))
        return conn

    async def _open_udp(self, local: tuple[str, int], peer: tuple[str, int] | None) -> None:
        self._udp = DatagramEndpoint(self._datagram, peer, "launcher link")
        await self._udp.open(local)

    @classmethod
    async def open_url(cls, url: str, *, src_system: int, src_component: int) -> MavConn:
        """``tcp:H:P``, ``udpin:H:P`` or ``udpout:H:P`` (pymavlink spellings; ``//`` forms too)."""
        forms = "expected tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT"
        try:
            u = parse_url(url)
        except UnsupportedUrl as exc:
            raise ValueError(f"bad MAVLink URL {url!r}: {exc.reason}; {forms}") from None
        if u.transport is Transport.TCP:
            return await cls.tcp(u.host, u.port, src_system=src_system, src_component=src_component)
        if u.transport is Transport.UDP_IN:
            return await cls.udp_listen(u.host, u.port, src_system=src_system, src_component=src_component)
        if u.transport is Transport.UDP_OUT:
            return await cls.udp_connect(u.host, u.port, src_system=src_system, src_component=src_component)
        raise ValueError(f"bad MAVLink URL {url!r}: scheme {u.transport.value!r} is not tcp, udpin or udpout")

    def close(self) -> None:
        """Close the transport (idempotent); pending waits fail with :class:`MavConnClosed`."""
        if self._transport is not None:
            self._transport.close()
        if self._udp is not None:
            self._udp.close()
        self._finish()

    def _finish(self) -> None:
        self.closed.set()
        for _, fut in self._waiters:
            if not fut.done():
                fut.set_exception(MavConnClosed("connection closed"))
        self._waiters.clear()

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port) of a UDP connection (None for TCP)."""
        return self._udp.local_address if self._udp is not None else None

    @property
    def is_open(self) -> bool:
        return (self._transport is not None or self._udp is not None) and not self.closed.is_set()

    # ------------------------------------------------------------------ protocol callbacks

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport

    def connection_lost(self, exc: Exception | None) -> None:
        self._finish()

    def data_received(self, data: bytes) -> None:
        self._feed(data, datagram=False)

    def _datagram(self, data: bytes, addr: Any) -> None:
        if not self._fixed_peer and self._udp is not None:
            self._udp.peer = (str(addr[0]), int(addr[1]))  # replies go to the last sender
        self._feed(data, datagram=True)

    def _feed(self, data: bytes, *, datagram: bool) -> None:
        try:
            msgs = self.codec.feed(data, datagram=datagram)
        except Exception:  # a corrupt frame: robust parsing drops most; never kill the link
            return
        for m in msgs:
            self.n_rx += 1
            self.latest[m.get_type()] = m
            for cb in list(self._listeners):
                cb(m)
            if self._waiters:
                keep = []
                for pred, fut in self._waiters:
                    if fut.done():
                        continue
                    try:
                        hit = pred(m)
                    except Exception as exc:  # a bad predicate must not stall the link
                        fut.set_exception(exc)
                        continue
                    if hit:
                        fut.set_result(m)
                    else:
                        keep.append((pred, fut))
                self._waiters = keep

    def _write(self, data: bytes) -> None:
        if self.closed.is_set():
            raise MavConnClosed("connection closed")
        if self._udp is not None:
            if self._udp.transport is None:
                raise MavConnClosed("connection closed")
            self._udp.send(data)  # dropped while no peer has spoken (udp_listen)
            return
        t = self._transport
        if t is None:
            raise MavConnClosed("connection closed")
        assert isinstance(t, asyncio.WriteTransport)
        t.write(data)

    # ------------------------------------------------------------------ reading

    def add_listener(self, cb: Listener) -> Callable[[], None]:
        """Call ``cb(msg)`` for every message; returns a function that removes it."""
        self._listeners.append(cb)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._listeners.remove(cb)

        return remove

    async def wait(self, pred: Pred, timeout_s: float) -> Any:
        """The next message for which ``pred(msg)`` is true; ``TimeoutError`` after ``timeout_s``."""
        if self.closed.is_set():
            raise MavConnClosed("connection closed")
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._waiters.append((pred, fut))
        try:
            return await asyncio.wait_for(fut, timeout_s)
        finally:
            if not fut.done():
                fut.cancel()

    async def wait_type(self, kind: str, timeout_s: float, cond: Pred = lambda m: True) -> Any:
        """The next message of type ``kind`` (e.g. ``"HEARTBEAT"``) satisfying ``cond``."""
        return await self.wait(lambda m: m.get_type() == kind and cond(m), timeout_s)
