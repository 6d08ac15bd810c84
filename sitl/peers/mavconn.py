"""A small asyncio MAVLink connection for the peer launchers (TCP client or UDP listener).

pymavlink's generated ``MAVLink`` object parses bytes and packs messages (sans-IO); an
asyncio protocol moves them. Every wait is on a message with a deadline. The launchers
use their own connection (never the app's link), so this stays independent of
``hexdob_gcs.link``.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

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


class MavConn(asyncio.Protocol, asyncio.DatagramProtocol):
    """One MAVLink 2 connection.

    Use :meth:`tcp` or :meth:`udp_listen`; send with ``conn.mav.<message>_send(...)``
    (pymavlink's generated senders); read with :meth:`add_listener`, :meth:`wait` and
    :attr:`latest`.
    """

    def __init__(self, src_system: int, src_component: int) -> None:
        self.mav: Any = mavlink2.MAVLink(_Writer(self), srcSystem=src_system, srcComponent=src_component)
        self.mav.robust_parsing = True
        self.latest: dict[str, Any] = {}
        self.n_rx = 0
        self._listeners: list[Listener] = []
        self._waiters: list[tuple[Pred, asyncio.Future[Any]]] = []
        self._transport: asyncio.BaseTransport | None = None
        self._udp_peer: tuple[str, int] | None = None
        self._is_udp = False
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
        loop = asyncio.get_running_loop()
        conn = cls(src_system, src_component)
        conn._is_udp = True
        await loop.create_datagram_endpoint(lambda: conn, local_addr=(host, port))
        return conn

    @classmethod
    async def udp_connect(cls, host: str, port: int, *, src_system: int, src_component: int) -> MavConn:
        """Send to a UDP server (pymavlink's ``udpout``): the peer answers to our ephemeral port."""
        loop = asyncio.get_running_loop()
        conn = cls(src_system, src_component)
        conn._is_udp = True
        await loop.create_datagram_endpoint(lambda: conn, local_addr=(host, 0))
        conn._udp_peer = (host, port)
        conn._fixed_peer = True
        return conn

    @classmethod
    async def open_url(cls, url: str, *, src_system: int, src_component: int) -> MavConn:
        """``tcp:H:P``, ``udpin:H:P`` or ``udpout:H:P`` (pymavlink spellings; ``//`` forms too)."""
        kind, _, rest = url.replace("://", ":").partition(":")
        host, _, port_s = rest.rpartition(":")
        try:
            port = int(port_s)
        except ValueError:
            raise ValueError(f"bad MAVLink URL {url!r}: expected tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT") from None
        host = host or "127.0.0.1"
        if kind == "tcp":
            return await cls.tcp(host, port, src_system=src_system, src_component=src_component)
        if kind == "udpin":
            return await cls.udp_listen(host, port, src_system=src_system, src_component=src_component)
        if kind == "udpout":
            return await cls.udp_connect(host, port, src_system=src_system, src_component=src_component)
        raise ValueError(f"bad MAVLink URL {url!r}: scheme {kind!r} is not tcp, udpin or udpout")

    def close(self) -> None:
        """Close the transport (idempotent); pending waits fail with :class:`MavConnClosed`."""
        if self._transport is not None:
            self._transport.close()
        self._finish()

    def _finish(self) -> None:
        self.closed.set()
        for _, fut in self._waiters:
            if not fut.done():
                fut.set_exception(MavConnClosed("connection closed"))
        self._waiters.clear()

    @property
    def is_open(self) -> bool:
        return self._transport is not None and not self.closed.is_set()

    # ------------------------------------------------------------------ protocol callbacks

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport

    def connection_lost(self, exc: Exception | None) -> None:
        self._finish()

    def data_received(self, data: bytes) -> None:
        self._feed(data)

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        if not self._fixed_peer:
            self._udp_peer = (str(addr[0]), int(addr[1]))
        self._feed(data)

    def error_received(self, exc: Exception) -> None:  # UDP: ICMP port unreachable etc.
        pass

    def _feed(self, data: bytes) -> None:
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # a corrupt frame: robust_parsing drops most; never kill the link
            return
        for m in msgs or ():
            if m.get_type() == "BAD_DATA":
                continue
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
        t = self._transport
        if t is None or self.closed.is_set():
            raise MavConnClosed("connection closed")
        if self._is_udp:  # (3.11's selector datagram transport is no asyncio.DatagramTransport)
            if self._udp_peer is not None:
                t.sendto(data, self._udp_peer)  # type: ignore[attr-defined]
        else:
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
