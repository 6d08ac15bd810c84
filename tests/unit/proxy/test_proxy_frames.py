"""The proxy's frame splitter on real pymavlink frames: MAVLink 1/2, signed, unknown ids, garbage."""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.generator.mavcrc import x25crc_slow

from hexdob_gcs.proxy.framing import (
    FrameSplitter,
    Kind,
    Unit,
    _undetected,
    corruptible_bits,
    crc16_mcrf4xx,
    flip_bits,
    split_all,
    time_boot_ms,
)


def _pieces() -> list[bytes]:
    from pymavlink.dialects.v10 import ardupilotmega as v1
    from pymavlink.dialects.v20 import ardupilotmega as v2

    m2, m1, ms = v2.MAVLink(None, 1, 1), v1.MAVLink(None, 1, 1), v2.MAVLink(None, 2, 1)
    ms.signing.secret_key, ms.signing.sign_outgoing, ms.signing.timestamp = b"x" * 32, True, 1
    att = m2.attitude_encode(9, 0.1, 0.2, 0.3, 0, 0, 0)
    return [att.pack(m2), m1.heartbeat_encode(6, 8, 0, 0, 4).pack(m1),
            m2.attitude_encode(10, 0, 0, 0, 0, 0, 0).pack(ms), att.pack(m2)[:-3],  # signed, truncated
            bytes([0xFD, 255, 0, 0]), bytes([0xFE])]


PIECES = _pieces()


def test_crc_is_mavlinks_crc16_mcrf4xx() -> None:
    rnd = random.Random(3)
    for n in range(0, 300, 7):
        data = bytes(rnd.getrandbits(8) for _ in range(n))
        assert crc16_mcrf4xx(data) == x25crc_slow(data).crc


def test_one_datagram_of_mixed_frames_is_cut_frame_by_frame(packer: Callable[..., Any],
                                                             unknown: Callable[..., bytes]) -> None:
    v2, v1, signed = packer(1, 1), packer(1, 1, version=1), packer(1, 1, key=b"k" * 32)
    parts = [v1.heartbeat(), b"\x00junk\x55", v2.attitude(5), signed.attitude(6), unknown(), v2.heartbeat()]
    data = b"".join(parts)
    sp = FrameSplitter()
    units = sp.feed(data)
    assert [u.data for u in units] == parts  # every byte, in order, cut where the frames are
    assert [u.kind for u in units] == [Kind.FRAME, Kind.GARBAGE, Kind.FRAME, Kind.FRAME, Kind.UNKNOWN, Kind.FRAME]
    assert [u.version for u in units] == [1, 0, 2, 2, 2, 2]
    assert units[3].signed and not units[2].signed
    assert len(units[3].data) == len(units[2].data) + 13  # the signature travels with its frame
    assert (units[2].sysid, units[2].compid, units[2].msgid) == (1, 1, 30)
    s = sp.stats
    assert (s.frames, s.v1_frames, s.v2_frames, s.signed_frames, s.unknown_frames, s.garbage_bytes) == (5, 1, 4, 1, 1, 6)


def test_truncated_frame_at_the_end_of_a_datagram_is_garbage(packer: Callable[..., Any]) -> None:
    p = packer()
    whole, cut = p.attitude(1), p.attitude(2)[:-5]
    units = split_all(whole + cut)
    assert [u.kind for u in units] == [Kind.FRAME, Kind.GARBAGE]
    assert units[1].data == cut


def test_stream_mode_holds_a_partial_frame_until_the_rest_arrives(packer: Callable[..., Any]) -> None:
    p = packer()
    frames = [p.attitude(i) for i in range(40)] + [p.heartbeat() for _ in range(10)]
    stream = b"".join(frames)
    rnd = random.Random(8)
    sp = FrameSplitter(stream=True)
    got: list[Unit] = []
    i = 0
    while i < len(stream):
        n = rnd.randint(1, 60)
        got += sp.feed(stream[i : i + n])
        i += n
    assert [u.data for u in got] == frames
    assert all(u.kind is Kind.FRAME for u in got) and sp.pending == 0


def test_a_frame_failing_its_crc_is_not_taken_and_the_next_one_is_found(packer: Callable[..., Any]) -> None:
    p = packer()
    bad = bytearray(p.attitude(1))
    bad[14] ^= 0x10  # payload bit: the CRC no longer matches
    good = p.attitude(2)
    sp = FrameSplitter()
    units = sp.feed(bytes(bad) + good)
    assert units[-1].data == good and units[-1].kind is Kind.FRAME
    assert b"".join(u.data for u in units) == bytes(bad) + good
    assert all(u.kind is Kind.GARBAGE for u in units[:-1]) and sp.stats.bad_crc >= 1


def test_a_false_start_byte_in_garbage_does_not_swallow_the_next_frame(packer: Callable[..., Any]) -> None:
    p = packer()
    good = p.attitude(3)
    # 0xFD claiming a 200-byte heartbeat: long enough to cover the real frame after it
    junk = bytes([0xFD, 200, 0, 0, 0, 1, 1, 0, 0, 0]) + b"\x11" * 3
    for stream in (False, True):
        units = split_all(junk + good + b"\x00" * 300, stream=stream)
        frames = [u for u in units if u.kind is Kind.FRAME]
        assert [u.data for u in frames] == [good], stream


def test_an_unknown_incompat_flag_is_not_a_frame(packer: Callable[..., Any]) -> None:
    raw = bytearray(packer().attitude(1))
    raw[2] = 0x02
    units = split_all(bytes(raw))
    assert all(u.kind is Kind.GARBAGE for u in units)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.binary(min_size=0, max_size=80), st.integers(0, 5)), max_size=30),
       st.booleans(), st.randoms(use_true_random=False))
def test_any_bytes_split_back_to_themselves(pieces: list[Any], stream: bool, rnd: random.Random) -> None:
    data = b"".join(p if isinstance(p, bytes) else PIECES[p] for p in pieces)
    sp = FrameSplitter(stream=stream)
    out: list[Unit] = []
    i = 0
    while i < len(data):
        n = rnd.randint(1, 50) if stream else len(data)
        out += sp.feed(data[i : i + n])
        i += n
    out += sp.flush()
    assert b"".join(u.data for u in out) == data
    assert sp.stats.garbage_bytes + sum(len(u.data) for u in out if u.is_frame) == len(data)


def test_time_boot_ms_is_read_from_the_frames_that_carry_it(packer: Callable[..., Any]) -> None:
    p = packer()
    (att,) = split_all(p.attitude(123456))
    (pos,) = split_all(p.local_position(789))
    (st_,) = split_all(p.pack(p.mav.system_time_encode(1_700_000_000_000_000, 4242)))
    (hb,) = split_all(p.heartbeat())
    (imu,) = split_all(p.imu(5_000_000))
    (zero,) = split_all(p.attitude(0))  # MAVLink 2 trims the zero bytes off the end: still reads
    assert time_boot_ms(att) == 123456 and time_boot_ms(pos) == 789 and time_boot_ms(st_) == 4242
    assert time_boot_ms(hb) is None and time_boot_ms(imu) is None and time_boot_ms(zero) == 0


def test_bit_flips_are_rejected_by_pymavlinks_crc(packer: Callable[..., Any], pymavlink_rx: Callable[[], Any],
                                                   unknown: Callable[..., bytes]) -> None:
    rnd = random.Random(11)
    p, ps = packer(), packer(key=b"s" * 32)
    rx = pymavlink_rx()
    n_bad = 0
    for i in range(600):
        frame = (p if i % 3 else ps).attitude(i)
        (unit,) = split_all(frame)
        nbits = corruptible_bits(unit)
        k = 1 + i % 8
        positions = rnd.sample(range(nbits), k)
        data, flipped = flip_bits(unit, positions, (rnd.randrange(nbits) for _ in range(64)))
        assert flipped >= 1 and data[: unit.header_len] == frame[: unit.header_len]
        assert len(data) == len(frame)
        msgs = rx.parse_buffer(data + p.heartbeat()) or []
        kinds = [m.get_type() for m in msgs]
        assert kinds == ["BAD_DATA", "HEARTBEAT"], kinds  # rejected, and the next frame is intact
        assert "CRC" in msgs[0].reason
        n_bad += 1
    assert n_bad == 600


def test_the_undetectable_pattern_check_matches_the_real_crc(packer: Callable[..., Any]) -> None:
    """The linear shortcut (no CRC_EXTRA needed) agrees with recomputing the CRC."""
    from hexdob_gcs.proxy.framing import CRC_LEN, dialect_crc_extras

    rnd = random.Random(5)
    p = packer()
    extra = dialect_crc_extras()[30]
    for trial in range(200):
        (unit,) = split_all(p.attitude(trial))
        nbytes = unit.crc_start + CRC_LEN - unit.header_len
        err = bytearray(rnd.getrandbits(8) for _ in range(nbytes))
        if trial % 2:  # make the payload error invisible to the CRC on purpose
            plen = unit.crc_start - unit.header_len
            c = crc16_mcrf4xx(bytes(err[:plen]) + b"\x00", init=0)
            err[plen], err[plen + 1] = c & 0xFF, c >> 8
        bad = bytearray(unit.data)
        for k, e in enumerate(err):
            bad[unit.header_len + k] ^= e
        crc_ok = crc16_mcrf4xx(bytes(bad[1 : unit.crc_start]) + bytes((extra,))) == (
            bad[unit.crc_start] | bad[unit.crc_start + 1] << 8)
        assert _undetected(unit, err) == crc_ok == bool(trial % 2)


def test_flip_bits_adds_a_flip_when_the_pattern_would_pass_the_crc(packer: Callable[..., Any],
                                                                    pymavlink_rx: Callable[[], Any]) -> None:
    p = packer()
    (unit,) = split_all(p.attitude(77))
    plen = unit.crc_start - unit.header_len
    err = bytearray(plen + 2)
    err[3] = 0x5A
    c = crc16_mcrf4xx(bytes(err[:plen]) + b"\x00", init=0)
    err[plen], err[plen + 1] = c & 0xFF, c >> 8
    positions = [8 * k + b for k, e in enumerate(err) for b in range(8) if e >> b & 1]
    data, _ = flip_bits(unit, positions, [0])
    assert pymavlink_rx().parse_buffer(data)[0].get_type() == "BAD_DATA"
