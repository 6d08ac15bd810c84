"""The fault proxy on asyncio: sockets around the sans-IO :class:`~hexdob_gcs.proxy.core.ProxyCore`.

::

    async with FaultProxy("udpin:127.0.0.1:0", sitl.client_url, "loss30", seed=1) as proxy:
        link = open_link(proxy.app_url)       # the app talks to the proxy ...
        ...                                   # ... which talks to the vehicle
        proxy.blackout(2.0)                   # both directions, starting now
        proxy.set_profile("clean")
        print(proxy.stats()["downlink"]["dropped"])

One side faces the ground station or app (``listen_url``), the other the vehicle
(``vehicle_url``); both take the app's URL spellings (:func:`hexdob_gcs.link.urls.parse_url`):

* ``udpin:H:P`` binds H:P and sends to whoever last sent it a datagram holding a CRC-valid
  MAVLink frame (garbage from a stranger does not steal the link);
* ``udpout:H:P`` sends to H:P from an ephemeral port (on loopback when H is);
* ``tcp:H:P`` connects to a TCP server (ArduPilot SITL's SERIAL ports), retrying until
  ``connect_timeout_s`` at start and reconnecting with backoff when it drops;
* ``tcpin:H:P`` listens and serves one client at a time (a new client replaces the old).

* ``pty[:BAUD]`` (app side only) opens a pseudo-terminal pair and stands for the ground
  radio's serial port: the app opens the slave device (``/dev/pts/N,BAUD``, see
  :attr:`FaultProxy.app_url`) exactly as it opens a USB telemetry radio, and the bytes
  each way are paced at BAUD with 10 bits per byte (8N1).

Real serial ports are not opened by the proxy. Everything runs in one task group owned by
the context manager; errors the user can fix come out as :class:`ProxyError` subclasses.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import re
import termios
import time
import tty
from collections import deque
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from hexdob_gcs.link.base import UnsupportedUrl
from hexdob_gcs.link.transport import DatagramEndpoint, TcpListener, bind_address
from hexdob_gcs.link.urls import DEFAULT_BAUD, LinkUrl, Transport, parse_url
from hexdob_gcs.proxy.core import BOTH, ProxyCore, Release, _directions
from hexdob_gcs.proxy.profile import FaultProfile, load_profile

log = logging.getLogger(__name__)

MAX_DATAGRAM_BYTES = 1472  # one Ethernet MTU of UDP payload; MAVLink frames are <= 280 bytes
TCP_WRITE_LIMIT_BYTES = 1 << 20  # beyond this much unsent data to a TCP peer, drop (overflow)
TCP_BACKOFF_S = (0.2, 5.0)  # first and longest wait between TCP reconnects
UDP_BUFFER_BYTES = 1 << 21  # receive buffer asked for each UDP socket
PTY_BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
PTY_BACKLOG_S = 1.0  # beyond this much unsent time on the pty's line, drop (overflow)
PTY_DEVICE = "pty"  # LinkUrl.device of a pty listen side
_PTY_URL = re.compile(r"^pty(?:[:,](\d+))?$")


class ProxyError(Exception):
    """Base of the errors the proxy raises."""


class ProxyUrlError(ProxyError, ValueError):
    """A URL the proxy cannot use (malformed, or a transport it does not support)."""


class ProxyOpenError(ProxyError, OSError):
    """A socket could not be bound or connected (port in use, no server listening)."""


class ProxyTimeout(ProxyError, TimeoutError):
    """A peer did not show up in time."""


def _reachable_host(host: str) -> str:
    """The address a local client uses to reach a socket bound to ``host``."""
    return "127.0.0.1" if host in ("", "0.0.0.0") else host


class _Endpoint:
    """One side of the proxy: receives bytes for one direction, sends the other's."""

    stream = False
    peer: Any = None  # whom it sends to

    def __init__(self, proxy: FaultProxy, side: str, url: LinkUrl) -> None:
        self.proxy = proxy
        self.side = side  # "app" or "vehicle"
        self.url = url

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes) -> str | None:
        """Send ``data``; None when sent, else the drop reason (``no_peer``, ``overflow``, …)."""
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None

    @property
    def send_errors(self) -> int:
        """Failed sends and ICMP errors (only UDP has them)."""
        return 0


class _UdpEndpoint(_Endpoint):
    """A UDP side on the shared :class:`~hexdob_gcs.link.transport.DatagramEndpoint`; its own
    need is the peer rule: ``udpin`` answers the sender of the last CRC-valid frame."""

    def __init__(self, proxy: FaultProxy, side: str, url: LinkUrl) -> None:
        super().__init__(proxy, side, url)
        self.udp = DatagramEndpoint.for_url(url, self._datagram, f"{side} side {url}")

    @property
    def peer(self) -> Any:
        return self.udp.peer

    @property
    def send_errors(self) -> int:
        return self.udp.tx_errors

    async def open(self) -> None:
        try:
            await self.udp.open(rcvbuf_bytes=UDP_BUFFER_BYTES)
        except OSError as exc:
            local = bind_address(self.url)
            raise ProxyOpenError(f"{self.side} side: cannot bind UDP {local[0]}:{local[1]} for {self.url}: {exc}") from exc

    def _datagram(self, data: bytes, addr: Any) -> None:
        valid = self.proxy._on_bytes(self.side, data)
        udp = self.udp
        if udp.learns_peer and valid and addr != udp.peer:
            if udp.peer is not None:
                log.info("%s side: peer moved from %s to %s", self.side, udp.peer, addr)
            udp.peer = addr

    def send(self, data: bytes) -> str | None:
        return self.udp.send(data)

    async def close(self) -> None:
        self.udp.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self.udp.local_address


class _TcpEndpoint(_Endpoint):
    """TCP client (``tcp:``, reconnecting) or server of one client at a time (``tcpin:``)."""

    stream = True

    def __init__(self, proxy: FaultProxy, side: str, url: LinkUrl) -> None:
        super().__init__(proxy, side, url)
        self.server_mode = url.transport is Transport.TCP_IN
        self._writer: asyncio.StreamWriter | None = None
        self._server: TcpListener | None = None
        self._reader_task: asyncio.Task[None] | None = None
        self._closing = False
        self.connects = 0

    async def open(self) -> None:
        if self.server_mode:
            try:
                self._server = await TcpListener.start(self._on_client, self.url.host, self.url.port)
            except OSError as exc:
                raise ProxyOpenError(f"{self.side} side: cannot listen on {self.url}: {exc}") from exc
            return
        deadline = time.monotonic() + self.proxy.connect_timeout_s
        wait_s = TCP_BACKOFF_S[0]
        while True:
            try:
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(self.url.host, self.url.port),
                    timeout=max(0.1, deadline - time.monotonic()))
                break
            except (OSError, TimeoutError) as exc:
                if time.monotonic() + wait_s > deadline:
                    raise ProxyOpenError(f"{self.side} side: cannot connect to {self.url} within "
                                         f"{self.proxy.connect_timeout_s:g} s: {exc or 'timeout'}") from exc
                await asyncio.sleep(wait_s)  # backoff between connection attempts
                wait_s = min(2 * wait_s, TCP_BACKOFF_S[1])
        self._attach(reader, writer)

    def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._closing:
            writer.close()
            return
        if self._writer is not None:
            log.info("%s side: a new TCP client %s replaces %s", self.side,
                     writer.get_extra_info("peername"), self.peer)
            self._detach()
        self._attach(reader, writer)

    def _attach(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writer = writer
        self.peer = writer.get_extra_info("peername")
        self.connects += 1
        self._reader_task = self.proxy._spawn(self._read(reader, writer), f"proxy tcp read {self.side}")

    def _detach(self) -> None:
        if self._reader_task is not None:
            self._reader_task.cancel()
            self._reader_task = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    async def _read(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                try:
                    data = await reader.read(65536)
                except OSError as exc:
                    log.warning("%s side: TCP read from %s failed: %s", self.side, self.url, exc)
                    data = b""
                if not data:
                    break
                self.proxy._on_bytes(self.side, data)
        finally:
            self.proxy._on_stream_closed(self.side)
        if self._writer is writer:
            self._writer = None
            self._reader_task = None
        writer.close()
        if self.server_mode or self._closing:
            log.info("%s side: TCP client %s left", self.side, self.peer)
            return
        log.warning("%s side: TCP connection to %s closed; reconnecting", self.side, self.url)
        self.proxy._spawn(self._reconnect(), f"proxy tcp reconnect {self.side}")

    async def _reconnect(self) -> None:
        wait_s = TCP_BACKOFF_S[0]
        while not self._closing:
            await asyncio.sleep(wait_s)  # backoff, not synchronisation
            try:
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(self.url.host, self.url.port), timeout=5.0)
            except (OSError, TimeoutError) as exc:
                log.debug("%s side: reconnect to %s: %s", self.side, self.url, exc)
                wait_s = min(2 * wait_s, TCP_BACKOFF_S[1])
                continue
            log.info("%s side: reconnected to %s", self.side, self.url)
            self._attach(reader, writer)
            return

    def send(self, data: bytes) -> str | None:
        w = self._writer
        if w is None or w.is_closing():
            return "no_peer"
        if w.transport.get_write_buffer_size() > TCP_WRITE_LIMIT_BYTES:
            return "overflow"
        w.write(data)
        return None

    async def close(self) -> None:
        self._closing = True
        self._detach()
        if self._server is not None:
            await self._server.close()
            self._server = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self._server.local_address if self._server is not None else None


class _PtyEndpoint(_Endpoint):
    """A pseudo-terminal standing for the ground radio's serial port, paced at its baud rate.

    The proxy keeps the slave open too (so the master never sees a hang-up when the app
    closes and reopens the device). Bytes the app writes reach the core when their last
    bit would have crossed the serial line; bytes to the app are written to the master when
    theirs has, one line's worth (:data:`PTY_BACKLOG_S`) at most behind, else dropped
    (``overflow``), as is what the app does not read once the pty's buffer is full.
    """

    stream = True

    def __init__(self, proxy: FaultProxy, side: str, url: LinkUrl) -> None:
        super().__init__(proxy, side, url)
        self.baud = url.baud
        self.byte_s = PTY_BITS_PER_BYTE / self.baud
        self.master = -1
        self.slave = -1
        self.path = ""
        self._rx_free_s = -1e18  # when the app's last byte has crossed the line
        self._tx_queue: deque[bytes] = deque()  # bytes to the app, waiting for the line
        self._tx_bytes = 0
        self._tx_pumping = False
        self._handles: set[asyncio.TimerHandle] = set()
        self.write_drops = 0

    async def open(self) -> None:
        try:
            self.master, self.slave = os.openpty()
            tty.setraw(self.slave)
            attrs = termios.tcgetattr(self.slave)
            speed = getattr(termios, f"B{self.baud}", None)
            if speed is not None:
                attrs[4] = attrs[5] = speed
                termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
            self.path = os.ttyname(self.slave)
        except OSError as exc:
            raise ProxyOpenError(f"{self.side} side: cannot open a pseudo-terminal: {exc}") from exc
        os.set_blocking(self.master, False)
        asyncio.get_running_loop().add_reader(self.master, self._readable)

    def _later(self, at_s: float, fn: Callable[..., Any], *args: Any) -> None:
        loop = asyncio.get_running_loop()
        handle: asyncio.TimerHandle | None = None

        def run() -> None:
            self._handles.discard(handle)
            fn(*args)

        handle = loop.call_at(at_s, run)
        self._handles.add(handle)

    def _readable(self) -> None:
        try:
            data = os.read(self.master, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:  # EIO: no slave open (cannot happen while we hold it)
            log.debug("%s side: pty read: %s", self.side, exc)
            return
        if not data:
            return
        loop = asyncio.get_running_loop()
        now = loop.time()
        self._rx_free_s = max(now, self._rx_free_s) + len(data) * self.byte_s
        self.peer = (self.path, self.baud)
        self._later(self._rx_free_s, self.proxy._on_bytes, self.side, data)

    def send(self, data: bytes) -> str | None:
        if self.master < 0:
            return "no_peer"
        if (self._tx_bytes + len(data)) * self.byte_s > PTY_BACKLOG_S:
            return "overflow"
        self._tx_queue.append(data)
        self._tx_bytes += len(data)
        if not self._tx_pumping:
            self._tx_pumping = True
            self._pump()
        return None

    def _pump(self) -> None:
        """Write the next chunk now and the one after when this one has crossed the line: a
        late timer (a loaded machine) idles the line, it never bursts a backlog out."""
        if not self._tx_queue or self.master < 0:
            self._tx_pumping = False
            return
        data = self._tx_queue.popleft()
        self._tx_bytes -= len(data)
        self._write(data)
        self._later(asyncio.get_running_loop().time() + len(data) * self.byte_s, self._pump)

    def _write(self, data: bytes) -> None:
        try:
            n = os.write(self.master, data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            log.debug("%s side: pty write: %s", self.side, exc)
            n = 0
        if n < len(data):
            self.write_drops += 1  # the app does not read: the pty's buffer is full

    async def close(self) -> None:
        for h in list(self._handles):
            h.cancel()
        self._handles.clear()
        if self.master >= 0:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self.master)
            for fd in (self.master, self.slave):
                with contextlib.suppress(OSError):
                    os.close(fd)
            self.master = self.slave = -1

    @property
    def send_errors(self) -> int:
        return self.write_drops


def _endpoint(proxy: FaultProxy, side: str, url: LinkUrl) -> _Endpoint:
    if url.transport is Transport.SERIAL and url.device == PTY_DEVICE:
        return _PtyEndpoint(proxy, side, url)
    if url.transport in (Transport.UDP_IN, Transport.UDP_OUT):
        return _UdpEndpoint(proxy, side, url)
    if url.transport in (Transport.TCP, Transport.TCP_IN):
        return _TcpEndpoint(proxy, side, url)
    raise ProxyUrlError(f"{side} side: {url}: the proxy moves UDP and TCP only")


def _parse(side: str, option: str, url: str) -> LinkUrl:
    m = _PTY_URL.match(url.strip())
    if m:
        if side != "app":
            raise ProxyUrlError(f"{option}: {url}: a pty stands for the ground station's radio; "
                                "use it with --listen, not --vehicle")
        baud = int(m.group(1)) if m.group(1) else DEFAULT_BAUD
        if baud <= 0:
            raise ProxyUrlError(f"{option}: {url}: the baud rate must be > 0, e.g. pty:57600")
        return LinkUrl(Transport.SERIAL, device=PTY_DEVICE, baud=baud, original=url)
    try:
        return parse_url(url)
    except UnsupportedUrl as exc:
        raise ProxyUrlError(f"{option}: {exc}") from None


def _peer_url(url: LinkUrl, local: tuple[str, int] | None, end: _Endpoint | None = None) -> str:
    """The URL a program on the other end uses to talk to this endpoint."""
    if isinstance(end, _PtyEndpoint):
        return f"{end.path or 'pty'},{end.baud}"
    if url.transport is Transport.UDP_IN:
        port = local[1] if local else url.port
        return f"udpout:{_reachable_host(url.host)}:{port}"
    if url.transport is Transport.UDP_OUT:
        return f"udpin:{url.host}:{url.port}"
    if url.transport is Transport.TCP_IN:
        port = local[1] if local else url.port
        return f"tcp:{_reachable_host(url.host)}:{port}"
    if url.transport is Transport.TCP:
        return f"tcpin:{url.host}:{url.port}"
    return str(url)


def _group_exit_args(exc_type: type[BaseException] | None, exc: BaseException | None,
                     tb: TracebackType | None) -> tuple[Any, Any, Any]:
    """What to tell the task group on exit: only a cancellation (which it may own)."""
    if exc_type is not None and issubclass(exc_type, asyncio.CancelledError):
        return exc_type, exc, tb
    return None, None, None


class FaultProxy:
    """A fault-injecting MAVLink proxy between an app (or GCS) and a vehicle.

    Parameters
    ----------
    listen_url : str
        The app/GCS side (``udpin:127.0.0.1:0`` picks a free port; see :attr:`app_url`).
    vehicle_url : str
        The vehicle side (``udpin:127.0.0.1:PORT`` where a SITL sends with ``--api
        udpout:127.0.0.1:PORT``; ``tcp:127.0.0.1:5760`` for ArduPilot's SITL).
    profile : str or Path or FaultProfile or mapping
        Built-in name (``clean``, ``loss30``, …), TOML file, or profile.
    seed : int or None
        Seed of every random draw (None: fresh entropy, not repeatable).
    overrides : mapping, optional
        Keys set on top of the profile (``{"both.loss": 0.1}``).
    clock : callable, optional
        Proxy time in seconds (default: the event loop's monotonic clock).
    stats_interval_s : float
        Period of the one-line statistics log (INFO); 0 disables it.
    connect_timeout_s : float
        How long a ``tcp:`` side retries its first connection.
    """

    def __init__(self, listen_url: str, vehicle_url: str,
                 profile: str | Path | FaultProfile | dict[str, Any] = "clean", *,
                 seed: int | None = 0, overrides: dict[str, Any] | None = None,
                 clock: Callable[[], float] | None = None, stats_interval_s: float = 30.0,
                 connect_timeout_s: float = 10.0, max_datagram_bytes: int = MAX_DATAGRAM_BYTES) -> None:
        self.listen = _parse("app", "--listen", listen_url)
        self.vehicle = _parse("vehicle", "--vehicle", vehicle_url)
        for side, url in (("app", self.listen), ("vehicle", self.vehicle)):
            if url.transport is Transport.SERIAL and url.device != PTY_DEVICE:
                raise ProxyUrlError(f"{side} side: {url} is a serial port; the proxy moves UDP and TCP, and "
                                    "stands for a radio with --listen pty[:BAUD] (put a real serial port on the "
                                    "network side of a serial bridge such as MAVProxy)")
        self.profile = load_profile(profile, overrides)
        self.seed = seed
        self.stats_interval_s = stats_interval_s
        self.connect_timeout_s = connect_timeout_s
        self.max_datagram_bytes = max_datagram_bytes
        self._clock = clock
        self.core: ProxyCore | None = None
        self._ends: dict[str, _Endpoint] = {}
        self._timers: dict[str, asyncio.TimerHandle | None] = {"uplink": None, "downlink": None}
        self._timer_at: dict[str, float] = {}
        self._tg: asyncio.TaskGroup | None = None
        self._stack: contextlib.AsyncExitStack | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._heard = {"app": asyncio.Event(), "vehicle": asyncio.Event()}
        self._started_s = 0.0
        self.internal_errors = 0

    # -- lifecycle ------------------------------------------------------------------

    def now(self) -> float:
        """Proxy time (s)."""
        return self._clock() if self._clock is not None else asyncio.get_running_loop().time()

    async def __aenter__(self) -> Self:
        stack = contextlib.AsyncExitStack()
        await stack.__aenter__()
        try:
            self._tg = await stack.enter_async_context(asyncio.TaskGroup())
            self._started_s = self.now()
            self.core = ProxyCore(self.profile, self.seed, start_s=self._started_s,
                                  stream={"uplink": self.listen.transport in (Transport.TCP, Transport.TCP_IN,
                                                                             Transport.SERIAL),
                                          "downlink": self.vehicle.transport in (Transport.TCP, Transport.TCP_IN)})
            for side, url in (("vehicle", self.vehicle), ("app", self.listen)):
                end = _endpoint(self, side, url)
                await end.open()
                self._ends[side] = end
            if self.stats_interval_s > 0:
                self._spawn(self._log_stats_loop(), "proxy stats log")
        except BaseException as exc:
            await self._shutdown()
            await stack.__aexit__(*_group_exit_args(type(exc), exc, exc.__traceback__))
            raise
        self._stack = stack
        log.debug("proxy up: profile %s (seed %s); app connects to %s; vehicle side %s",
                 self.profile.name, self.seed, self.app_url, self.vehicle_side_url)
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> bool | None:
        await self._shutdown()
        stack, self._stack = self._stack, None
        if stack is None:
            return None
        # The body's own exception (a ProxyError, an assertion) propagates as itself, not
        # wrapped in the task group's ExceptionGroup; a failed proxy task still raises one.
        return await stack.__aexit__(*_group_exit_args(exc_type, exc, tb))

    async def _shutdown(self) -> None:
        for t in list(self._tasks):
            t.cancel()
        for d, h in self._timers.items():
            if h is not None:
                h.cancel()
            self._timers[d] = None
        for end in self._ends.values():
            with contextlib.suppress(Exception):
                await end.close()

    def _spawn(self, coro: Any, name: str) -> asyncio.Task[Any]:
        assert self._tg is not None
        task = self._tg.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    # -- public API -------------------------------------------------------------------

    @property
    def app_url(self) -> str:
        """The URL the app (or GCS) uses to reach the proxy (``udpout:127.0.0.1:PORT`` for a udpin listen side)."""
        end = self._ends.get("app")
        return _peer_url(self.listen, end.local_address if end else None, end)

    @property
    def app_url_mavsdk(self) -> str:
        """:attr:`app_url` in MAVSDK's spelling (``serial:///dev/pts/N:BAUD`` for a pty)."""
        end = self._ends.get("app")
        if isinstance(end, _PtyEndpoint):
            return f"serial://{end.path}:{end.baud}"
        return parse_url(self.app_url).mavsdk()

    @property
    def vehicle_side_url(self) -> str:
        """The URL the vehicle uses to reach the proxy (``udpout:127.0.0.1:PORT`` for a udpin vehicle side)."""
        end = self._ends.get("vehicle")
        return _peer_url(self.vehicle, end.local_address if end else None)

    def stats(self) -> dict[str, Any]:
        """Counters per direction (frames in/out, drops by reason, …) and about the proxy."""
        core = self._require_core()
        out = core.stats()
        out.update({
            "profile": self.profile.name,
            "seed": self.seed,
            "elapsed_s": round(self.now() - self._started_s, 3),
            "listen": str(self.listen),
            "vehicle": str(self.vehicle),
            "app_url": self.app_url,
            "peers": {side: (None if e.peer is None else f"{e.peer[0]}:{e.peer[1]}") for side, e in self._ends.items()},
            "send_errors": {side: e.send_errors for side, e in self._ends.items()},
            "internal_errors": self.internal_errors,
        })
        return out

    def blackout(self, duration_s: float, direction: str = BOTH) -> None:
        """Drop every frame of ``direction`` (``uplink``, ``downlink``, ``both``) for ``duration_s`` from now."""
        self._require_core().blackout(self.now(), duration_s, direction)

    def set_profile(self, profile: str | Path | FaultProfile | dict[str, Any],
                    overrides: dict[str, Any] | None = None) -> FaultProfile:
        """Switch to another profile now (counters, random streams and queued frames stay)."""
        self.profile = load_profile(profile, overrides)
        self._require_core().set_profile(self.profile)
        return self.profile

    def poll(self) -> None:
        """Release every frame due at :meth:`now` (for an injected clock that timers do not follow)."""
        for d in _directions(BOTH):
            self._pump(d)

    async def wait_vehicle(self, timeout_s: float = 10.0) -> None:
        """Wait until the vehicle side has received a CRC-valid frame."""
        await self._wait_heard("vehicle", timeout_s)

    async def wait_app(self, timeout_s: float = 10.0) -> None:
        """Wait until the app side has received a CRC-valid frame."""
        await self._wait_heard("app", timeout_s)

    async def _wait_heard(self, side: str, timeout_s: float) -> None:
        try:
            await asyncio.wait_for(self._heard[side].wait(), timeout_s)
        except TimeoutError:
            url = self.vehicle if side == "vehicle" else self.listen
            raise ProxyTimeout(f"nothing valid arrived on the {side} side ({url}) within {timeout_s:g} s") from None

    def _require_core(self) -> ProxyCore:
        if self.core is None:
            raise ProxyError("the proxy is not running: use it as 'async with FaultProxy(...) as proxy'")
        return self.core

    # -- data path ------------------------------------------------------------------

    def _on_bytes(self, side: str, data: bytes) -> int:
        """Bytes from ``side``; returns the number of CRC-valid frames they held."""
        core = self.core
        if core is None:
            return 0
        direction = "uplink" if side == "app" else "downlink"
        try:
            core.feed(direction, self.now(), data)
            valid = core.last_feed_valid_frames
            if valid:
                self._heard[side].set()
            self._pump(direction)
        except Exception:
            self.internal_errors += 1
            if self.internal_errors <= 5:
                log.exception("proxy: internal error on %d bytes from the %s side", len(data), side)
            return 0
        return valid

    def _on_stream_closed(self, side: str) -> None:
        direction = "uplink" if side == "app" else "downlink"
        if self.core is not None:
            self.core.flush(direction, self.now())
            self._pump(direction)

    def _pump(self, direction: str) -> None:
        core = self.core
        if core is None:
            return
        now = self.now()
        due = core.pop_due(direction, now)
        if due:
            self._send(direction, due)
        nxt = core.next_release_s(direction)
        handle = self._timers[direction]
        if nxt is None:
            return
        if handle is not None and self._timer_at[direction] <= nxt:
            return
        if handle is not None:
            handle.cancel()
        loop = asyncio.get_running_loop()
        self._timer_at[direction] = nxt
        self._timers[direction] = loop.call_later(max(0.0, nxt - now), self._on_timer, direction)

    def _on_timer(self, direction: str) -> None:
        self._timers[direction] = None
        try:
            self._pump(direction)
        except Exception:
            self.internal_errors += 1
            if self.internal_errors <= 5:
                log.exception("proxy: internal error releasing %s frames", direction)

    def _send(self, direction: str, due: list[Release]) -> None:
        assert self.core is not None
        ch = self.core.channels[direction]
        end = self._ends.get("vehicle" if direction == "uplink" else "app")
        if end is None:
            ch.note_dropped(due, "no_peer")
            return
        limit = 1 << 30 if end.stream else self.max_datagram_bytes
        batch: list[Release] = []
        size = 0
        for r in due:
            n = len(r.data)
            if batch and size + n > limit:
                self._send_batch(end, ch, batch)
                batch, size = [], 0
            batch.append(r)
            size += n
        if batch:
            self._send_batch(end, ch, batch)

    @staticmethod
    def _send_batch(end: _Endpoint, ch: Any, batch: list[Release]) -> None:
        data = batch[0].data if len(batch) == 1 else b"".join(r.data for r in batch)
        reason = end.send(data)
        if reason is None:
            ch.note_sent(batch)
        else:
            ch.note_dropped(batch, reason)

    # -- logging --------------------------------------------------------------------

    async def _log_stats_loop(self) -> None:
        while True:
            await asyncio.sleep(self.stats_interval_s)  # a low-rate report, not synchronisation
            log.info("proxy stats: %s", summary_line(self.stats()))


def summary_line(stats: dict[str, Any]) -> str:
    """One line per direction: in, out, drops by reason, duplicates, corruptions, delay."""
    parts = []
    for d in _directions(BOTH):
        s = stats[d]
        drops = ", ".join(f"{k} {v}" for k, v in s["dropped"].items() if v)
        parts.append(f"{d} in {s['frames_in']} out {s['frames_out']} dropped {s['dropped_total']}"
                     + (f" ({drops})" if drops else "")
                     + f" dup {s['duplicated']} reordered {s['reordered']} corrupted {s['corrupted']}"
                     + f" delay p50 {s['delay_p50_ms']:.1f} p99 {s['delay_p99_ms']:.1f} ms")
    return " | ".join(parts)
