"""Measure the link in flight, all the time, from what it carries (sans-IO).

:class:`LinkMeter` is pure: the hub feeds it every decoded message of the vehicle with
its arrival time (``time.monotonic``, s) and the MAVLink sequence number when the
backend has one, and the bytes each direction carried; the backend asks it when a
TIMESYNC request is due and for the ``ts1`` to send. It does no I/O, reads no clock and
never raises on what comes from the wire. :meth:`LinkMeter.quality` gives a frozen
:class:`~hexdob_gcs.types.LinkQuality`.

What it measures, and on what:

- **Round trip** from TIMESYNC (``tc1 = 0``, ``ts1`` = the app's clock in ns, about
  1 Hz; PX4, ArduPilot and the bundled SITL answer with ``tc1`` = their boot clock in
  ns and ``ts1`` echoed). Answers are paired by ``ts1``; unknown, duplicated and stale
  answers (older than :data:`TIMESYNC_STALE_S`) are counted and dropped. The vehicle's
  own requests (``tc1 = 0`` from the vehicle: ArduPilot sends them) are counted and
  *not answered*: the app needs none of it, ArduPilot only logs the figure, and it
  keeps the uplink for targets (the MAVSDK backend's library may answer them itself).
  The current RTT is the median of the last three answers; after an answer that moved
  by more than the threshold, a confirming request goes out at once
  (:data:`CONFIRM_AFTER_S`), so a step is followed within about two seconds.
- **Clock offset** (vehicle − ground) from the three lowest-RTT answers of the last
  minute, each split RTT/2 each way. A vehicle clock that jumps (reboot, or a bogus
  ``tc1``) is believed after two answers agree on the new timeline.
- **Downlink one-way age** of each state (LOCAL_POSITION_NED, ATTITUDE_QUATERNION,
  ATTITUDE, HIGHRES_IMU): arrival − the vehicle's stamp mapped through the offset.
  Without a TIMESYNC answer: the excess of arrival − stamp over its minimum of the last
  30 s, plus ``assumed_floor_s`` ("relative to the fastest frame", said in ``note``).
- **Uplink** of each TIMESYNC request: the vehicle's ``tc1`` on the ground clock minus
  the send time, i.e. RTT − that answer's own downlink. With the offset from the
  lowest-RTT answers this separates a change in one direction once the offset is known;
  where there is no offset (the vehicle clock is not wall time) it is RTT/2, said so.
- **Vehicle clock rate**: a lockstep or sped-up SITL stamps its messages with simulated
  time. When the stamps' rate differs from the wall clock by more than
  :data:`RATE_TOLERANCE` (5 %), or before 2 s of stamps were seen, one-way ages are
  reported unavailable with a note; the RTT (ground clock only) stays valid.
- **Jitter** (p95 − p50 of each stream's one-way age), **loss** (sequence-number gaps of
  the vehicle's frames; per stream, missing stamps against the stream's own interval),
  **bytes/s** each way.
- **Change detector**: every :data:`EVAL_EVERY_S` of feed time (and on each TIMESYNC answer) the current (RTT,
  downlink, uplink) is compared with the last published one; a move beyond
  ``max(threshold_s, threshold_rel × old)`` (or a change of source) increases
  :attr:`LinkMeter.revision`.

All windows are on the arrival clock, so a test feeds it synthetic time.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from hexdob_gcs.types import LinkQuality

__all__ = ["AGE_STREAMS", "LinkMeter", "LinkQuality", "quantile"]

#: State messages whose one-way age is measured: name -> (stamp field, seconds per unit).
AGE_STREAMS: dict[str, tuple[str, float]] = {
    "LOCAL_POSITION_NED": ("time_boot_ms", 1e-3),
    "ATTITUDE_QUATERNION": ("time_boot_ms", 1e-3),
    "ATTITUDE": ("time_boot_ms", 1e-3),
    "HIGHRES_IMU": ("time_usec", 1e-6),
}
TIMESYNC_PERIOD_S = 1.0
TIMESYNC_STALE_S = 10.0
CONFIRM_AFTER_S = 0.2
MAX_PENDING = 64
RTT_SAMPLES = 3  # the current RTT: median of this many latest answers
RTT_WINDOW_S = 60.0  # p95 and the offset's lowest-RTT answers
OFFSET_BEST = 3
OFFSET_SLACK_S = 0.05
DOWN_WINDOW_S = 1.0  # the current one-way age
JITTER_WINDOW_S = 3.0
LOSS_WINDOW_S = 10.0
BASE_WINDOW_S = 30.0  # the fallback's fastest frame
BYTES_WINDOW_S = 5.0
RATE_WINDOW_S = 10.0
RATE_MIN_SPAN_S = 2.0
RATE_TOLERANCE = 0.05
EVAL_EVERY_S = 0.25
STREAM_SAMPLES = 4096
MAX_WINDOW_SAMPLES = 400
REBOOT_BACKSTEP_S = 1.0
TIME_JUMP_S = 10.0
JUMP_CONFIRM = 3
_MAX_BOOT_TIME_S = 1.0e8  # a stamp beyond this is an epoch time, not time since boot
_MAX_INT64 = (1 << 63) - 1

NO_TIMESYNC_NOTE = "no TIMESYNC answer: one-way ages from timestamps only, relative to the fastest frame"
NAN = math.nan


def quantile(values: Iterable[float], q: float) -> float:
    """The ``q`` quantile (0..1, linear between ranks) of ``values``; NaN when empty."""
    xs = sorted(values)
    if not xs:
        return NAN
    pos = q * (len(xs) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def _finite(v: float) -> bool:
    return math.isfinite(v)


def _as_int(v: Any) -> int | None:
    """A wire integer, or None for anything that is not one (float NaN, text, huge)."""
    if isinstance(v, bool):
        return None
    if isinstance(v, float):
        if not math.isfinite(v) or v != int(v):
            return None
        v = int(v)
    if not isinstance(v, int) or not -_MAX_INT64 <= v <= _MAX_INT64:
        return None
    return v


class _Buckets:
    """Sums per time bucket over a sliding window (bytes; received/lost frames)."""

    def __init__(self, bucket_s: float, window_s: float) -> None:
        self.bucket_s = bucket_s
        self.window_s = window_s
        self._b: deque[list[float]] = deque()
        self.first_s = NAN

    def add(self, t_s: float, a: float, b: float = 0.0) -> None:
        buckets = self._b
        if not _finite(self.first_s):
            self.first_s = t_s
        if not buckets or t_s >= buckets[-1][0] + self.bucket_s:
            buckets.append([t_s, 0.0, 0.0])
            while buckets and buckets[0][0] < t_s - self.window_s - self.bucket_s:
                buckets.popleft()
        last = buckets[-1]
        last[1] += a
        last[2] += b

    def sums(self, now_s: float) -> tuple[float, float, float]:
        """(sum a, sum b, span s) of the buckets within the window before ``now_s``."""
        start = now_s - self.window_s
        a = b = 0.0
        first = math.inf
        for t, x, y in self._b:
            if t >= start:
                a += x
                b += y
                first = min(first, t)
        if not math.isfinite(first):
            return 0.0, 0.0, 0.0
        span = max(self.bucket_s, now_s - max(start, self.first_s))
        return a, b, span


@dataclass(slots=True)
class _Sync:
    """One TIMESYNC answer paired with its request (ground times s, vehicle time s)."""

    sent_s: float
    arrival_s: float
    vehicle_s: float

    @property
    def rtt_s(self) -> float:
        return self.arrival_s - self.sent_s

    @property
    def offset_s(self) -> float:
        return self.vehicle_s - 0.5 * (self.sent_s + self.arrival_s)


class _Timesync:
    """TIMESYNC requests in flight, answers, and the clock offset's timeline."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.pending: dict[int, float] = {}
        self.rtts: deque[tuple[float, float]] = deque(maxlen=512)  # (arrival, rtt): ground only
        self.syncs: deque[_Sync] = deque(maxlen=512)  # on one vehicle timeline
        self.candidates: list[_Sync] = []
        self.next_due_s = -math.inf
        self.confirming = False
        self.counts = {"sent": 0, "answered": 0, "unknown": 0, "stale": 0, "vehicle_requests": 0, "bad": 0,
                       "clock_jumps": 0}

    def request(self, sent_s: float) -> int:
        ts1 = int(round(sent_s * 1e9))
        while ts1 in self.pending:
            ts1 += 1
        self._prune(sent_s)
        self.pending[ts1] = sent_s
        self.counts["sent"] += 1
        self.next_due_s = sent_s + self.period_s
        return ts1

    def _prune(self, now_s: float) -> None:
        for k, t in list(self.pending.items()):
            if t < now_s - TIMESYNC_STALE_S or len(self.pending) >= MAX_PENDING:
                del self.pending[k]
                self.counts["stale"] += 1

    def answer(self, arrival_s: float, tc1: int, ts1: int) -> _Sync | None:
        sent = self.pending.pop(ts1, None)
        if sent is None:
            self.counts["unknown"] += 1
            return None
        if not 0.0 <= arrival_s - sent <= TIMESYNC_STALE_S:
            self.counts["stale"] += 1
            return None
        self.counts["answered"] += 1
        self.rtts.append((arrival_s, arrival_s - sent))
        return _Sync(sent, arrival_s, tc1 * 1e-9)

    def offset(self, now_s: float) -> float:
        """Vehicle − ground clock from the lowest-RTT answers of the window; NaN if none."""
        recent = [s for s in self.syncs if s.arrival_s >= now_s - RTT_WINDOW_S]
        if not recent:
            return NAN
        best = sorted(recent, key=lambda s: s.rtt_s)[:OFFSET_BEST]
        return quantile((s.offset_s for s in best), 0.5)

    def place(self, sync: _Sync) -> None:
        """Add an answer to the offset's timeline, or hold it as a jump candidate until a
        second one agrees (then the new timeline replaces the old)."""
        est = self.offset(sync.arrival_s)
        if not _finite(est) or self._agrees(sync, est):
            self.candidates.clear()
            self.syncs.append(sync)
            return
        cands = self.candidates
        if cands and not self._agrees(sync, cands[-1].offset_s):
            cands.clear()
        cands.append(sync)
        if len(cands) >= 2:
            self.counts["clock_jumps"] += 1
            self.syncs.clear()
            self.syncs.extend(cands)
            cands.clear()

    @staticmethod
    def _agrees(sync: _Sync, offset_s: float) -> bool:
        return abs(sync.offset_s - offset_s) <= sync.rtt_s + OFFSET_SLACK_S

    def current_rtt(self, now_s: float) -> tuple[float, float]:
        """(median of the last answers, p95 over the window); NaN without recent answers."""
        recent = [r for t, r in self.rtts if t >= now_s - RTT_WINDOW_S]
        if not recent:
            return NAN, NAN
        return quantile(recent[-RTT_SAMPLES:], 0.5), quantile(recent, 0.95)


class _Stream:
    """One state stream's stamps: arrival − stamp (raw) per frame, the fastest frame per
    second, and per second the frames received and how far the stamps advanced (loss)."""

    def __init__(self) -> None:
        self.samples: deque[tuple[float, float]] = deque(maxlen=STREAM_SAMPLES)  # arrival, raw
        self.base: deque[tuple[float, float]] = deque()  # (bucket start, min raw) per second
        self.counts = _Buckets(1.0, LOSS_WINDOW_S)  # frames received, stamp advance (s)
        self.gaps: deque[float] = deque(maxlen=128)  # between consecutive new stamps (s)
        self.seen: deque[float] = deque(maxlen=64)
        self.seen_set: set[float] = set()
        self.last_stamp_s = NAN
        self.jumps: list[float] = []
        self.rate = _ClockRate()

    def add(self, arrival_s: float, stamp_s: float) -> bool:
        """Take one stamp; False when it is dropped: a duplicate, or off the stream's
        timeline (until :data:`JUMP_CONFIRM` in a row agree: then the stream starts afresh)."""
        last = self.last_stamp_s
        if _finite(last) and not last - REBOOT_BACKSTEP_S <= stamp_s <= last + TIME_JUMP_S:
            jumps = self.jumps
            if jumps and abs(stamp_s - jumps[-1]) > TIME_JUMP_S:
                jumps.clear()
            jumps.append(stamp_s)
            if len(jumps) < JUMP_CONFIRM:
                return False
            self.samples.clear()
            self.base.clear()
            self.seen.clear()
            self.seen_set.clear()
            self.rate.reset()
            last = NAN
        self.jumps.clear()
        if stamp_s in self.seen_set:
            return False  # a duplicated frame: not a sample, not a frame more
        if len(self.seen) == self.seen.maxlen:
            self.seen_set.discard(self.seen[0])
        self.seen.append(stamp_s)
        self.seen_set.add(stamp_s)
        advance = 0.0
        if _finite(last) and stamp_s > last:
            advance = stamp_s - last
            self.gaps.append(advance)
        self.last_stamp_s = stamp_s if not _finite(last) else max(stamp_s, last)
        self.counts.add(arrival_s, 1.0, advance)
        raw = arrival_s - stamp_s
        self.rate.add(arrival_s, stamp_s)
        self.samples.append((arrival_s, raw))
        base = self.base
        if not base or arrival_s >= base[-1][0] + 1.0:
            base.append((arrival_s, raw))
            while base and base[0][0] < arrival_s - BASE_WINDOW_S:
                base.popleft()
        elif raw < base[-1][1]:
            base[-1] = (base[-1][0], raw)
        return True

    def raws(self, now_s: float, window_s: float) -> list[float]:
        """arrival − stamp of the frames of the last ``window_s`` (at most
        :data:`MAX_WINDOW_SAMPLES`, evenly thinned: the cost stays bounded at any rate)."""
        start = now_s - window_s
        out = []
        for t, raw in reversed(self.samples):
            if t < start:
                break
            out.append(raw)
        if len(out) > MAX_WINDOW_SAMPLES:
            out = out[:: len(out) // MAX_WINDOW_SAMPLES + 1]
        return out

    def fastest(self) -> float:
        return min((b for _, b in self.base), default=NAN)

    def loss_and_rate(self, now_s: float) -> tuple[float, float]:
        """(fraction of frames missing against the stream's own interval, received Hz)."""
        got, advance, span = self.counts.sums(now_s)
        if got < 10 or len(self.gaps) < 5:
            return NAN, NAN
        q10 = quantile(self.gaps, 0.1)
        interval = quantile((g for g in self.gaps if 0.5 * q10 <= g <= 1.5 * q10), 0.5)
        if not (_finite(interval) and interval > 0.0 and advance > 0.0):
            return NAN, NAN
        return max(0.0, 1.0 - got / (advance / interval)), got / span


class _ClockRate:
    """The vehicle clock's rate against the arrival clock: the least delayed stamp of
    each half second, first against last over :data:`RATE_WINDOW_S`."""

    def __init__(self) -> None:
        self.points: deque[tuple[float, float, float]] = deque()  # (bucket start, arrival, stamp)

    def add(self, arrival_s: float, stamp_s: float) -> None:
        pts = self.points
        if not pts or arrival_s >= pts[-1][0] + 0.5:
            pts.append((arrival_s, arrival_s, stamp_s))
            while len(pts) > 2 and pts[1][0] < arrival_s - RATE_WINDOW_S:
                pts.popleft()
        elif arrival_s - stamp_s < pts[-1][1] - pts[-1][2]:
            pts[-1] = (pts[-1][0], arrival_s, stamp_s)

    def reset(self) -> None:
        self.points.clear()

    def rate(self) -> float:
        pts = self.points
        if len(pts) < 2 or pts[-1][1] - pts[0][1] < RATE_MIN_SPAN_S:
            return NAN
        return (pts[-1][2] - pts[0][2]) / (pts[-1][1] - pts[0][1])


class _SeqLoss:
    """Gaps in the vehicle's MAVLink sequence numbers, per second, over a window."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.buckets = _Buckets(1.0, LOSS_WINDOW_S)
        self.missing: dict[int, float] = {}  # seq -> when its gap was seen (a late frame may fill it)

    def add(self, t_s: float, seq: int) -> None:
        seq &= 0xFF
        lost = 0
        if self.last is not None:
            d = (seq - self.last) % 256
            if d == 0 or d > 128:  # a duplicate or a late frame: received; a late one fills its gap
                filled = self.missing.pop(seq, None) is not None
                self.buckets.add(t_s, 1.0 if filled or d != 0 else 0.0, -1.0 if filled else 0.0)
                return
            lost = d - 1
            if lost:
                for k in range(1, d):
                    self.missing[(self.last + k) & 0xFF] = t_s
                if len(self.missing) > 128:
                    for k in sorted(self.missing, key=self.missing.__getitem__)[:len(self.missing) - 128]:
                        del self.missing[k]
        self.missing.pop(seq, None)
        self.last = seq
        self.buckets.add(t_s, 1.0, float(lost))

    def fraction(self, now_s: float) -> float:
        got, lost, _ = self.buckets.sums(now_s)
        return lost / (got + lost) if got + lost > 0 else NAN


@dataclass(frozen=True, slots=True)
class _Estimate:
    """What the change detector compares: the current delays and their source."""

    rtt_s: float
    downlink_s: float
    uplink_s: float
    source: str


@dataclass(frozen=True, slots=True)
class _Delays:
    """One evaluation: the delays, their source and the per-stream ages."""

    estimate: _Estimate
    rtt_p95_s: float
    offset_s: float
    rate: float
    note: str
    ages: dict[str, list[float]]  # per stream, over the jitter window
    recent: dict[str, list[float]]  # per stream, over the current value's window


class LinkMeter:
    """Round trip, one-way delays, jitter, loss and throughput of one vehicle link.

    Sans-IO, in PX4 ``PositionControl`` style: feeders (:meth:`feed`,
    :meth:`timesync_request`, :meth:`note_rx_bytes`, :meth:`note_tx_bytes`), a question
    (:meth:`timesync_due`) and getters (:meth:`quality`, :attr:`revision`,
    :attr:`counts`). Every time is the ground's monotonic clock in seconds, given by the
    caller. See the module notes for what is measured from what.

    Parameters
    ----------
    timesync_period_s : float
        Interval between TIMESYNC requests (s; 1.0).
    threshold_s, threshold_rel : float
        The change detector: :attr:`revision` increases when RTT, downlink or uplink moved
        by more than ``max(threshold_s, threshold_rel * previous)`` (s; 0.010 and 0.25).
    assumed_floor_s : float
        Without TIMESYNC, the one-way age assumed for the fastest frame (s; 0.0).
    tx_bytes_known : bool
        False when the backend cannot count what it sends (MAVSDK): ``tx_bytes_per_s`` is
        NaN and the note says so.
    rx_bytes_note : str
        Said in the note about the received byte count (e.g. that it is an estimate).
    """

    def __init__(self, *, timesync_period_s: float = TIMESYNC_PERIOD_S, threshold_s: float = 0.010,
                 threshold_rel: float = 0.25, assumed_floor_s: float = 0.0, tx_bytes_known: bool = True,
                 rx_bytes_note: str = "") -> None:
        self._ts = _Timesync(float(timesync_period_s))
        self.threshold_s = float(threshold_s)
        self.threshold_rel = float(threshold_rel)
        self.assumed_floor_s = float(assumed_floor_s)
        self.tx_bytes_known = tx_bytes_known
        self.rx_bytes_note = rx_bytes_note
        self._streams: dict[str, _Stream] = {}
        self._seq: _SeqLoss | None = None
        self._rx = _Buckets(0.5, BYTES_WINDOW_S)
        self._tx = _Buckets(0.5, BYTES_WINDOW_S)
        self._last_arrival_s = -math.inf
        self._next_eval_s = -math.inf
        self._published: _Estimate | None = None
        #: increases whenever the delay estimate moved beyond the threshold (or its source changed)
        self.revision = 0
        #: the latest changes: (feed time s, revision, the estimate's one-line text)
        self.changes: deque[tuple[float, int, str]] = deque(maxlen=32)
        self.bad_messages = 0

    # -- feeders ---------------------------------------------------------------------

    def timesync_due(self, now_s: float) -> bool:
        """Whether a TIMESYNC request should go out now (every period, or at once to
        confirm an answer that moved)."""
        return now_s >= self._ts.next_due_s

    def timesync_request(self, sent_s: float) -> int:
        """Record a TIMESYNC request sent at ``sent_s`` (s); the ``ts1`` to put in it (ns)."""
        return self._ts.request(float(sent_s))

    def note_rx_bytes(self, t_s: float, n: int) -> None:
        """``n`` bytes received from the link at ``t_s`` (everything it carried)."""
        if _finite(t_s) and n > 0:
            self._rx.add(t_s, float(n))

    def note_tx_bytes(self, t_s: float, n: int) -> None:
        """``n`` bytes sent on the link at ``t_s``."""
        if _finite(t_s) and n > 0:
            self._tx.add(t_s, float(n))

    def feed(self, arrival_s: float, mtype: str, msg: Any, seq: int | None = None) -> None:
        """Take one decoded message of the vehicle, arrived at ``arrival_s`` (s).

        ``seq`` is its MAVLink sequence number when the backend has it. Never raises on
        what comes from the wire: a field that is not what MAVLink says is counted in
        :attr:`bad_messages` and the message skipped.
        """
        try:
            if not _finite(arrival_s):
                raise ValueError("arrival time not finite")
            self._last_arrival_s = max(self._last_arrival_s, arrival_s)
            if seq is not None:
                s = _as_int(seq)
                if s is not None:
                    if self._seq is None:
                        self._seq = _SeqLoss()
                    self._seq.add(arrival_s, s)
            if mtype == "TIMESYNC":
                self._on_timesync(arrival_s, msg)
            elif mtype in AGE_STREAMS:
                self._on_stamp(arrival_s, mtype, msg)
            if arrival_s >= self._next_eval_s:
                self._next_eval_s = arrival_s + EVAL_EVERY_S
                self._evaluate(arrival_s)
        except (AttributeError, TypeError, ValueError, OverflowError, ZeroDivisionError):
            self.bad_messages += 1

    def _on_timesync(self, arrival_s: float, msg: Any) -> None:
        tc1, ts1 = _as_int(getattr(msg, "tc1", None)), _as_int(getattr(msg, "ts1", None))
        ts = self._ts
        if tc1 is None or ts1 is None or tc1 < 0:
            ts.counts["bad"] += 1
            return
        if tc1 == 0:
            ts.counts["vehicle_requests"] += 1  # the vehicle's own request: not answered
            return
        before, _ = ts.current_rtt(arrival_s)
        sync = ts.answer(arrival_s, tc1, ts1)
        if sync is None:
            return
        ts.place(sync)
        if _finite(before) and abs(sync.rtt_s - before) > self._threshold(before) and not ts.confirming:
            ts.next_due_s = min(ts.next_due_s, arrival_s + CONFIRM_AFTER_S)
            ts.confirming = True
        else:
            ts.confirming = False
        self._evaluate(arrival_s)

    def _on_stamp(self, arrival_s: float, mtype: str, msg: Any) -> None:
        field, unit = AGE_STREAMS[mtype]
        v = _as_int(getattr(msg, field))
        if v is None or v < 0:
            raise ValueError(f"{mtype}.{field} is not a time stamp")
        stamp_s = v * unit
        if stamp_s > _MAX_BOOT_TIME_S:
            return  # an epoch time: not the vehicle's boot clock
        stream = self._streams.get(mtype)
        if stream is None:
            stream = self._streams[mtype] = _Stream()
        stream.add(arrival_s, stamp_s)

    # -- the change detector ---------------------------------------------------------

    def _threshold(self, previous_s: float) -> float:
        return max(self.threshold_s, self.threshold_rel * abs(previous_s))

    def _moved(self, old: _Estimate, new: _Estimate) -> bool:
        if old.source != new.source:
            return True
        for a, b in ((old.rtt_s, new.rtt_s), (old.downlink_s, new.downlink_s), (old.uplink_s, new.uplink_s)):
            if _finite(a) != _finite(b) or (_finite(a) and abs(b - a) > self._threshold(a)):
                return True
        return False

    def _evaluate(self, now_s: float) -> None:
        est = self._delays(now_s, full=False).estimate
        if self._published is None or self._moved(self._published, est):
            self.revision += 1
            self._published = est
            self.changes.append((now_s, self.revision, _estimate_text(est)))

    # -- getters ---------------------------------------------------------------------

    @property
    def counts(self) -> dict[str, int]:
        """TIMESYNC counts (sent, answered, unknown, stale, vehicle_requests, bad,
        clock_jumps) and the messages skipped as malformed."""
        return {**self._ts.counts, "bad_messages": self.bad_messages}

    def _clock_rate(self, now_s: float) -> float:
        rates = [r for r in (s.rate.rate() for s in self._streams.values()) if _finite(r)]
        if rates:
            return quantile(rates, 0.5)
        syncs = [s for s in self._ts.syncs if s.arrival_s >= now_s - RATE_WINDOW_S]
        if len(syncs) >= 3:
            a, b = syncs[0], syncs[-1]
            mid_a, mid_b = 0.5 * (a.sent_s + a.arrival_s), 0.5 * (b.sent_s + b.arrival_s)
            if mid_b - mid_a >= RATE_MIN_SPAN_S:
                return (b.vehicle_s - a.vehicle_s) / (mid_b - mid_a)
        return NAN

    def _mode(self, now_s: float, rtt_s: float, rate: float, offset_s: float) -> tuple[str, str]:
        """(source, note) of the one-way ages."""
        have_stamps = any(s.samples for s in self._streams.values())
        fallback = "rtt-only" if _finite(rtt_s) else "none"
        if _finite(rate) and abs(rate - 1.0) > RATE_TOLERANCE:
            return fallback, (f"vehicle clock runs at {rate:.2f}x the wall clock (a lockstep or sped-up SITL?): "
                              "one-way ages unavailable" + ("; the TIMESYNC RTT is on the ground clock and "
                                                            "stays valid, the uplink is half of it"
                                                            if _finite(rtt_s) else ""))
        if not _finite(rate):
            if not have_stamps and not _finite(rtt_s):
                return "none", "nothing measured yet"
            return fallback, "checking the vehicle clock's rate (2 s of time stamps): one-way ages not yet available"
        if _finite(offset_s):
            return "timesync", ""
        if not have_stamps:
            return fallback, "no time-stamped state from the vehicle: no one-way ages"
        floor = f" (+{self.assumed_floor_s * 1e3:g} ms assumed)" if self.assumed_floor_s else ""
        if self._ts.counts["sent"] == 0:
            return "timestamps", "no TIMESYNC sent: one-way ages from timestamps only, relative to the fastest frame" \
                + floor
        return "timestamps", NO_TIMESYNC_NOTE + floor

    def _ages(self, now_s: float, window_s: float, source: str, offset_s: float) -> dict[str, list[float]]:
        out: dict[str, list[float]] = {}
        for name, stream in self._streams.items():
            raws = stream.raws(now_s, window_s)
            if not raws:
                continue
            if source == "timesync":
                out[name] = [r + offset_s for r in raws]
            elif source == "timestamps":
                base = stream.fastest()
                out[name] = [r - base + self.assumed_floor_s for r in raws]
        return out

    def _uplink(self, now_s: float, source: str, rtt_s: float, offset_s: float) -> float:
        if source == "timesync":
            recent = [s for s in self._ts.syncs if s.arrival_s >= now_s - RTT_WINDOW_S][-RTT_SAMPLES:]
            return quantile(((s.vehicle_s - offset_s) - s.sent_s for s in recent), 0.5) if recent else NAN
        return 0.5 * rtt_s if _finite(rtt_s) else NAN

    def _delays(self, now_s: float, full: bool = True) -> _Delays:
        """The delays now; ``full``: also the ages over the jitter window (the change
        detector, run from :meth:`feed`, needs only the current values)."""
        rtt, p95 = self._ts.current_rtt(now_s)
        rate = self._clock_rate(now_s)
        offset = self._ts.offset(now_s)
        source, note = self._mode(now_s, rtt, rate, offset)
        recent = self._ages(now_s, DOWN_WINDOW_S, source, offset)
        if source == "timesync" and recent:
            lowest = min(min(a) for a in recent.values())
            if lowest < -(0.5 * rtt + OFFSET_SLACK_S):  # arrived before it was stamped: the offset is wrong
                source = "timestamps"
                note = ("the TIMESYNC clock disagrees with the states' stamps: one-way ages from timestamps only, "
                        "relative to the fastest frame")
                recent = self._ages(now_s, DOWN_WINDOW_S, source, offset)
        ages = self._ages(now_s, JITTER_WINDOW_S, source, offset) if full and recent else {}
        pooled = [a for xs in recent.values() for a in xs]
        down = quantile(pooled, 0.5) if pooled else NAN
        up = self._uplink(now_s, source, rtt, offset)
        if source != "timesync":
            offset = NAN
        return _Delays(_Estimate(rtt, down, up, source), p95, offset, rate, note, ages, recent)

    def quality(self, now_s: float | None = None) -> LinkQuality:
        """The link as measured up to ``now_s`` (default: the latest arrival fed)."""
        now = self._last_arrival_s if now_s is None or not _finite(now_s) else float(now_s)
        if not _finite(now):
            return LinkQuality(note="nothing measured yet", timesync_sent=self._ts.counts["sent"])
        d = self._delays(now)
        est = d.estimate
        jitters = [quantile(xs, 0.95) - quantile(xs, 0.5) for xs in d.ages.values() if len(xs) >= 10]
        streams: dict[str, float] = {}
        loss: dict[str, float] = {}
        rates: dict[str, float] = {}
        for name, stream in sorted(self._streams.items()):
            lost, hz = stream.loss_and_rate(now)
            if _finite(hz):
                loss[name], rates[name] = lost, hz
            if d.recent.get(name):
                streams[name] = _nonneg(quantile(d.recent[name], 0.5))
        rx, _, rx_span = self._rx.sums(now)
        tx, _, tx_span = self._tx.sums(now)
        notes = [n for n in (d.note, self.rx_bytes_note,
                             "" if self.tx_bytes_known else "the backend cannot count the bytes it sends",
                             "" if self._seq is not None else "no sequence numbers from the backend: no link loss")
                 if n]
        return LinkQuality(
            t_mono_s=now, rtt_s=est.rtt_s, rtt_p95_s=d.rtt_p95_s, downlink_s=_nonneg(est.downlink_s),
            uplink_s=_nonneg(est.uplink_s),
            jitter_s=max(jitters) if jitters else NAN, clock_offset_s=d.offset_s, vehicle_clock_rate=d.rate,
            loss_link=self._seq.fraction(now) if self._seq is not None else NAN, loss_streams=loss, rates_hz=rates,
            downlink_streams_s=streams, rx_bytes_per_s=rx / rx_span if rx_span > 0 else NAN,
            tx_bytes_per_s=(tx / tx_span if tx_span > 0 else NAN) if self.tx_bytes_known else NAN,
            timesync_sent=self._ts.counts["sent"], timesync_answered=self._ts.counts["answered"],
            source=est.source, note="; ".join(notes), revision=self.revision)


def _nonneg(v: float) -> float:
    """A one-way delay as reported: the offset's own error (up to half the lowest RTT, and
    a vehicle that stamps its answer late) can take the estimate a little below 0."""
    return max(0.0, v) if _finite(v) else v


def _estimate_text(e: _Estimate) -> str:
    def ms(v: float) -> str:
        return f"{v * 1e3:.0f} ms" if _finite(v) else "-"

    return f"rtt {ms(e.rtt_s)}, down {ms(e.downlink_s)}, up {ms(e.uplink_s)} [{e.source}]"
