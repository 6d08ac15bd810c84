"""Sans-IO core of the onboard-log download: the list, one entry's byte ranges, its gaps.

Nothing here opens a socket, reads a clock or touches a file. The transport feeds the
decoded messages (``LOG_ENTRY``, ``LOG_DATA``) and the time; the core answers with the
requests to send (:class:`RequestList`, :class:`RequestData`, :class:`RequestEnd`) and, for
data, the bytes to write (:class:`Write`). The MAVLink exchange (common message set):

- ``LOG_REQUEST_LIST(start, end)`` → one ``LOG_ENTRY(id, num_logs, last_log_num,
  time_utc, size)`` per log (``num_logs = 0``: one entry saying there is none);
- ``LOG_REQUEST_DATA(id, ofs, count)`` → ``LOG_DATA(id, ofs, count, data[90])`` from
  ``ofs`` on, 90 bytes each, the last one shorter (``count < 90``, 0 past the log's end);
  a new request replaces the one being served;
- ``LOG_REQUEST_END`` stops the transfer (ArduPilot logs again after it).

A :class:`Transfer` asks for the first missing range of the entry; when the stream
reaches the end of what was asked (or the log's end), the bytes still missing (packets
lost on the way) are asked again, range by range (ranges closer than
``merge_bytes`` asked as one). A request that brings nothing for ``idle_s`` is asked
again; after ``max_retries`` such re-requests in a row with no byte arriving the transfer
fails, keeping what it has. Bytes past the entry's listed size (a log still being written
grows) are not kept: the download is the log as listed.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

#: bytes of data in one LOG_DATA
LOG_DATA_CHUNK = 90
#: LOG_REQUEST_DATA's count meaning "to the end"
TO_THE_END = 0xFFFFFFFF


@dataclass(frozen=True, slots=True)
class LogEntry:
    """One onboard log as ``LOG_ENTRY`` lists it."""

    id: int
    size: int
    time_utc: int = 0
    num_logs: int = 0
    last_log_num: int = 0


@dataclass(frozen=True, slots=True)
class RequestList:
    start: int = 0
    end: int = 0xFFFF


@dataclass(frozen=True, slots=True)
class RequestData:
    id: int
    ofs: int
    count: int


@dataclass(frozen=True, slots=True)
class RequestEnd:
    pass


Request = RequestList | RequestData | RequestEnd


@dataclass(frozen=True, slots=True)
class Write:
    """Bytes of the log to write at ``ofs``."""

    ofs: int
    data: bytes


class Ranges:
    """Disjoint, sorted half-open byte ranges ``[a, b)``."""

    def __init__(self, ranges: list[tuple[int, int]] | None = None) -> None:
        self._starts: list[int] = []
        self._ends: list[int] = []
        for a, b in ranges or []:
            self.add(a, b)

    def add(self, a: int, b: int) -> list[tuple[int, int]]:
        """Add ``[a, b)``; the parts of it that were not there yet."""
        if b <= a:
            return []
        new = self.missing_in(a, b)
        if not new:
            return []
        i = bisect.bisect_left(self._ends, a)  # first range ending at or after a
        j = bisect.bisect_right(self._starts, b)  # ranges starting at or before b
        if i < j:
            a = min(a, self._starts[i])
            b = max(b, self._ends[j - 1])
        self._starts[i:j] = [a]
        self._ends[i:j] = [b]
        return new

    def missing_in(self, a: int, b: int) -> list[tuple[int, int]]:
        """The parts of ``[a, b)`` not covered."""
        out: list[tuple[int, int]] = []
        i = bisect.bisect_right(self._ends, a)  # first range ending after a
        pos = a
        while pos < b and i < len(self._starts):
            s, e = self._starts[i], self._ends[i]
            if s >= b:
                break
            if s > pos:
                out.append((pos, s))
            pos = max(pos, e)
            i += 1
        if pos < b:
            out.append((pos, b))
        return out

    def total(self) -> int:
        return sum(e - s for s, e in zip(self._starts, self._ends, strict=True))

    def as_list(self) -> list[tuple[int, int]]:
        return list(zip(self._starts, self._ends, strict=True))

    def __len__(self) -> int:
        return len(self._starts)


def plan(missing: list[tuple[int, int]], merge_bytes: int) -> list[tuple[int, int]]:
    """Missing ranges to ask for: those closer than ``merge_bytes`` asked as one."""
    out: list[tuple[int, int]] = []
    for a, b in missing:
        if out and a - out[-1][1] < merge_bytes:
            out[-1] = (out[-1][0], b)
        else:
            out.append((a, b))
    return out


# ---------------------------------------------------------------------------------------
# the list
# ---------------------------------------------------------------------------------------


class Lister:
    """``LOG_REQUEST_LIST`` until every entry the vehicle counts has arrived.

    Asked again (all of it) after ``idle_s`` without a new entry, up to ``retries`` times;
    then :attr:`done` with what arrived (:attr:`complete` False), or :attr:`error` when
    nothing did.
    """

    def __init__(self, *, idle_s: float = 1.0, retries: int = 3) -> None:
        self.idle_s = idle_s
        self.retries = retries
        self.entries: dict[int, LogEntry] = {}
        self.num_logs: int | None = None
        self.done = False
        self.error: str | None = None
        self._asked = 0
        self._last_t = 0.0

    @property
    def complete(self) -> bool:
        return self.num_logs is not None and len(self.entries) >= self.num_logs

    def sorted_entries(self) -> list[LogEntry]:
        return [self.entries[k] for k in sorted(self.entries)]

    def start(self, now: float) -> list[Request]:
        self._asked, self._last_t = 1, now
        return [RequestList()]

    def on_entry(self, entry: LogEntry, now: float) -> None:
        if self.done:
            return
        self._last_t = now
        self.num_logs = entry.num_logs
        if entry.num_logs > 0 and entry.size >= 0:
            self.entries[entry.id] = entry
        if self.complete:
            self.done = True

    def poll(self, now: float) -> list[Request]:
        if self.done or now - self._last_t < self.idle_s:
            return []
        if self._asked > self.retries:
            self.done = True
            if self.num_logs is None:
                self.error = (f"the vehicle did not answer LOG_REQUEST_LIST ({self._asked} tries, "
                              f"{self.idle_s:g} s each)")
            return []
        self._asked += 1
        self._last_t = now
        return [RequestList()]


# ---------------------------------------------------------------------------------------
# one entry
# ---------------------------------------------------------------------------------------


@dataclass
class TransferStats:
    requests: int = 0
    retries: int = 0  # re-requests after a stall
    refills: int = 0  # re-requests of bytes lost on the way
    packets: int = 0
    duplicate_bytes: int = 0
    beyond_size_bytes: int = 0


@dataclass
class Transfer:
    """One entry's bytes: what arrived, what to ask next, when to give up.

    ``have`` are the ranges already on disk (a resumed ``.part``).
    """

    entry: LogEntry
    have: Ranges = field(default_factory=Ranges)
    idle_s: float = 1.5
    max_retries: int = 5
    merge_bytes: int = 4096
    state: str = "new"  # new, running, done, failed
    failure: str = ""
    stats: TransferStats = field(default_factory=TransferStats)

    def __post_init__(self) -> None:
        self._req: tuple[int, int] | None = None
        self._last_t = 0.0
        self._stalls = 0

    # -- queries -------------------------------------------------------------------

    @property
    def size(self) -> int:
        return self.entry.size

    @property
    def received(self) -> int:
        return self.have.total()

    def missing(self) -> list[tuple[int, int]]:
        return self.have.missing_in(0, self.size)

    def progress_text(self) -> str:
        return f"{self.received} of {self.size} bytes"

    # -- events --------------------------------------------------------------------

    def start(self, now: float) -> list[Request]:
        self.state = "running"
        self._last_t = now
        return self._next(now)

    def _next(self, now: float) -> list[Request]:
        """Ask for the first planned missing range, or finish."""
        todo = plan(self.missing(), self.merge_bytes)
        if not todo:
            self.state = "done"
            self._req = None
            return [RequestEnd()]
        a, b = todo[0]
        self._req = (a, b)
        self._last_t = now
        self.stats.requests += 1
        return [RequestData(self.entry.id, a, b - a)]

    def on_data(self, log_id: int, ofs: int, count: int, data: bytes, now: float) -> tuple[list[Write], list[Request]]:
        """One LOG_DATA: the bytes to write and the requests to send."""
        if self.state != "running" or log_id != self.entry.id:
            return [], []
        self.stats.packets += 1
        count = max(0, min(int(count), LOG_DATA_CHUNK, len(data)))
        end = ofs + count
        writes: list[Write] = []
        keep_end = min(end, self.size)
        if end > keep_end:
            self.stats.beyond_size_bytes += end - max(ofs, keep_end)
        new = self.have.add(ofs, keep_end) if keep_end > ofs else []
        for a, b in new:
            writes.append(Write(a, bytes(data[a - ofs:b - ofs])))
        got = sum(b - a for a, b in new)
        self.stats.duplicate_bytes += (keep_end - ofs) - got if keep_end > ofs else 0
        if got:
            self._stalls = 0
            self._last_t = now
        req = self._req
        if req is None:
            return writes, []
        short = count < LOG_DATA_CHUNK and end < req[1]  # the vehicle's end of the log
        if end >= req[1] or short:
            if short and end < self.size and not self.have.missing_in(0, end):
                # everything up to the vehicle's end arrived: the log is shorter than listed
                self.state = "failed"
                self.failure = (f"the vehicle has {end} bytes of log {self.entry.id}, which it listed "
                                f"as {self.size} bytes")
                return writes, [RequestEnd()]
            if self.missing():
                self.stats.refills += 1
            return writes, self._next(now)
        return writes, []

    def poll(self, now: float) -> list[Request]:
        """Re-ask a request that brought nothing for ``idle_s``; give up after ``max_retries``."""
        if self.state != "running" or now - self._last_t < self.idle_s:
            return []
        self._stalls += 1
        if self._stalls > self.max_retries:
            self.state = "failed"
            self.failure = (f"the transfer stalled: nothing arrived for {self.idle_s:g} s after "
                            f"{self.max_retries} re-requests")
            return [RequestEnd()]
        self.stats.retries += 1
        return self._next(now)
