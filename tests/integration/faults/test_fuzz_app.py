"""Fuzzing the app's receive path while it flies (bundled SITL in lockstep, ``connect``).

100 000 seeded items go into the pymavlink backend's receive path (``link._on_bytes``, the
function the UDP transport calls with each datagram; fed in-process, between the
vehicle's own datagrams, so that the vehicle's address stays the one the link answers):
random bytes, truncated frames, frames with flipped bits, frames with random message ids
and random payloads (CRC made valid), valid frames with wrong system or component ids,
and the vehicle's own state messages with values no vehicle sends (NaN, ±inf, 1e30,
zero quaternions, beyond the plausibility limits) and random times (backwards, zero,
huge) and random sequence numbers.

Accounting is exact, item by item. Before each item the app's parser holds nothing (the
vehicle's datagrams hold whole frames; an item that would leave a partial frame is
followed, in the same datagram, by 300 zero bytes of line noise that flush it). A
reference pymavlink parser fed the very same bytes says what the item contained: valid
frames, bad frames, garbage bytes. The app's counters must move by exactly that: the
codec's ``received``, ``bad_packets`` and ``garbage_bytes``; for the frames that came
through from the vehicle's ids, its message counts, and ``rejected_messages`` for every
one of the absurd state messages (and for nothing else); and not one vehicle state may
come of an item. Every target the app sends meanwhile is decoded from the wire and must
pass :func:`hexdob_gcs.flight.loop.target_problem`; the loop must keep running and the flight
(hold, then land) must complete.

Frames that spoof the vehicle with *plausible* values (its HEARTBEAT with another mode, its
clock going back) would rightly end the flight: they are the second test, which checks
that the take-over is clean.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.api import TakenOver, connect
from hexdob_gcs.types import VehicleState
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.timeout(600)]

N_ITEMS = 100_000
PER_STATE = 100  # items injected per vehicle state (10 ms of vehicle time)
SEED = 20240611
VEHICLE = (1, 1)
FLUSH = bytes(300)  # longer than any MAVLink frame (280 bytes)
# what a vehicle never reports (float32-packable)
ABSURD = [math.nan, math.inf, -math.inf, 1e30, -1e30, 3e38, -3e38, 1e7, -2e6]
STATE_KINDS = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HIGHRES_IMU")
# message types the hub uses or checks from the vehicle: random payloads of these from the
# vehicle's ids would be spoofing with plausible values (left to the take-over test) or be
# rejected by the hub's checks (the absurd kinds below count those)
SPOOF_TYPES = {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "COMMAND_ACK",
               "PARAM_VALUE", "AUTOPILOT_VERSION", "EXTENDED_SYS_STATE", "ATTITUDE", "DEBUG_VECT",
               "WIND", "WIND_COV", "TIMESYNC", "LOG_ENTRY", "LOG_DATA"}  # the hub (and the link meter) use these


@dataclass
class Item:
    kind: str
    data: bytes
    absurd_frames: set[bytes] = field(default_factory=set)  # whole frames that must be rejected


class Fuzzer:
    """Seeded generator of hostile items (see the module doc)."""

    KINDS = ("random_bytes", "truncated", "bit_flips", "random_id", "wrong_ids", "absurd_state",
             "absurd_attitude", "absurd_other")

    def __init__(self, seed: int) -> None:
        self.rnd = random.Random(seed)
        self.mav = mavlink2.MAVLink(None, 1, 1)
        self.ids = sorted(mavlink2.mavlink_map)

    # -- frames ----------------------------------------------------------------------
    def pack(self, msg: Any, src: tuple[int, int] = VEHICLE) -> bytes:
        self.mav.srcSystem, self.mav.srcComponent = src
        self.mav.seq = self.rnd.randrange(256)  # out-of-order sequence numbers
        return bytes(msg.pack(self.mav))

    def t_ms(self) -> int:
        return self.rnd.choice([0, 1, self.rnd.randrange(1 << 32), (1 << 32) - 1, self.rnd.randrange(10_000_000)])

    def f(self) -> float:
        return self.rnd.choice([self.rnd.uniform(-5, 5), 0.0, -0.0, self.rnd.choice(ABSURD)])

    def absurd(self) -> float:
        return self.rnd.choice(ABSURD)

    def state_msg(self) -> Any:
        """A state message of the vehicle with at least one value no vehicle sends."""
        kind = self.rnd.choice(STATE_KINDS)
        b = self.mav
        if kind == "LOCAL_POSITION_NED":
            v = [self.rnd.uniform(-50, 50) for _ in range(6)]
            i = self.rnd.randrange(6)  # x y z (limit 1e6 m) or vx vy vz (limit 500 m/s)
            v[i] = self.absurd() if self.rnd.random() < 0.7 else (self.rnd.choice([2e6, -5e6]) if i < 3
                                                                   else self.rnd.choice([600.0, -1e4]))
            return b.local_position_ned_encode(self.t_ms(), *v)
        if kind == "ATTITUDE_QUATERNION":
            q = [self.rnd.uniform(-1, 1) for _ in range(4)]
            rates = [self.rnd.uniform(-3, 3) for _ in range(3)]
            how = self.rnd.randrange(3)
            if how == 0:
                q = [0.0, 0.0, 0.0, 0.0] if self.rnd.random() < 0.5 else [1e-20, 0.0, -1e-20, 0.0]
            elif how == 1:
                q[self.rnd.randrange(4)] = self.rnd.choice([math.nan, math.inf, -math.inf])
            else:
                rates[self.rnd.randrange(3)] = self.rnd.choice([math.nan, 1e3, -1e30, math.inf])
            return b.attitude_quaternion_encode(self.t_ms(), *q, *rates)
        acc = [self.rnd.uniform(-20, 20) for _ in range(3)]
        acc[self.rnd.randrange(3)] = self.rnd.choice([math.nan, math.inf, -math.inf, 2500.0, -1e30])
        return b.highres_imu_encode(self.rnd.randrange(1 << 63), *acc, *(self.f() for _ in range(10)),
                                    self.rnd.randrange(1 << 16))

    def any_msg(self) -> Any:
        """Any message a vehicle or a GCS sends, with random (often absurd) values."""
        b, r = self.mav, self.rnd
        pick = r.randrange(9)
        if pick == 0:
            return b.heartbeat_encode(r.randrange(40), r.randrange(20), r.randrange(256), r.randrange(1 << 32),
                                      r.randrange(9))
        if pick == 1:
            return b.local_position_ned_encode(self.t_ms(), *(self.f() for _ in range(6)))
        if pick == 2:
            return b.attitude_quaternion_encode(self.t_ms(), *(self.f() for _ in range(7)))
        if pick == 3:
            return b.highres_imu_encode(r.randrange(1 << 63), *(self.f() for _ in range(13)), r.randrange(1 << 16))
        if pick == 4:
            return b.statustext_encode(r.randrange(256), bytes(r.randrange(256) for _ in range(50)))
        if pick == 5:
            return b.command_ack_encode(r.choice([400, 176, 511, 512, 31000]), r.randrange(256), 0, 0, 0, 0)
        if pick == 6:
            return b.param_value_encode(bytes(r.randrange(256) for _ in range(16)), self.f(), r.randrange(12),
                                        r.randrange(1 << 16), r.randrange(1 << 16))
        if pick == 7:
            return b.attitude_encode(self.t_ms(), *(self.f() for _ in range(6)))
        return b.debug_vect_encode(r.choice([b"WIND_TRUE", b"X", b"\xff" * 10]), r.randrange(1 << 63),
                                   self.f(), self.f(), self.f())

    def other_msg(self) -> Any:
        """A vehicle message with absurd values that does not reach the controller: ATTITUDE
        (the quaternion is used instead; the hub rejects an absurd one all the same),
        STATUSTEXT, SYS_STATUS, DEBUG_VECT of any name but WIND_TRUE (taken, unused)."""
        b, r = self.mav, self.rnd
        pick = r.randrange(4)
        if pick == 0:
            return b.attitude_encode(self.t_ms(), *(self.absurd() for _ in range(6)))
        if pick == 1:
            return b.statustext_encode(r.randrange(256), bytes(r.randrange(256) for _ in range(50)))
        if pick == 2:
            return b.sys_status_encode(*(r.randrange(1 << 32) for _ in range(3)), r.randrange(1 << 16),
                                       r.randrange(1 << 16), r.randrange(-32768, 32768), r.randrange(-128, 128),
                                       *(r.randrange(1 << 16) for _ in range(6)))
        return b.debug_vect_encode(bytes([r.randrange(65, 91)]) * r.randrange(1, 10), r.randrange(1 << 63),
                                   self.absurd(), self.absurd(), self.absurd())

    def raw_frame(self, msgid: int, payload: bytes, src: tuple[int, int]) -> bytes:
        """A MAVLink 2 frame with a valid CRC for ``msgid`` (random CRC_EXTRA when unknown)."""
        hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, self.rnd.randrange(256), src[0], src[1],
                          msgid & 0xFFFF, msgid >> 16)
        crc = mavlink2.x25crc(hdr[1:] + payload)
        cls = mavlink2.mavlink_map.get(msgid)
        crc.accumulate(struct.pack("B", cls.crc_extra if cls is not None else self.rnd.randrange(256)))
        return hdr + payload + struct.pack("<H", crc.crc)

    def wrong_src(self) -> tuple[int, int]:
        r = self.rnd
        return r.choice([(r.randrange(2, 256), 1), (1, r.choice([0, 2, 190, 255])), (r.randrange(256), r.randrange(256))]) \
            if r.random() < 0.9 else (0, 0)

    # -- items -----------------------------------------------------------------------
    def item(self) -> Item:
        r = self.rnd
        kind = r.choices(self.KINDS, weights=(10, 12, 12, 14, 14, 20, 8, 10))[0]
        if kind == "random_bytes":
            return Item(kind, bytes(r.randrange(256) for _ in range(r.randint(1, 300))))
        if kind == "truncated":
            frame = self.pack(self.state_msg(), VEHICLE) if r.random() < 0.5 else self.pack(self.any_msg(), self.wrong_src())
            return Item(kind, frame[: r.randrange(1, len(frame))])
        if kind == "bit_flips":
            # from the vehicle's ids only messages with absurd values: a frame the CRC cannot
            # tell from a good one must still never fly
            msg = self.state_msg() if r.random() < 0.5 else self.other_msg()
            frame = bytearray(self.pack(msg, VEHICLE) if r.random() < 0.5 else self.pack(self.any_msg(), self.wrong_src()))
            for bit in r.sample(range(8 * len(frame)), r.randint(1, 8)):  # distinct bits: never the frame itself
                frame[bit // 8] ^= 1 << (bit % 8)
            return Item(kind, bytes(frame))
        if kind == "random_id":
            msgid = r.choice(self.ids) if r.random() < 0.8 else r.randrange(1 << 24)
            cls = mavlink2.mavlink_map.get(msgid)
            src = self.wrong_src()
            if cls is not None and r.random() < 0.5 and cls.msgname not in SPOOF_TYPES:
                src = VEHICLE  # the vehicle's ids with a message the hub has no use for
            payload = bytes(r.randrange(256) for _ in range(r.randint(1, 255)))
            return Item(kind, self.raw_frame(msgid, payload, src))
        if kind == "wrong_ids":
            return Item(kind, self.pack(self.any_msg(), self.wrong_src()))
        if kind == "absurd_state":
            frame = self.pack(self.state_msg(), VEHICLE)
            return Item(kind, frame, {frame})
        if kind == "absurd_attitude":  # checked although the quaternion is used: rejected
            frame = self.pack(self.mav.attitude_encode(self.t_ms(), *(self.absurd() for _ in range(6))))
            return Item(kind, frame, {frame})
        msg = self.other_msg()
        frame = self.pack(msg, VEHICLE)
        return Item(kind, frame, {frame} if msg.get_type() == "ATTITUDE" else set())


class Reference:
    """A pymavlink parser that sees exactly the bytes of the items, as the app's parser does."""

    def __init__(self) -> None:
        self.mav = mavlink2.MAVLink(None, 0, 0)
        self.mav.robust_parsing = True

    def parse(self, data: bytes) -> tuple[list[Any], int, int, int]:
        """(valid messages, bad frames, garbage bytes, exceptions) in ``data``."""
        good: list[Any] = []
        bad = garbage = exc = 0
        try:
            out = self.mav.parse_buffer(data) or []
        except Exception:
            out, exc = [], 1
        for m in out:
            if m.get_type() == "BAD_DATA":
                if "prefix" in str(getattr(m, "reason", "")).lower():
                    garbage += len(getattr(m, "data", b"") or b"") or 1
                else:
                    bad += 1
            else:
                good.append(m)
        return good, bad, garbage, exc

    @property
    def pending(self) -> int:
        return int(self.mav.buf_len())


@dataclass
class Account:
    items: Counter[str] = field(default_factory=Counter)
    frames_valid: int = 0
    frames_bad: int = 0
    garbage_bytes: int = 0
    flushed: int = 0
    parser_exceptions: int = 0
    vehicle_ids_delivered: int = 0
    rejected_expected: int = 0
    foreign_delivered: int = 0
    ignored_by_design: Counter[str] = field(default_factory=Counter)
    mismatches: list[str] = field(default_factory=list)


def _counters(link: Any) -> tuple[int, int, int, int, int, int]:
    cs, hub = link.codec.stats, link.hub
    return (cs.received, cs.bad_packets, cs.garbage_bytes, hub.rejected_messages,
            sum(hub.message_counts.values()), hub.status.messages_received)


def inject(link: Any, fz: Fuzzer, ref: Reference, acc: Account, published: list[int]) -> None:
    """One item into the app's receive path, and its exact accounting."""
    item = fz.item()
    data = item.data
    good, bad, garbage, exc = ref.parse(data)
    if ref.pending:
        g2, b2, gb2, e2 = ref.parse(FLUSH)  # the line noise that closes a torn frame
        good, bad, garbage, exc = good + g2, bad + b2, garbage + gb2, exc + e2
        data += FLUSH
        acc.flushed += 1
    assert ref.pending == 0
    own = [m for m in good if (m.get_srcSystem(), m.get_srcComponent()) == VEHICLE]
    expect_rejected = sum(1 for m in own if bytes(m.get_msgbuf()) in item.absurd_frames)
    before, n_pub = _counters(link), published[0]
    link._on_bytes(data)
    after = _counters(link)
    got = tuple(a - b for a, b in zip(after, before, strict=True))
    want = (len(good), bad, garbage, expect_rejected + exc, len(own), len(own))
    if got != want or published[0] != n_pub:
        acc.mismatches.append(f"{item.kind} {data[:40].hex()}...: counters moved {got}, expected {want}; "
                              f"states published {published[0] - n_pub}")
    acc.items[item.kind] += 1
    acc.frames_valid += len(good)
    acc.frames_bad += bad
    acc.garbage_bytes += garbage
    acc.parser_exceptions += exc
    acc.vehicle_ids_delivered += len(own)
    acc.rejected_expected += expect_rejected
    acc.foreign_delivered += len(good) - len(own)
    for m in own:
        if bytes(m.get_msgbuf()) not in item.absurd_frames:
            acc.ignored_by_design[m.get_type()] += 1


async def test_fuzzing_the_receive_path_in_flight_is_counted_frame_by_frame(faults: Any,
                                                                           caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
    fz, ref, acc = Fuzzer(SEED), Reference(), Account()
    published = [0]
    async with SitlProcess(wind="calm", seed=31, lockstep=True, gcs=False) as sitl, \
            connect(sitl.client_url, clock="lockstep", on_exit="land") as v:
        link: Any = v.link
        targets = faults.TargetTap().attach(link, v.loop)
        await v.takeoff(1.5, settle_s=1.0)
        link.add_listener(lambda ev: published.__setitem__(0, published[0] + 1) if isinstance(ev, VehicleState) else None)
        n_targets0 = targets.count

        async def fuzz() -> None:
            sent = 0
            t = (await link.next_state(-math.inf, 10.0)).t_s
            while sent < N_ITEMS:
                for _ in range(min(PER_STATE, N_ITEMS - sent)):
                    inject(link, fz, ref, acc, published)
                    sent += 1
                t = (await link.next_state(t, 10.0)).t_s  # between two of the vehicle's states

        hold = asyncio.create_task(v.hold(N_ITEMS / PER_STATE * 0.01 + 3.0))
        fuzzer = asyncio.create_task(fuzz())
        await asyncio.wait_for(fuzzer, 400.0)
        st = await asyncio.wait_for(hold, 120.0)  # the flight goes on to the end of its hold
        assert st.completed
        assert v.loop.running and not v.taken_over
        stats = v.loop.stats()
        await v.land()
        n_fuzzed_targets = targets.count - n_targets0
    lines = [f"items {sum(acc.items.values())}: " + ", ".join(f"{k} {n}" for k, n in sorted(acc.items.items())),
             f"valid frames {acc.frames_valid} (from the vehicle's ids {acc.vehicle_ids_delivered}, foreign ids "
             f"{acc.foreign_delivered}), bad frames {acc.frames_bad}, garbage bytes {acc.garbage_bytes} "
             f"({acc.flushed} items closed by {acc.flushed * len(FLUSH)} bytes of line noise), parser "
             f"exceptions {acc.parser_exceptions}",
             f"rejected as malformed/implausible {acc.rejected_expected}; taken without effect on the flight "
             f"{sum(acc.ignored_by_design.values())}: " + ", ".join(
                 f"{k} {n}" for k, n in acc.ignored_by_design.most_common(4))
             + f" and {max(0, len(acc.ignored_by_design) - 4)} other message types "
             f"({sum(n for _, n in acc.ignored_by_design.most_common()[4:])} frames)",
             f"targets sent while fuzzed {n_fuzzed_targets}, invalid 0 of {targets.count}; loop errors "
             f"{stats['controller_errors']}, bad states {stats['bad_states']}; crashes 0"]
    print("fuzz: " + "\n      ".join(lines))
    assert sum(acc.items.values()) == N_ITEMS
    assert not acc.mismatches, f"{len(acc.mismatches)} items not accounted for exactly, e.g.\n" + "\n".join(acc.mismatches[:10])
    assert acc.rejected_expected > 10_000 and acc.frames_bad > 10_000 and acc.foreign_delivered > 5_000
    assert not targets.bad(), targets.bad()[:3]
    assert n_fuzzed_targets > N_ITEMS / PER_STATE * 0.9
    assert stats["controller_errors"] == 0 and stats["invalid_targets"] == 0
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == acc.parser_exceptions, [r.getMessage() for r in errors[:5]]


async def test_spoofing_the_vehicle_mid_flight_is_a_clean_take_over(faults: Any,
                                                                    caplog: pytest.LogCaptureFixture) -> None:
    """Its HEARTBEAT with another mode, then (second flight) its clock going back on three
    position messages in a row (one alone is dropped as late or spoofed, and counted): each
    is a take-over (someone else flies it, or it rebooted): no target after it, no exception,
    the loop still runs, and no mode command from the app."""
    caplog.set_level(logging.WARNING)
    fz = Fuzzer(SEED + 1)
    for spoof in ("heartbeat", "clock_back"):
        async with SitlProcess(wind="calm", seed=32, lockstep=True, gcs=False) as sitl, \
                connect(sitl.client_url, clock="lockstep", on_exit="land") as v:
            link: Any = v.link
            targets = faults.TargetTap().attach(link, v.loop)
            await v.takeoff(1.0, settle_s=0.5)
            hold = asyncio.create_task(v.hold(30.0))
            t = await faults.vehicle_seconds(link, 0.5)
            if spoof == "heartbeat":
                hb = link.hub.heartbeat
                # the vehicle "says" it is in HOLD (PX4 AUTO.LOITER), armed
                link._on_bytes(fz.pack(fz.mav.heartbeat_encode(hb.mav_type, 12, 128 | 29, 0x03040000, 4)))
            else:
                st = link.snapshot.state
                late = fz.pack(fz.mav.local_position_ned_encode(int((t - 5.0) * 1000), *st.position_ned_m,
                                                                 *st.velocity_ned_m_s))
                link._on_bytes(late)
                assert link.hub.time_jumps_unconfirmed == 1 and link.hub.reboots == 0 and not v.taken_over
                for k in (1, 2, 3):  # the new timeline, confirmed
                    link._on_bytes(fz.pack(fz.mav.local_position_ned_encode(
                        int((t - 5.0) * 1000) + 20 * k, *st.position_ned_m, *st.velocity_ned_m_s)))
            n = targets.count
            n_cmds = len(targets.commands)
            with pytest.raises(TakenOver):
                await asyncio.wait_for(hold, 10.0)
            await faults.vehicle_seconds(link, 1.0)
            assert targets.count == n, spoof
            assert v.loop.running and v.loop.handed_over
            assert not targets.bad()
            if spoof == "clock_back":
                assert link.hub.reboots == 1 and any(e.kind == "reboot" for e in v.events)
        assert not targets.mode_commands_since(n_cmds), spoof
        print(f"spoofed {spoof}: take-over '{v.taken_over[:80]}...', {targets.count - n} targets after it")
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]


async def test_a_torn_datagram_from_a_stranger_does_not_eat_the_vehicles_next_one() -> None:
    """A datagram is self-contained: the tail of a torn frame in one (a bad sender, a radio)
    must not swallow the start of the vehicle's next one (the UDP transport resets the
    parser after each datagram; before, 5 of these 6 heartbeats were lost)."""
    from hexdob_gcs.link import open_link
    from hexdob_gcs.types import Heartbeat

    loop = asyncio.get_running_loop()
    fz = Fuzzer(SEED + 2)
    async with open_link("udpin:127.0.0.1:0") as link:
        port = link.local_address[1]
        # count the datagrams the link is handed (each one call), to wait on them exactly
        fed, arrived = [0], asyncio.Event()
        inner = link.codec.feed

        def feed(data: bytes, **kw: Any) -> list[Any]:
            fed[0] += 1
            arrived.set()
            return inner(data, **kw)

        link.codec.feed = feed

        async def delivered(n: int) -> None:
            while fed[0] < n:
                arrived.clear()
                await asyncio.wait_for(arrived.wait(), 10.0)

        heard: list[Heartbeat] = []
        link.add_listener(lambda ev: heard.append(ev) if isinstance(ev, Heartbeat) else None)
        vehicle, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, remote_addr=("127.0.0.1", port))
        stranger, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, remote_addr=("127.0.0.1", port))
        sent = 0
        try:
            for _ in range(5):
                vehicle.sendto(fz.pack(fz.mav.heartbeat_encode(13, 12, 129, 0x00060000, 4)))
                stranger.sendto(fz.pack(fz.mav.statustext_encode(6, b"x" * 50), (7, 1))[:20])  # cut short
                sent += 2
                await delivered(sent)  # in order, one at a time
            vehicle.sendto(fz.pack(fz.mav.heartbeat_encode(13, 12, 129, 0x00060000, 4)))
            await delivered(sent + 1)
        finally:
            vehicle.close()
            stranger.close()
        assert len(heard) == 6, f"{6 - len(heard)} of the vehicle's 6 datagrams were eaten by torn ones"
