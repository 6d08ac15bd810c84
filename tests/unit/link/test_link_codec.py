"""The sans-IO codec with real pymavlink packing: round trips, gaps, garbage, bad CRC."""

from __future__ import annotations

import random

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.link.codec import MavCodec


def _vehicle(system: int = 1, component: int = 1) -> MavCodec:
    return MavCodec(system, component)


def test_round_trip_any_chunking() -> None:
    tx, rx = _vehicle(), MavCodec(245, 190)
    stream = b"".join(
        tx.pack(tx.mav.highres_imu_encode(1000 * i, 0.1 * i, 0.0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7))
        for i in range(50)
    )
    rng = random.Random(4)
    got = []
    i = 0
    while i < len(stream):
        n = rng.randint(1, 40)
        got += rx.feed(stream[i : i + n])
        i += n
    assert [m.time_usec for m in got] == [1000 * i for i in range(50)]
    assert got[7].get_srcSystem() == 1 and got[7].get_srcComponent() == 1
    assert rx.stats.lost == 0 and rx.stats.bad_packets == 0 and rx.stats.received == 50


def test_our_identity_and_sequence_on_packed_messages() -> None:
    gcs = MavCodec(245, 190)
    rx = mavlink2.MAVLink(None, 1, 1)
    bufs = [gcs.pack(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4)) for _ in range(3)]
    msgs = [rx.parse_buffer(b)[0] for b in bufs]
    assert [(m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) for m in msgs] == [
        (245, 190, 0),
        (245, 190, 1),
        (245, 190, 2),
    ]
    assert gcs.stats.sent == 3


def test_sequence_gaps_are_counted_per_source_with_wraparound() -> None:
    a, b, rx = _vehicle(1, 1), _vehicle(1, 154), MavCodec()
    hb = a.mav.heartbeat_encode(13, 12, 1, 0, 3)
    for i in range(300):  # wraps past 255
        pkt = a.pack(hb)
        if i % 10 != 3:  # drop every tenth: 30 lost
            rx.feed(pkt)
        rx.feed(b.pack(hb))  # the other component never loses any
    assert rx.lost_from(1, 1) == 30
    assert rx.lost_from(1, 154) == 0
    assert rx.stats.lost == 30


def test_duplicates_are_not_counted_as_a_wrap_of_losses() -> None:
    a, rx = _vehicle(), MavCodec()
    pkt = a.pack(a.mav.heartbeat_encode(13, 12, 1, 0, 3))
    rx.feed(pkt)
    rx.feed(pkt)
    assert rx.stats.lost == 0 and rx.stats.received == 2


def test_garbage_and_bad_crc_are_counted_and_do_not_hide_good_packets() -> None:
    a, rx = _vehicle(), MavCodec()
    good1 = a.pack(a.mav.heartbeat_encode(13, 12, 1, 0, 3))
    bad = bytearray(a.pack(a.mav.heartbeat_encode(13, 12, 1, 0, 3)))
    bad[-3] ^= 0x5A  # corrupt the payload: CRC fails
    good2 = a.pack(a.mav.statustext_encode(4, b"after the junk"))
    rng = random.Random(1)
    junk = bytes(rng.randrange(256) for _ in range(64)).replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
    got = rx.feed(junk + good1 + bytes(bad) + good2)
    assert [m.get_type() for m in got] == ["HEARTBEAT", "STATUSTEXT"]
    assert got[1].text == "after the junk"
    assert rx.stats.bad_packets == 1
    assert rx.stats.garbage_bytes > 0
    # the corrupted packet's sequence number is a gap the receiver cannot see: one lost
    assert rx.lost_from(1, 1) == 1


def test_random_bytes_never_raise() -> None:
    rx = MavCodec()
    rng = random.Random(7)
    for _ in range(200):
        rx.feed(bytes(rng.randrange(256) for _ in range(rng.randint(0, 300))))
    a = _vehicle()
    assert [m.get_type() for m in rx.feed(b"\x00" * 300 + a.pack(a.mav.heartbeat_encode(13, 12, 1, 0, 3)))][-1:] == [
        "HEARTBEAT"
    ]


def test_pack_as_impersonates_for_logs() -> None:
    c, rx = MavCodec(245, 190), MavCodec()
    m = rx.feed(c.pack_as(c.mav.heartbeat_encode(13, 12, 1, 0, 3), 1, 1, 77))[0]
    assert (m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) == (1, 1, 77)
    assert c.source_system == 245 and c.mav.seq == 0


def test_link_codec_set_attitude_target_fast_path_is_pymavlinks_bytes() -> None:
    """The control loop's per-period pack gives the bytes pymavlink gives (header,
    trailing-zero truncation, sequence, CRC), for seeded random targets and the edge of
    an all-zero tail; and it parses back to the same fields."""
    import random

    rng = random.Random(7)
    fast, ref = MavCodec(245, 190), MavCodec(245, 190)
    cases = [((1.0, 0.0, 0.0, 0.0), 0.0, 0, 0, 0), ((0.0, 0.0, 0.0, 0.0), 0.0, 0, 0, 0)]
    for _ in range(300):
        q = tuple(rng.uniform(-1.0, 1.0) for _ in range(4))
        cases.append((q, rng.uniform(0.0, 1.0), rng.randrange(256), rng.randrange(256), rng.randrange(2**32)))
    for q, thrust, sysid, compid, t_ms in cases:
        a = fast.pack_set_attitude_target(t_ms, sysid, compid, 7, q, thrust)
        b = ref.pack(ref.mav.set_attitude_target_encode(t_ms, sysid, compid, 7, list(q), 0.0, 0.0, 0.0, thrust))
        assert a == b
        (msg,) = MavCodec(1, 1).feed(a, datagram=True)
        assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.time_boot_ms == t_ms
        assert msg.target_system == sysid and msg.type_mask == 7
    assert fast.stats.sent == ref.stats.sent == len(cases) and fast.mav.seq == ref.mav.seq
