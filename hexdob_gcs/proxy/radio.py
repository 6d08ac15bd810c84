"""Sans-IO air channel of a radio: frames wait in the radio's buffer, then take the air in turn.

A frame of ``n`` bytes occupies the air for ``(n + frame_overhead_bytes) * 8 / rate_bps``
seconds; frames of one direction go FIFO, so a stream faster than the air rate fills the
buffer and each frame waits behind the ones before it, as on a real telemetry radio (its
queueing delay grows to ``queue_bytes * 8 / rate_bps`` before the buffer overflows; the
buffer itself, drop-tail, is checked by :class:`~hexdob_gcs.proxy.core.FaultChannel`).

Full duplex, each direction has its own :class:`AirChannel`. Half duplex (a SiK radio's
time-division multiplexing) both share one, and take turns:

* the direction holding the channel keeps it while it has a frame ready and its window
  (``window_s``) lasts; with nothing ready it yields at once (as SiK sends a zero-length
  packet to hand its window over);
* once its window is over and the other direction has a frame waiting, the channel
  changes direction; every change costs ``turnaround_s`` of silence;
* a frame that starts inside the window may end after it (SiK sends only what fits; the
  difference is at most one frame's air time).

Decisions are taken in time order and only up to the ``now`` of :meth:`AirChannel.advance`
(every frame that arrived by then is known), so the schedule is causal and the same input
gives the same schedule. The channel reads no clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any


@dataclass(slots=True)
class AirFrame:
    """A frame in a radio's buffer: ``size`` bytes of it count against the buffer."""

    direction: str
    arrival_s: float
    size: int
    air_s: float
    payload: Any = None


@dataclass(slots=True)
class AirStats:
    """What went over the air in one direction."""

    frames: int = 0
    bytes: int = 0
    air_time_s: float = 0.0
    queue_max_bytes: int = 0
    queue_delay_sum_s: float = 0.0
    queue_delay_max_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        mean = self.queue_delay_sum_s / self.frames if self.frames else 0.0
        return {
            "air_frames": self.frames,
            "air_bytes": self.bytes,
            "air_time_s": round(self.air_time_s, 6),
            "queue_max_bytes": self.queue_max_bytes,
            "queue_delay_mean_ms": round(mean * 1e3, 3),
            "queue_delay_max_ms": round(self.queue_delay_max_s * 1e3, 3),
        }


@dataclass(slots=True)
class _Direction:
    pending: deque[AirFrame] = field(default_factory=deque)
    pending_bytes: int = 0
    on_air_end_s: float = -math.inf  # the frame on the air (its bytes are still in the buffer)
    on_air_size: int = 0
    stats: AirStats = field(default_factory=AirStats)


class AirChannel:
    """One air channel used by ``directions`` (one: full duplex; two: half duplex).

    Parameters
    ----------
    directions
        The directions that share it.
    turnaround_s
        Silence each time the channel changes direction (half duplex).
    window_s
        How long a direction keeps the channel while the other has a frame waiting.
    """

    def __init__(self, directions: tuple[str, ...], turnaround_s: float = 0.0, window_s: float = 0.0) -> None:
        self.directions = directions
        self.turnaround_s = turnaround_s
        self.window_s = window_s
        self.dirs = {d: _Direction() for d in directions}
        self.free_s = -math.inf  # when the frame on the air ends
        self.holder: str | None = None
        self.window_start_s = -math.inf
        self.turnarounds = 0

    # -- the buffer -----------------------------------------------------------------

    def queued_bytes(self, direction: str, t_s: float) -> int:
        """Bytes of ``direction`` in the radio's buffer at ``t_s`` (waiting, or still on the air)."""
        d = self.dirs[direction]
        return d.pending_bytes + (d.on_air_size if d.on_air_end_s > t_s else 0)

    def queued_frames(self, direction: str) -> int:
        return len(self.dirs[direction].pending)

    def offer(self, frame: AirFrame) -> None:
        """Put a frame in its direction's buffer (call :meth:`advance` up to its arrival first)."""
        d = self.dirs[frame.direction]
        d.pending.append(frame)
        d.pending_bytes += frame.size
        depth = self.queued_bytes(frame.direction, frame.arrival_s)
        if depth > d.stats.queue_max_bytes:
            d.stats.queue_max_bytes = depth

    def stats(self, direction: str) -> AirStats:
        return self.dirs[direction].stats

    # -- the schedule ---------------------------------------------------------------

    def _earliest(self, direction: str) -> float:
        """When the first waiting frame of ``direction`` could start (it has one)."""
        first = self.dirs[direction].pending[0]
        start = max(self.free_s, first.arrival_s)
        if self.holder is not None and direction != self.holder:
            start = max(start, self.free_s + self.turnaround_s)
        return start

    def _choose(self) -> tuple[str, float] | None:
        """The next frame to go on the air: its direction and start time, or None."""
        starts = {d: self._earliest(d) for d in self.directions if self.dirs[d].pending}
        if len(starts) <= 1:
            return next(iter(starts.items()), None)
        h = self.holder
        if h is None:
            d = min(starts, key=lambda k: (starts[k], self.directions.index(k)))
            return d, starts[d]
        o = next(d for d in self.directions if d != h)
        window_end = self.window_start_s + self.window_s
        h_ready = self.dirs[h].pending[0].arrival_s <= self.free_s
        if h_ready and self.free_s < window_end:
            return h, starts[h]  # inside its window the holder keeps the channel
        if self.free_s >= window_end and self.dirs[o].pending[0].arrival_s <= starts[h]:
            return o, starts[o]  # its window is over and the other is waiting: hand over
        return (h, starts[h]) if starts[h] <= starts[o] else (o, starts[o])

    def next_start_s(self) -> float | None:
        """When the next frame goes on the air (None: the buffers are empty)."""
        choice = self._choose()
        return None if choice is None else choice[1]

    def advance(self, now_s: float) -> list[tuple[AirFrame, float, float]]:
        """Put on the air every frame whose turn comes by ``now_s``: ``[(frame, start_s, end_s)]``."""
        out: list[tuple[AirFrame, float, float]] = []
        while True:
            choice = self._choose()
            if choice is None or choice[1] > now_s:
                return out
            name, start = choice
            d = self.dirs[name]
            frame = d.pending.popleft()
            d.pending_bytes -= frame.size
            if name != self.holder:
                if self.holder is not None:
                    self.turnarounds += 1
                self.holder = name
                self.window_start_s = start
            elif start >= self.window_start_s + self.window_s:
                self.window_start_s = start  # nobody else wanted it: a fresh window
            end = start + frame.air_s
            self.free_s = end
            d.on_air_end_s, d.on_air_size = end, frame.size
            st = d.stats
            st.frames += 1
            st.bytes += frame.size
            st.air_time_s += frame.air_s
            wait = start - frame.arrival_s
            st.queue_delay_sum_s += wait
            st.queue_delay_max_s = max(st.queue_delay_max_s, wait)
            out.append((frame, start, end))

    def absorb(self, old: AirChannel) -> None:
        """Take over the buffers and air time of ``old`` (a profile switch changed the layout)."""
        for name, od in old.dirs.items():
            if name in self.dirs:
                self.dirs[name] = od
        self.free_s = max(self.free_s, old.free_s)
