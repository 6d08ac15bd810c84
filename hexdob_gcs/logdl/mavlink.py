"""The download over the app's own link: a thin asyncio shell around :mod:`.core`.

It taps the link's raw packets (:meth:`~hexdob_gcs.link.base.VehicleLink.add_packet_listener`,
already CRC-checked by the link's codec), decodes only ``LOG_ENTRY`` and ``LOG_DATA``
of the vehicle (straight from the payload: a download is tens of thousands of packets a
second on loopback), hands them to the core with the time, writes what the core says
to the :class:`~.partfile.PartFile` and sends what it asks with the link's
``send_message`` (the pymavlink backend; MAVSDK cannot send these messages).
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.logdl.core import (
    Lister,
    LogEntry,
    Request,
    RequestData,
    RequestEnd,
    RequestList,
    Transfer,
    TransferStats,
)
from hexdob_gcs.logdl.partfile import PartFile

LOG_ENTRY_ID = mavlink2.MAVLINK_MSG_ID_LOG_ENTRY
LOG_DATA_ID = mavlink2.MAVLINK_MSG_ID_LOG_DATA
_ENTRY = mavlink2.MAVLink_log_entry_message.unpacker  # <IIHHH: time_utc, size, id, num_logs, last_log_num
_DATA_HEAD_SIZE = 7  # <IHB: ofs, id, count, then data[90]
_DATA_HEAD = struct.Struct("<IHB")
_DATA_FULL = mavlink2.MAVLink_log_data_message.unpacker.size

#: how often the core is polled and progress shown (s)
TICK_S = 0.1
#: how often the ``.part``'s ranges are recorded (s)
CHECKPOINT_S = 1.0


class LogLink(Protocol):
    """What the download needs of a link (the pymavlink backend has it)."""

    codec: Any

    @property
    def target_system(self) -> int: ...

    target_component: int

    def add_packet_listener(self, listener: Callable[[str, bytes], None]) -> Callable[[], None]: ...

    def send_message(self, msg: Any) -> float: ...


def decode_log_packet(raw: bytes, vehicle: int) -> tuple[int, tuple[int, ...], bytes] | None:
    """``(message id, fields, data)`` of a LOG_ENTRY or LOG_DATA packet from ``vehicle``; None else.

    LOG_ENTRY's fields are ``(time_utc, size, id, num_logs, last_log_num)``; LOG_DATA's
    ``(ofs, id, count)`` with its data bytes. MAVLink 2 drops a payload's trailing zeros:
    they are put back.
    """
    if len(raw) < 8:
        return None
    if raw[0] == 0xFD:
        head, sysid, msgid = 10, raw[5], raw[7] | (raw[8] << 8) | (raw[9] << 16)
    elif raw[0] == 0xFE:
        head, sysid, msgid = 6, raw[3], raw[5]
    else:
        return None
    if sysid != vehicle or msgid not in (LOG_ENTRY_ID, LOG_DATA_ID):
        return None
    payload = raw[head:head + raw[1]]
    if msgid == LOG_ENTRY_ID:
        payload = payload.ljust(_ENTRY.size, b"\0")
        return msgid, tuple(_ENTRY.unpack(payload[:_ENTRY.size])), b""
    payload = payload.ljust(_DATA_FULL, b"\0")
    ofs, log_id, count = _DATA_HEAD.unpack_from(payload)
    return msgid, (ofs, log_id, count), payload[_DATA_HEAD_SIZE:_DATA_HEAD_SIZE + count]


def encode_request(link: LogLink, req: Request) -> Any:
    mav = link.codec.mav
    ts, tc = link.target_system, link.target_component
    if isinstance(req, RequestList):
        return mav.log_request_list_encode(ts, tc, req.start, req.end)
    if isinstance(req, RequestData):
        return mav.log_request_data_encode(ts, tc, req.id, req.ofs, req.count)
    return mav.log_request_end_encode(ts, tc)


@dataclass
class Outcome:
    """How one entry's download ended."""

    entry: LogEntry
    path: Path
    ok: bool
    received: int
    resumed_bytes: int
    elapsed_s: float
    message: str
    stats: TransferStats
    notes: tuple[str, ...] = ()

    @property
    def rate_kB_s(self) -> float:
        new = self.received - self.resumed_bytes
        return new / 1e3 / self.elapsed_s if self.elapsed_s > 0 else float("nan")


class LogClient:
    """List and fetch a vehicle's logs over ``link`` (open, vehicle found)."""

    def __init__(self, link: LogLink, *, clock: Callable[[], float] = time.monotonic,
                 tick_s: float = TICK_S) -> None:
        self.link = link
        self.clock = clock
        self.tick_s = tick_s
        self._lister: Lister | None = None
        self._transfer: Transfer | None = None
        self._part: PartFile | None = None
        self._changed = asyncio.Event()
        self._remove = link.add_packet_listener(self._on_packet)
        self.errors: list[str] = []

    def close(self) -> None:
        self._remove()

    def _send(self, reqs: list[Request]) -> None:
        for r in reqs:
            self.link.send_message(encode_request(self.link, r))

    def _on_packet(self, direction: str, raw: bytes) -> None:
        if direction != "in":
            return
        got = decode_log_packet(raw, self.link.target_system)
        if got is None:
            return
        msgid, f, data = got
        now = self.clock()
        if msgid == LOG_ENTRY_ID and self._lister is not None:
            self._lister.on_entry(LogEntry(id=f[2], size=f[1], time_utc=f[0], num_logs=f[3], last_log_num=f[4]), now)
            if self._lister.done:
                self._changed.set()
        elif msgid == LOG_DATA_ID and self._transfer is not None:
            writes, reqs = self._transfer.on_data(f[1], f[0], f[2], data, now)
            part = self._part
            try:
                if part is not None:
                    for w in writes:
                        part.write(w.ofs, w.data)
            except Exception as exc:  # a disk error: stop, say it once
                self._transfer.state, self._transfer.failure = "failed", str(exc)
                reqs = [RequestEnd()]
            self._send(reqs)
            if self._transfer.state != "running":
                self._changed.set()

    async def _until(self, done: Callable[[], bool], poll: Callable[[float], list[Request]],
                     tick: Callable[[float], None] | None = None) -> None:
        while not done():
            self._changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._changed.wait(), self.tick_s)
            now = self.clock()
            if not done():
                self._send(poll(now))
            if tick is not None:
                tick(now)

    async def list_logs(self, *, idle_s: float = 1.0, retries: int = 3) -> Lister:
        """The vehicle's logs (:attr:`Lister.entries`; :attr:`Lister.error` when it never answered)."""
        lister = self._lister = Lister(idle_s=idle_s, retries=retries)
        try:
            self._send(lister.start(self.clock()))
            await self._until(lambda: lister.done, lister.poll)
        finally:
            self._lister = None
        return lister

    async def download(self, entry: LogEntry, final: Path, *, idle_s: float = 1.5, retries: int = 5,
                       on_progress: Callable[[int, int, float], None] | None = None) -> Outcome:
        """Fetch ``entry`` into ``final`` (resuming its ``.part``); never raises for the vehicle's sake."""
        part = PartFile(final, entry)
        have = part.open()
        resumed = have.total()
        tr = Transfer(entry, have, idle_s=idle_s, max_retries=retries)
        t0 = self.clock()
        last_cp = [t0]

        def tick(now: float) -> None:
            if now - last_cp[0] >= CHECKPOINT_S:
                last_cp[0] = now
                part.checkpoint()
            if on_progress is not None:
                on_progress(tr.received, entry.size, now)

        self._part, self._transfer = part, tr
        try:
            self._send(tr.start(t0))
            await self._until(lambda: tr.state != "running", tr.poll, tick)
        except BaseException:  # cancelled (Ctrl-C): stop the vehicle sending, keep what arrived
            tr.state, tr.failure = "failed", "interrupted"
            self._send([RequestEnd()])
            part.close()
            raise
        finally:
            self._part = self._transfer = None
        elapsed = self.clock() - t0
        ok = tr.state == "done" and part.finish()
        part.close()
        if ok:
            msg = f"{final}: {entry.size} bytes"
        else:
            reason = tr.failure or "the file does not hold every byte of the log"
            msg = f"{reason}: {tr.received} of {entry.size} bytes in {part.part}, run again to resume"
        if on_progress is not None:
            on_progress(tr.received, entry.size, self.clock())
        return Outcome(entry, final if ok else part.part, ok, tr.received, resumed, elapsed, msg, tr.stats,
                       tuple(part.notes))
