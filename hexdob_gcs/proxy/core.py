"""Sans-IO core of the fault proxy: frames in at a time, frames out at release times.

:class:`ProxyCore` owns one :class:`~hexdob_gcs.proxy.framing.FrameSplitter` and one
:class:`FaultChannel` per direction. It is fed ``(direction, t_s, bytes)``, cuts the bytes
into frames, decides each frame's fate and schedules it; the transport asks for what is
due (:meth:`ProxyCore.pop_due`) and when to ask next (:meth:`ProxyCore.next_release_s`).
It reads no clock (every call carries ``t_s``) and owns no socket, so a test drives it
frame by frame without sleeping, and the same seed and input give the same output.

Randomness comes from a seeded numpy ``Generator``: one child stream per direction and per
fault (loss, burst state, burst loss, corruption, duplication, delay, reordering). Every
frame takes exactly one draw from each of those streams whatever happens to it, so the
fate of the n-th frame of a direction under one fault depends only on the seed and n:
``loss30`` and ``loss30-jitter`` drop the very same frames, and a blackout does not shift
the loss pattern after it.

Per frame, in this order: blackout → independent loss → Gilbert–Elliott loss →
corruption → delay (fixed + jitter, FIFO if ``preserve_order``) → reordering hold-back →
duplication (the copy follows the original by ``duplicate_delay_s``). Garbage (bytes that
are not a frame) goes through the same channel (a lossy link loses it too) but is never
corrupted, and is counted apart from frames.

A direction with ``rate_bps`` is a radio (:mod:`hexdob_gcs.proxy.radio`): after the
blackout check a frame enters the radio's buffer (dropped, reason ``queue``, when it does
not fit in ``queue_bytes``), waits for its turn on the air, and takes the air for its
bytes plus ``frame_overhead_bytes`` at ``rate_bps``, whether the loss draws then lose it
on the air or not; the delay, jitter, reordering and duplication count from the end of
its air time plus ``air_latency_s``. Such a frame is scheduled when it goes on the air, so
:meth:`ProxyCore.feed` does not return it. The fixed delay follows the profile's delay
``steps`` on the clock of the blackouts.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hexdob_gcs.proxy.framing import (
    FrameSplitter,
    Kind,
    Unit,
    corruptible_bits,
    flip_bits,
    time_boot_ms,
)
from hexdob_gcs.proxy.profile import DIRECTIONS, DirectionFaults, FaultProfile
from hexdob_gcs.proxy.radio import AirChannel, AirFrame

BOTH = "both"
DROP_REASONS = ("blackout", "queue", "loss", "burst", "no_peer", "send_error", "overflow")
_BLOCK = 1024


class _Draws:
    """Uniform (or standard normal) numbers from a Generator, drawn in blocks (fast, same sequence)."""

    __slots__ = ("_gen", "_buf", "_i", "_normal")

    def __init__(self, gen: np.random.Generator, normal: bool = False) -> None:
        self._gen = gen
        self._normal = normal
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        if self._i >= len(self._buf):
            arr = self._gen.standard_normal(_BLOCK) if self._normal else self._gen.random(_BLOCK)
            self._buf = arr.tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v


class LogHistogram:
    """Counts of non-negative values in bins 1 % wide (relative), from 1 µs up; exact zero apart.

    Fixed memory whatever the run length; a percentile is within 1 % of the true value.
    """

    _MIN = 1e-6
    _LOG_STEP = math.log1p(0.01)

    def __init__(self) -> None:
        self.count = 0
        self.zeros = 0
        self.max = 0.0
        self._bins: dict[int, int] = {}

    def add(self, x: float) -> None:
        self.count += 1
        if x > self.max:
            self.max = x
        if x < self._MIN:
            self.zeros += 1
            return
        k = int(math.log(x / self._MIN) / self._LOG_STEP)
        self._bins[k] = self._bins.get(k, 0) + 1

    def quantile(self, q: float) -> float:
        """The q-quantile (0..1), 0.0 when empty."""
        if self.count == 0:
            return 0.0
        rank = q * (self.count - 1) + 1  # 1-based rank of the sample
        seen = self.zeros
        if rank <= seen:
            return 0.0
        for k in sorted(self._bins):
            seen += self._bins[k]
            if rank <= seen:
                lo = self._MIN * math.exp(k * self._LOG_STEP)
                return min(lo * math.sqrt(1.01), self.max)
        return self.max


@dataclass(slots=True)
class Release:
    """A unit to send at ``release_s`` (``seq`` breaks ties in arrival order)."""

    release_s: float
    seq: int
    data: bytes
    kind: Kind = Kind.FRAME
    copy: bool = False  # a duplicate
    corrupted_bits: int = 0  # bits this proxy flipped in it

    @property
    def is_frame(self) -> bool:
        return self.kind is not Kind.GARBAGE


class DirectionStats:
    """Counters of one direction (frames are MAVLink frames; garbage is counted in bytes)."""

    def __init__(self) -> None:
        self.frames_in = 0
        self.bytes_in = 0
        self.frames_out = 0
        self.bytes_out = 0
        self.garbage_bytes_in = 0
        self.garbage_bytes_out = 0
        self.garbage_chunks_dropped = 0
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        self.duplicated = 0
        self.reorder_held = 0
        self.reordered = 0
        self.corrupted = 0
        self.corrupted_bits = 0
        self.delayed = 0
        self.delay = LogHistogram()

    def as_dict(self, splitter: FrameSplitter) -> dict[str, Any]:
        sp = splitter.stats
        return {
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "bytes_in": self.bytes_in,
            "bytes_out": self.bytes_out,
            "dropped": dict(self.dropped),
            "dropped_total": sum(self.dropped.values()),
            "duplicated": self.duplicated,
            "reorder_held": self.reorder_held,
            "reordered": self.reordered,
            "corrupted": self.corrupted,
            "corrupted_bits": self.corrupted_bits,
            "delayed": self.delayed,
            "delay_p50_ms": round(self.delay.quantile(0.5) * 1e3, 3),
            "delay_p99_ms": round(self.delay.quantile(0.99) * 1e3, 3),
            "delay_max_ms": round(self.delay.max * 1e3, 3),
            "unknown_frames_in": sp.unknown_frames,
            "v1_frames_in": sp.v1_frames,
            "v2_frames_in": sp.v2_frames,
            "signed_frames_in": sp.signed_frames,
            "bad_crc_in": sp.bad_crc,
            "garbage_bytes_in": self.garbage_bytes_in,
            "garbage_bytes_out": self.garbage_bytes_out,
            "garbage_chunks_dropped": self.garbage_chunks_dropped,
        }


class FaultChannel:
    """The faults of one direction, with its release queue (see the module docstring).

    Parameters
    ----------
    faults : DirectionFaults
        What to inject.
    rng : numpy.random.Generator
        This direction's generator; the channel spawns its per-fault streams from it.
    """

    def __init__(self, faults: DirectionFaults, rng: np.random.Generator, name: str = "downlink") -> None:
        self.faults = faults
        self.name = name
        streams = rng.spawn(9)
        self._u_loss = _Draws(streams[0])
        self._u_burst_state = _Draws(streams[1])
        self._u_burst_loss = _Draws(streams[2])
        self._u_corrupt = _Draws(streams[3])
        self._u_corrupt_pos = _Draws(streams[4])
        self._u_dup = _Draws(streams[5])
        self._u_jitter = _Draws(streams[6])
        self._z_jitter = _Draws(streams[8], normal=True)
        self._u_reorder = _Draws(streams[7])
        self.burst_bad = False  # Gilbert-Elliott state
        self.stats = DirectionStats()
        self._queue: list[tuple[float, int, Release]] = []
        self._seq = 0
        self._fifo_floor_s = -math.inf
        self._max_release_s = -math.inf

    # -- scheduling -----------------------------------------------------------------

    def process(self, t_s: float, unit: Unit, blackout: bool, profile_s: float | None = None,
                air: AirChannel | None = None) -> list[Release]:
        """Decide the fate of one unit arriving at ``t_s``; return what was scheduled.

        ``profile_s`` is the time on the profile's clock (for the delay steps); ``air`` the
        radio's air channel when this direction is a radio (its frames are scheduled when
        they go on the air: :meth:`on_air`).
        """
        st = self.stats
        frame = unit.is_frame
        if frame:
            st.frames_in += 1
            st.bytes_in += len(unit.data)
        else:
            st.garbage_bytes_in += len(unit.data)
        # one draw per stream per unit, whatever happens (see the module docstring)
        u_loss = self._u_loss.next()
        u_state = self._u_burst_state.next()
        u_bloss = self._u_burst_loss.next()
        u_corrupt = self._u_corrupt.next()
        draws = (self._u_dup.next(), self._u_jitter.next(), self._z_jitter.next(), self._u_reorder.next())
        reason = self._loss_reason(blackout, u_loss, u_state, u_bloss)
        if air is not None and reason != "blackout":
            return self._to_air(t_s, unit, reason, u_corrupt, draws, profile_s, air)
        if reason is not None:
            self._count_drop(frame, reason)
            return []
        data, flipped = self._maybe_corrupt(unit, u_corrupt)
        return self._schedule(t_s, t_s, data, unit.kind, flipped, draws, self.faults.delay_at(profile_s))

    def _count_drop(self, frame: bool, reason: str) -> None:
        if frame:
            self.stats.dropped[reason] += 1
        else:
            self.stats.garbage_chunks_dropped += 1

    def _schedule(self, arrival_s: float, t_s: float, data: bytes, kind: Kind, flipped: int,
                  draws: tuple[float, float, float, float], delay_s: float) -> list[Release]:
        """Release a unit that leaves the link at ``t_s`` after its delay, jitter and hold-back (and its copy)."""
        f = self.faults
        u_dup, u_jit, z_jit, u_reorder = draws
        frame = kind is not Kind.GARBAGE
        release_s = self._release_time(t_s, u_jit, z_jit, u_reorder, frame, delay_s)
        out = [self._push(release_s, data, kind, False, flipped)]
        if frame:
            self._count_release(arrival_s, release_s)
        if u_dup < f.duplicate:
            out.append(self._push(release_s + f.duplicate_delay_s, data, kind, True, flipped))
            if frame:
                self.stats.duplicated += 1
        return out

    def _to_air(self, t_s: float, unit: Unit, reason: str | None, u_corrupt: float,
                draws: tuple[float, float, float, float], profile_s: float | None, air: AirChannel) -> list[Release]:
        """A unit into the radio's buffer (or dropped there when it does not fit)."""
        f = self.faults
        n = len(unit.data)
        if f.queue_bytes > 0 and air.queued_bytes(self.name, t_s) + n > f.queue_bytes:
            self._count_drop(unit.is_frame, "queue")
            return []
        if reason is not None:
            self._count_drop(unit.is_frame, reason)  # sent, and lost on the air
            payload = None
        else:
            data, flipped = self._maybe_corrupt(unit, u_corrupt)
            payload = (data, unit.kind, flipped, draws, f.delay_at(profile_s))
        air_s = (n + (f.frame_overhead_bytes if unit.is_frame else 0)) * 8.0 / f.rate_bps
        air.offer(AirFrame(self.name, t_s, n, air_s, payload))
        return []

    def on_air(self, frame: AirFrame, end_s: float) -> list[Release]:
        """A frame of this direction finished its air time at ``end_s``: schedule its release."""
        if frame.payload is None:
            return []  # lost on the air
        data, kind, flipped, draws, delay_s = frame.payload
        return self._schedule(frame.arrival_s, end_s + self.faults.air_latency_s, data, kind, flipped, draws, delay_s)

    def _loss_reason(self, blackout: bool, u_loss: float, u_state: float, u_bloss: float) -> str | None:
        """Why a unit is lost (``blackout``, ``loss``, ``burst``), None when it goes on; steps
        the Gilbert-Elliott burst state either way."""
        f = self.faults
        burst_lost = u_bloss < (f.burst_loss_bad if self.burst_bad else f.burst_loss_good)
        if self.burst_bad:
            self.burst_bad = not (u_state < f.burst_p_bad_good)
        else:
            self.burst_bad = u_state < f.burst_p_good_bad
        if blackout:
            return "blackout"
        if u_loss < f.loss:
            return "loss"
        if burst_lost:
            return "burst"
        return None

    def _maybe_corrupt(self, unit: Unit, u_corrupt: float) -> tuple[bytes, int]:
        """The unit's bytes after bit corruption (frames only) and the number of bits flipped."""
        f = self.faults
        if not (unit.is_frame and (u_corrupt < f.corrupt or f.corrupt_byte_rate > 0.0)):
            return unit.data, 0
        data, flipped = self._corrupt(unit, u_corrupt < f.corrupt)
        if flipped:
            self.stats.corrupted += 1
            self.stats.corrupted_bits += flipped
        return data, flipped

    def _release_time(self, t_s: float, u_jit: float, z_jit: float, u_reorder: float, frame: bool,
                      delay_s: float) -> float:
        """When a unit arriving at ``t_s`` leaves: delay, jitter, order kept or not, held back."""
        f = self.faults
        if not f.radio:
            delay_s += f.air_latency_s
        if f.jitter_s > 0.0:
            delay_s += (2.0 * u_jit - 1.0) * f.jitter_s if f.jitter_dist == "uniform" else z_jit * f.jitter_s
            delay_s = max(delay_s, 0.0)
        release_s = t_s + delay_s
        if f.preserve_order:
            release_s = max(release_s, self._fifo_floor_s)
            self._fifo_floor_s = release_s
        if u_reorder < f.reorder:
            release_s += f.reorder_hold_s
            if frame:
                self.stats.reorder_held += 1
        return release_s

    def _count_release(self, t_s: float, release_s: float) -> None:
        """A frame's delay and whether it overtakes an earlier one, in the statistics."""
        st = self.stats
        applied = release_s - t_s
        st.delay.add(applied)
        if applied > 0.0:
            st.delayed += 1
        if release_s < self._max_release_s:
            st.reordered += 1  # it overtakes at least one earlier frame
        else:
            self._max_release_s = release_s

    def _corrupt(self, unit: Unit, by_count: bool) -> tuple[bytes, int]:
        f = self.faults
        nbits = corruptible_bits(unit)
        u = self._u_corrupt_pos
        positions: list[int] = []
        if by_count:
            k = min(f.corrupt_bits, nbits)
            while len(positions) < k:  # k distinct positions
                p = int(u.next() * nbits)
                if p not in positions:
                    positions.append(p)
        if f.corrupt_byte_rate > 0.0:
            for byte in range(nbits // 8):
                if u.next() < f.corrupt_byte_rate:
                    positions.append(byte * 8 + int(u.next() * 8))
        if not positions:
            return unit.data, 0
        extra = (int(u.next() * nbits) for _ in range(64))
        return flip_bits(unit, positions, extra)

    def _push(self, release_s: float, data: bytes, kind: Kind, copy: bool, flipped: int) -> Release:
        rel = Release(release_s, self._seq, data, kind, copy, flipped)
        self._seq += 1
        heapq.heappush(self._queue, (release_s, rel.seq, rel))
        return rel

    # -- releasing ------------------------------------------------------------------

    def next_release_s(self) -> float | None:
        """When the earliest scheduled unit is due (None when nothing is queued)."""
        return self._queue[0][0] if self._queue else None

    def pop_due(self, now_s: float) -> list[Release]:
        """Every unit due at ``now_s``, in release order (then arrival order)."""
        q = self._queue
        out: list[Release] = []
        while q and q[0][0] <= now_s:
            out.append(heapq.heappop(q)[2])
        return out

    @property
    def queued(self) -> int:
        return len(self._queue)

    def note_sent(self, releases: Iterable[Release]) -> None:
        """The transport sent these."""
        st = self.stats
        for r in releases:
            if r.is_frame:
                st.frames_out += 1
                st.bytes_out += len(r.data)
            else:
                st.garbage_bytes_out += len(r.data)

    def note_dropped(self, releases: Iterable[Release], reason: str) -> None:
        """The transport could not send these (``no_peer``, ``send_error``, ``overflow``).

        ``duplicated`` and ``corrupted`` count frames that left the proxy, so an undelivered
        copy or corrupted frame is taken back out of them; an undelivered copy is not a
        dropped frame (its original is accounted for), so that once nothing is queued
        ``frames_in == frames_out - duplicated + dropped_total``.
        """
        st = self.stats
        for r in releases:
            if not r.is_frame:
                st.garbage_chunks_dropped += 1
                continue
            if r.copy:
                st.duplicated -= 1
                continue
            st.dropped[reason] += 1
            if r.corrupted_bits:
                st.corrupted -= 1
                st.corrupted_bits -= r.corrupted_bits


class ProxyCore:
    """Both directions, the blackout schedule and the vehicle clock (sans-IO).

    Parameters
    ----------
    profile : FaultProfile
        The faults.
    seed : int or numpy.random.Generator or None
        Seed (or generator) of every random draw; None draws fresh entropy.
    start_s : float
        Proxy time at start (s): blackouts with ``clock = "proxy"`` count from here.
    stream : dict, optional
        ``{"uplink": bool, "downlink": bool}``: stream mode (TCP) of each direction's input;
        datagram mode (UDP) by default.
    """

    def __init__(self, profile: FaultProfile, seed: int | np.random.Generator | None = 0, *,
                 start_s: float = 0.0, stream: dict[str, bool] | None = None) -> None:
        gen = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        gens = gen.spawn(len(DIRECTIONS))
        stream = stream or {}
        self.profile = profile
        self.start_s = start_s
        self.channels = {d: FaultChannel(profile.direction(d), g, d) for d, g in zip(DIRECTIONS, gens, strict=True)}
        self.air: dict[str, AirChannel] = {}  # direction -> its air channel (one shared when half duplex)
        self._air_layout(profile)
        self._old_turnarounds = 0
        self.now_s = start_s  # the latest time fed or asked about
        self.splitters = {d: FrameSplitter(stream=bool(stream.get(d, False))) for d in DIRECTIONS}
        # run-time blackouts, absolute proxy time: direction -> [(start_s, end_s)]
        self._runtime_blackouts: dict[str, list[tuple[float, float]]] = {d: [] for d in DIRECTIONS}
        self.vehicle_source: tuple[int, int] | None = None
        self.vehicle_origin_ms: int | None = None
        self._vehicle_offset_s = 0.0  # keeps the vehicle clock monotonic across a reboot
        self._vehicle_last_ms: int | None = None
        self.vehicle_time_s: float | None = None
        self.vehicle_reboots = 0
        self.last_feed_valid_frames = 0

    @property
    def uplink(self) -> FaultChannel:
        return self.channels["uplink"]

    @property
    def downlink(self) -> FaultChannel:
        return self.channels["downlink"]

    # -- input ----------------------------------------------------------------------

    def feed(self, direction: str, t_s: float, data: bytes) -> list[Release]:
        """Bytes that arrived at ``t_s`` for ``direction``; returns what was scheduled.

        ``last_feed_valid_frames`` then says how many CRC-valid frames the bytes held (the
        UDP transport learns its peer only from datagrams that hold one).
        """
        return self._process(direction, t_s, self.splitters[direction].feed(data))

    def flush(self, direction: str, t_s: float) -> list[Release]:
        """Stream mode: the connection closed; forward its incomplete tail as garbage."""
        return self._process(direction, t_s, self.splitters[direction].flush())

    def _process(self, direction: str, t_s: float, units: list[Unit]) -> list[Release]:
        ch = self.channels[direction]
        out: list[Release] = []
        valid = 0
        downlink = direction == "downlink"
        air = self.air.get(direction) if ch.faults.radio else None
        self.advance(t_s)
        for unit in units:
            if unit.kind is Kind.FRAME:
                valid += 1
                if downlink:
                    self._track_vehicle_time(unit)
            out.extend(ch.process(t_s, unit, self.in_blackout(direction, t_s), self.profile_time(t_s), air))
        self.advance(t_s)
        self.last_feed_valid_frames = valid
        return out

    # -- the radio ------------------------------------------------------------------

    def _air_layout(self, profile: FaultProfile) -> None:
        """One air channel per direction, or one shared (half duplex); buffered frames carry over."""
        radio = profile.radio
        if radio.half_duplex:
            shared = AirChannel(DIRECTIONS, radio.turnaround_s, radio.window_s)
            new = dict.fromkeys(DIRECTIONS, shared)
        else:
            new = {d: AirChannel((d,)) for d in DIRECTIONS}
        old = {id(a): a for a in self.air.values()}
        for a in old.values():
            self._old_turnarounds += a.turnarounds
            for channel in {id(n): n for n in new.values()}.values():
                channel.absorb(a)
        self.air = new

    def advance(self, now_s: float) -> None:
        """Put on the air every buffered frame whose turn comes by ``now_s`` (and schedule its release)."""
        self.now_s = max(self.now_s, now_s)
        for air in {id(a): a for a in self.air.values()}.values():
            for frame, _start, end in air.advance(now_s):
                self.channels[frame.direction].on_air(frame, end)

    def profile_time(self, t_s: float) -> float | None:
        """Proxy time ``t_s`` on the profile's clock (None: the vehicle clock has not started)."""
        if self.profile.clock == "vehicle":
            return self.vehicle_time_s
        return t_s - self.start_s

    def _track_vehicle_time(self, unit: Unit) -> None:
        ms = time_boot_ms(unit)
        if ms is None:
            return
        src = (unit.sysid, unit.compid)
        if self.vehicle_source is None:
            self.vehicle_source = src
            self.vehicle_origin_ms = ms
            self._vehicle_last_ms = ms
        elif src != self.vehicle_source:
            return
        last = self._vehicle_last_ms
        assert last is not None and self.vehicle_origin_ms is not None
        if ms + 1000 < last:  # went back by more than 1 s: the vehicle rebooted
            self.vehicle_reboots += 1
            self._vehicle_offset_s += (last - self.vehicle_origin_ms) / 1e3
            self.vehicle_origin_ms = ms
        elif ms < last:
            return  # a late (reordered) frame does not move the clock back
        self._vehicle_last_ms = ms
        self.vehicle_time_s = self._vehicle_offset_s + (ms - self.vehicle_origin_ms) / 1e3

    # -- blackouts ------------------------------------------------------------------

    def in_blackout(self, direction: str, t_s: float) -> bool:
        """Whether ``direction`` is blacked out at proxy time ``t_s``."""
        for start_s, end_s in self._runtime_blackouts[direction]:
            if start_s <= t_s < end_s:
                return True
        windows = self.profile.direction(direction).blackouts
        if not windows:
            return False
        if self.profile.clock == "vehicle":
            now = self.vehicle_time_s
            if now is None:
                return False
        else:
            now = t_s - self.start_s
        return any(start_s <= now < start_s + dur_s for start_s, dur_s in windows)

    def blackout(self, t_s: float, duration_s: float, direction: str = BOTH) -> None:
        """Black out ``direction`` (``uplink``, ``downlink`` or ``both``) from proxy time ``t_s``."""
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"blackout duration_s must be a positive number of seconds, got {duration_s!r}")
        for d in _directions(direction):
            windows = [w for w in self._runtime_blackouts[d] if w[1] > t_s]  # forget finished ones
            windows.append((t_s, t_s + duration_s))
            self._runtime_blackouts[d] = windows

    def set_profile(self, profile: FaultProfile) -> None:
        """Switch to another profile now; counters, random streams and queued frames stay."""
        self.profile = profile
        for d in DIRECTIONS:
            self.channels[d].faults = profile.direction(d)
        self._air_layout(profile)

    # -- output ---------------------------------------------------------------------

    def pop_due(self, direction: str, now_s: float) -> list[Release]:
        self.advance(now_s)
        return self.channels[direction].pop_due(now_s)

    def next_release_s(self, direction: str) -> float | None:
        """When to call :meth:`pop_due` next: the earliest release, or a radio's next frame on the air."""
        times = [self.channels[direction].next_release_s(), self.air[direction].next_start_s()]
        return min((t for t in times if t is not None), default=None)

    def stats(self) -> dict[str, Any]:
        """Counters per direction, plus the vehicle clock and the radio (plain data, JSON-ready)."""
        out: dict[str, Any] = {d: self.channels[d].stats.as_dict(self.splitters[d]) for d in DIRECTIONS}
        for d in DIRECTIONS:
            air = self.air[d]
            out[d]["queued"] = self.channels[d].queued + air.queued_frames(d)
            out[d].update(air.stats(d).as_dict())
            out[d]["queued_bytes"] = air.queued_bytes(d, self.now_s)
        shared = self.air["uplink"] is self.air["downlink"]
        out["radio"] = {"half_duplex": shared, "turnarounds": self._old_turnarounds + (
            self.air["uplink"].turnarounds if shared else 0)}
        out["vehicle_time_s"] = None if self.vehicle_time_s is None else round(self.vehicle_time_s, 3)
        out["vehicle_origin_ms"] = self.vehicle_origin_ms
        out["vehicle_reboots"] = self.vehicle_reboots
        return out


def _directions(direction: str) -> tuple[str, ...]:
    if direction == BOTH:
        return DIRECTIONS
    if direction in DIRECTIONS:
        return (direction,)
    raise ValueError(f"direction {direction!r} is not one of uplink, downlink, both")
