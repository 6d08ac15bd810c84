"""A fake vehicle's log server (seeded): answers LOG_REQUEST_* as ArduPilot does, loses
LOG_DATA at a given rate, and can fall silent after a number of bytes (a stall)."""

from __future__ import annotations

import asyncio
import random
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from hexdob_gcs.link.codec import MavCodec
from hexdob_gcs.logdl.core import (
    LOG_DATA_CHUNK,
    LogEntry,
    Request,
    RequestData,
    RequestEnd,
    RequestList,
)


def log_bytes(size: int, seed: int) -> bytes:
    return random.Random(seed).randbytes(size)


@dataclass
class FakeLogs:
    """The logs (id → bytes) and how the link treats LOG_DATA."""

    logs: dict[int, bytes]
    loss: float = 0.0
    seed: int = 0
    #: stop sending anything after this many LOG_DATA bytes in all (None: never)
    silent_after: int | None = None
    #: a listed size different from the bytes held (id → listed size)
    listed: dict[int, int] = field(default_factory=dict)
    time_utc: int = 1_700_000_000
    sent_bytes: int = 0
    requests: list[Request] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)

    def entries(self) -> list[LogEntry]:
        ids = sorted(self.logs)
        n = len(ids)
        return [LogEntry(i, self.listed.get(i, len(self.logs[i])), self.time_utc + i, n, ids[-1] if ids else 0)
                for i in ids]

    def answer(self, req: Request) -> list[tuple[str, tuple[Any, ...]]]:
        """The messages the vehicle sends for one request: ("entry", LogEntry) or
        ("data", (id, ofs, count, bytes)), lost ones left out."""
        self.requests.append(req)
        if isinstance(req, RequestList):
            es = self.entries()
            if not es:
                return [("entry", (LogEntry(0, 0, 0, 0, 0),))]
            return [("entry", (e,)) for e in es]
        if isinstance(req, RequestEnd) or not isinstance(req, RequestData):
            return []
        data = self.logs.get(req.id, b"")
        end = min(len(data), req.ofs + req.count)
        out: list[tuple[str, tuple[Any, ...]]] = []
        ofs = req.ofs
        while True:
            n = max(0, min(LOG_DATA_CHUNK, end - ofs))
            if self.silent_after is not None and self.sent_bytes >= self.silent_after:
                return out
            self.sent_bytes += n
            if self.rng.random() >= self.loss:
                out.append(("data", (req.id, ofs, n, data[ofs:ofs + n])))
            ofs += n
            if n < LOG_DATA_CHUNK or ofs >= end:
                return out


class FakeLink:
    """An in-memory link for :class:`hexdob_gcs.logdl.mavlink.LogClient`: what is sent is
    decoded and answered by a :class:`FakeLogs`, the answers handed back as raw packets on
    the event loop (never from inside ``send_message``)."""

    target_system = 1
    target_component = 1

    def __init__(self, logs: FakeLogs) -> None:
        self.codec = MavCodec(245, 190)
        self.vehicle = MavCodec(1, 1)
        self.logs = logs
        self._listeners: list[Any] = []

    def add_packet_listener(self, listener: Any) -> Any:
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener)

    def send_message(self, msg: Any) -> float:
        req: Request
        kind = msg.get_type()
        if kind == "LOG_REQUEST_LIST":
            req = RequestList(msg.start, msg.end)
        elif kind == "LOG_REQUEST_DATA":
            req = RequestData(msg.id, msg.ofs, msg.count)
        else:
            req = RequestEnd()
        mav = self.vehicle.mav
        packets = []
        for what, args in self.logs.answer(req):
            if what == "entry":
                e = args[0]
                m = mav.log_entry_encode(e.id, e.num_logs, e.last_log_num, e.time_utc, e.size)
            else:
                i, ofs, n, data = args
                m = mav.log_data_encode(i, ofs, n, list(data.ljust(LOG_DATA_CHUNK, b"\0")))
            packets.append(self.vehicle.pack(m))
        asyncio.get_running_loop().call_soon(self._deliver, packets)
        return 0.0

    def _deliver(self, packets: list[bytes]) -> None:
        for p in packets:
            for cb in list(self._listeners):
                cb("in", p)


class SimDriver:
    """Runs a :class:`~hexdob_gcs.logdl.core.Transfer` against a :class:`FakeLogs` on a
    simulated clock: each packet 0.1 ms after the last; with nothing in flight the clock
    jumps one tick and the transfer is polled."""

    def __init__(self, logs: FakeLogs, tick_s: float = 0.1) -> None:
        self.logs = logs
        self.tick_s = tick_s
        self.t = 0.0

    def run(self, tr: Any, sink: bytearray, max_steps: int = 1_000_000) -> None:
        queue = deque(m for r in tr.start(self.t) for m in self.logs.answer(r))
        for _ in range(max_steps):
            if tr.state != "running":
                return
            if queue:
                _, (i, ofs, n, data) = queue.popleft()
                self.t += 1e-4
                writes, reqs = tr.on_data(i, ofs, n, data, self.t)
            else:
                self.t += self.tick_s
                writes, reqs = [], tr.poll(self.t)
            for w in writes:
                sink[w.ofs:w.ofs + len(w.data)] = w.data
            for r in reqs:
                queue += self.logs.answer(r)
        raise AssertionError("the transfer neither finished nor failed")


class UdpVehicle:
    """The fake logs behind a real UDP socket on loopback, in a thread: a PX4-like
    heartbeat once a second and answers to LOG_REQUEST_*; the app connects with
    ``udpout:127.0.0.1:<port>`` (the vehicle answers whoever spoke last)."""

    def __init__(self, logs: FakeLogs) -> None:
        import socket
        import threading

        self.logs = logs
        self.codec = MavCodec(1, 1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = int(self.sock.getsockname()[1])
        self.peer: Any = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-vehicle", daemon=True)

    def __enter__(self) -> UdpVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.sock.close()

    def _send(self, msg: Any) -> None:
        if self.peer is not None:
            self.sock.sendto(self.codec.pack(msg), self.peer)

    def _run(self) -> None:
        import time

        mav = self.codec.mav
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 1.0
                self._send(mav.heartbeat_encode(13, 12, 1, 0, 3))  # hexarotor, PX4, custom mode, standby
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if addr != self.peer:
                self.peer, next_hb = addr, 0.0  # a new client hears a heartbeat at once
            for m in self.codec.feed(data, datagram=True):
                self._handle(m)

    def _handle(self, m: Any) -> None:
        mav = self.codec.mav
        kind = m.get_type()
        req: Request
        if kind == "LOG_REQUEST_LIST":
            req = RequestList(m.start, m.end)
        elif kind == "LOG_REQUEST_DATA":
            req = RequestData(m.id, m.ofs, m.count)
        elif kind == "LOG_REQUEST_END":
            req = RequestEnd()
        else:
            return
        for what, args in self.logs.answer(req):
            if what == "entry":
                e = args[0]
                self._send(mav.log_entry_encode(e.id, e.num_logs, e.last_log_num, e.time_utc, e.size))
            else:
                i, ofs, n, data = args
                self._send(mav.log_data_encode(i, ofs, n, list(data.ljust(LOG_DATA_CHUNK, b"\0"))))
