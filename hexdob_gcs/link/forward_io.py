"""Forward endpoints on asyncio around the sans-IO :class:`~hexdob_gcs.link.forward.ForwardRouter`.

::

    fwd = Forwarder(["udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5762"])   # bad URL: raises now
    await fwd.open()            # a port in use: LinkError naming the endpoint
    fwd.attach(link)            # the pymavlink link's raw bytes both ways
    ...
    await fwd.close(); fwd.stats()

Endpoint URLs (the app's spellings, :func:`hexdob_gcs.link.urls.parse_url`):

* ``udpout:H:P`` sends to H:P from an ephemeral port (QGroundControl listens on 14550)
  and takes what comes back to that port;
* ``udpin:H:P`` binds H:P and answers whoever last sent it a valid frame (a MAVProxy
  started with ``--master=udpout:H:P``);
* ``tcpin:H:P`` listens on H:P and serves one client at a time, a new one replacing the
  old (``mavproxy.py --master=tcp:H:P``).

Nothing here waits on an endpoint: a UDP send is one non-blocking ``sendto`` (dropped and
counted when the socket's user-space buffer holds more than :data:`SEND_BUFFER_MAX`); a
TCP write goes to the transport's buffer, dropped and counted beyond the same bound.
The vehicle's bytes are forwarded in a callback scheduled after the one that parsed them
(``loop.call_soon``), so the control loop, woken by that parse, runs first.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Sequence
from typing import Any

from hexdob_gcs.link.base import LinkError, UnsupportedUrl
from hexdob_gcs.link.forward import Endpoint, ForwardRouter
from hexdob_gcs.link.transport import DatagramEndpoint, TcpListener
from hexdob_gcs.link.urls import LinkUrl, Transport, parse_url

log = logging.getLogger(__name__)

#: Bytes an endpoint may have waiting in user space before more are dropped.
SEND_BUFFER_MAX = 256 * 1024
FORWARD_FORMS = "udpout:HOST:PORT, udpin:HOST:PORT or tcpin:HOST:PORT"


def parse_forward_url(url: str) -> LinkUrl:
    """A forward endpoint's URL; :class:`UnsupportedUrl` for a bad one or another transport."""
    u = parse_url(url)
    if u.transport not in (Transport.UDP_OUT, Transport.UDP_IN, Transport.TCP_IN):
        raise UnsupportedUrl(f"--forward {url}: a forward endpoint is {FORWARD_FORMS}",
                             f"{u.transport.value} is not a forward endpoint")
    return u


class _Side:
    """One endpoint's sockets; ``ep`` is its router entry (set by :meth:`Forwarder.open`)."""

    def __init__(self, fwd: Forwarder, url: LinkUrl) -> None:
        self.fwd = fwd
        self.url = url
        self.ep: Endpoint | None = None

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes) -> bool:
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None


class _UdpSide(_Side):
    def __init__(self, fwd: Forwarder, url: LinkUrl) -> None:
        super().__init__(fwd, url)
        self.dg = DatagramEndpoint.for_url(url, self._datagram, f"forward {url}")

    async def open(self) -> None:
        await self.dg.open()

    def _datagram(self, data: bytes, addr: Any) -> None:
        if self.ep is None:
            return
        if self.fwd.received(self.ep, data) and self.dg.learns_peer:
            self.dg.peer = addr  # udpin: answer whoever last sent a valid frame

    def send(self, data: bytes) -> bool:
        tr = self.dg.transport
        if tr is not None and tr.get_write_buffer_size() > SEND_BUFFER_MAX:  # type: ignore[attr-defined]
            return False
        return self.dg.send(data) is None

    async def close(self) -> None:
        self.dg.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self.dg.local_address


class _TcpInSide(_Side):
    def __init__(self, fwd: Forwarder, url: LinkUrl) -> None:
        super().__init__(fwd, url)
        self._server: TcpListener | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._reader: asyncio.Task[None] | None = None
        self.clients = 0

    async def open(self) -> None:
        self._server = await TcpListener.start(self._on_client, self.url.host, self.url.port)

    def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._reader is not None:
            self._reader.cancel()
        if self._writer is not None:
            self._writer.close()
        self.clients += 1
        if self.ep is not None:
            self.ep.splitter.flush()  # a new stream
        self._writer = writer
        self._reader = asyncio.create_task(self._read(reader, writer), name=f"forward {self.url}")

    async def _read(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while True:
            try:
                data = await reader.read(65536)
            except OSError:
                data = b""
            if not data:
                break
            if self.ep is not None:
                self.fwd.received(self.ep, data)
        if self._writer is writer:
            self._writer = None
        writer.close()

    def send(self, data: bytes) -> bool:
        w = self._writer
        if w is None or w.is_closing() or w.transport.get_write_buffer_size() > SEND_BUFFER_MAX:
            return False
        w.write(data)
        return True

    async def close(self) -> None:
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reader
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._server is not None:
            await self._server.close()
            self._server = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self._server.local_address if self._server is not None else None


class Forwarder:
    """Forward endpoints for one vehicle link (module docstring).

    Raises :class:`UnsupportedUrl` at once for a URL that is no forward endpoint.
    """

    def __init__(self, urls: Sequence[str]) -> None:
        self.urls = [parse_forward_url(u) for u in urls]
        self.router = ForwardRouter(self._to_vehicle)
        self.sides: list[_Side] = [
            _TcpInSide(self, u) if u.transport is Transport.TCP_IN else _UdpSide(self, u) for u in self.urls]
        self.link: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._detach: Any = None

    async def open(self) -> None:
        """Open every endpoint; :class:`LinkError` naming the first that cannot be opened
        (the others are closed again)."""
        self._loop = asyncio.get_running_loop()
        for side in self.sides:
            try:
                await side.open()
            except OSError as exc:
                await self.close()
                raise LinkError(f"cannot open forward endpoint {side.url}: {exc.strerror or exc}") from exc
            side.ep = self.router.add_endpoint(str(side.url), side.send,
                                               stream=side.url.transport is Transport.TCP_IN)

    def attach(self, link: Any) -> None:
        """Forward ``link``'s raw bytes (a link with ``set_raw_tap`` and ``send_raw``: pymavlink)."""
        if not hasattr(link, "send_raw"):
            raise LinkError(f"forwarding is not wired for the {getattr(link, 'backend', '?')} backend yet: "
                            "use --backend pymavlink with --forward")
        self.link = link
        self._loop = asyncio.get_running_loop()
        self.router.vehicle_splitter.stream = link.url.transport in (Transport.TCP, Transport.TCP_IN,
                                                                     Transport.SERIAL)
        loop = self._loop
        router = self.router

        def tap(data: bytes) -> None:  # after the parse that woke the control loop
            loop.call_soon(router.from_vehicle, data)

        self._detach = link.set_raw_tap(tap)

    def received(self, ep: Endpoint, data: bytes) -> int:
        """Bytes from an endpoint: to the router (the frames passed on)."""
        link = self.link
        if link is None:
            return 0
        self.router.hold_heartbeats_of(link.source_system if link.heartbeat_suspended else 0)
        assert self._loop is not None
        return self.router.from_endpoint(ep, data, self._loop.time())

    def _to_vehicle(self, data: bytes) -> None:
        if self.link is not None:
            self.link.send_raw(data)

    def send_own(self, data: bytes, frames: int = 1) -> None:
        """The app's own frames to every endpoint (never the vehicle)."""
        self.router.own(data, frames)

    def local_addresses(self) -> list[tuple[str, int] | None]:
        return [s.local_address for s in self.sides]

    def stats(self) -> dict[str, object]:
        return self.router.stats()

    async def close(self) -> None:
        if self._detach is not None:
            self._detach()
            self._detach = None
        for side in self.sides:
            with contextlib.suppress(Exception):
                await side.close()
