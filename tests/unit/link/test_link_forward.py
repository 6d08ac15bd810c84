"""The sans-IO forward router (hexdob_gcs.link.forward): frames both ways unchanged, not
echoed, flood guard, garbage, held heartbeats; and the forward URL forms."""

from __future__ import annotations

import random

import pytest

from hexdob_gcs.link.base import UnsupportedUrl
from hexdob_gcs.link.codec import MavCodec
from hexdob_gcs.link.forward import FloodGuard, ForwardRouter, TokenBucket, summary_line
from hexdob_gcs.link.forward_io import parse_forward_url
from hexdob_gcs.link.urls import Transport
from hexdob_gcs.proxy.framing import split_all


def _vehicle_frames(n: int, seed: int = 0) -> list[bytes]:
    rng = random.Random(seed)
    c = MavCodec(1, 1)
    out = []
    for i in range(n):
        if i % 3 == 0:
            out.append(c.pack(c.mav.heartbeat_encode(13, 12, 1, 0, 3)))
        else:
            out.append(c.pack(c.mav.attitude_encode(i, rng.random(), rng.random(), rng.random(), 0.0, 0.0, 0.0)))
    return out


class _Sink:
    def __init__(self, ok: bool = True) -> None:
        self.got: list[bytes] = []
        self.ok = ok

    def __call__(self, data: bytes) -> bool:
        if self.ok:
            self.got.append(data)
        return self.ok

    @property
    def data(self) -> bytes:
        return b"".join(self.got)


def _router(n: int = 2, **kw: object) -> tuple[ForwardRouter, _Sink, list[_Sink], list[object]]:
    vehicle = _Sink()
    r = ForwardRouter(vehicle, **kw)  # type: ignore[arg-type]
    sinks = [_Sink() for _ in range(n)]
    eps = [r.add_endpoint(f"ep{i}", s) for i, s in enumerate(sinks)]
    return r, vehicle, sinks, eps


def test_vehicle_frames_reach_every_endpoint_unchanged_ids_kept() -> None:
    r, vehicle, sinks, eps = _router()
    frames = _vehicle_frames(30)
    r.from_vehicle(b"".join(frames[:10]))
    r.from_vehicle(b"".join(frames[10:]))
    for s in sinks:
        assert s.data == b"".join(frames)
        units = split_all(s.data)
        assert {(u.sysid, u.compid) for u in units} == {(1, 1)}
        assert [u.seq for u in units] == list(range(30))
    assert vehicle.got == []  # nothing back to the vehicle
    assert eps[0].counters.frames_out == 30  # type: ignore[attr-defined]


def test_endpoint_frames_to_vehicle_and_other_endpoints_never_echoed() -> None:
    r, vehicle, sinks, eps = _router(3)
    gcs = MavCodec(255, 230)
    frames = [gcs.pack(gcs.mav.param_request_read_encode(1, 1, b"ATC_ANGLE_MAX", -1)),
              gcs.pack(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))]
    passed = r.from_endpoint(eps[1], b"".join(frames), now=0.0)  # type: ignore[arg-type]
    assert passed == 2
    assert vehicle.data == b"".join(frames)
    assert sinks[1].got == []  # not back to its source
    assert sinks[0].data == sinks[2].data == b"".join(frames)
    assert {(u.sysid, u.compid) for u in split_all(vehicle.data)} == {(255, 230)}
    c = eps[1].counters  # type: ignore[attr-defined]
    assert (c.frames_in, c.bytes_in) == (2, len(b"".join(frames)))


def test_signed_frames_pass_byte_for_byte() -> None:
    from hexdob_gcs.link.signing import key_from_passphrase

    key = key_from_passphrase("forward test")
    vehicle_codec = MavCodec(1, 1, signing_key=key)
    gcs = MavCodec(255, 230, signing_key=key)
    down = b"".join(vehicle_codec.pack(vehicle_codec.mav.heartbeat_encode(13, 12, 1, 0, 3)) for _ in range(5))
    up = gcs.pack(gcs.mav.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
    assert all(u.signed for u in split_all(down + up))
    r, vehicle, sinks, eps = _router(1)
    r.from_vehicle(down)
    r.from_endpoint(eps[0], up, now=0.0)  # type: ignore[arg-type]
    assert sinks[0].data == down
    assert vehicle.data == up


def test_garbage_and_bad_crc_dropped_and_counted() -> None:
    r, vehicle, sinks, eps = _router(1)
    gcs = MavCodec(255, 230)
    good = gcs.pack(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))
    bad = bytearray(good)
    bad[-1] ^= 0xFF  # CRC broken
    rng = random.Random(3)
    junk = bytes(rng.randrange(256) for _ in range(200)).replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
    r.from_endpoint(eps[0], junk + bytes(bad) + good, now=0.0)  # type: ignore[arg-type]
    assert vehicle.data == good
    c = eps[0].counters  # type: ignore[attr-defined]
    assert c.frames_in == 1
    assert c.bad_crc == 1
    assert c.dropped_garbage_bytes == len(junk) + len(bad)
    r.from_vehicle(junk)
    assert sinks[0].got == []
    assert r.vehicle_garbage_bytes == len(junk)


def test_flood_guard_frames_and_bytes() -> None:
    vehicle = _Sink()
    r = ForwardRouter(vehicle)
    ep = r.add_endpoint("flood", _Sink(), guard=FloodGuard(frames_per_s=100, bytes_per_s=1e6, burst_s=0.5))
    gcs = MavCodec(255, 230)
    one = gcs.pack(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))
    # 1 s of 1000 frames/s: the burst (50) plus 100/s pass
    for k in range(1000):
        r.from_endpoint(ep, one, now=k * 1e-3)
    c = ep.counters
    assert 140 <= c.frames_in <= 160
    assert c.frames_in + c.dropped_flood_frames == 1000
    # a byte flood is refused whole, before it is split
    ep2 = r.add_endpoint("bytes", _Sink(), guard=FloodGuard(frames_per_s=1e6, bytes_per_s=10_000, burst_s=0.5))
    big = one * 1000  # 12 kB at once, more than the 5 kB burst
    assert r.from_endpoint(ep2, big, now=10.0) == 0
    assert ep2.counters.dropped_flood_bytes == len(big)
    assert ep2.counters.frames_in == 0
    assert r.from_endpoint(ep2, one, now=10.0) == 1  # small traffic still passes


def test_token_bucket_refills_and_caps() -> None:
    b = TokenBucket(rate=10.0, burst=5.0)
    assert all(b.take(1, 0.0) for _ in range(5))
    assert not b.take(1, 0.0)
    assert b.take(1, 0.1)  # one token back after 0.1 s
    assert not b.take(1, 0.1)
    assert b.take(5, 100.0) and not b.take(1, 100.0)  # capped at the burst
    assert not b.take(1, 50.0)  # a clock going back adds nothing


def test_held_heartbeats_and_transport_refusals_counted() -> None:
    r, vehicle, sinks, eps = _router(2)
    gcs = MavCodec(255, 190)
    hb = gcs.pack(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))
    cmd = gcs.pack(gcs.mav.param_request_read_encode(1, 1, b"X", -1))
    r.hold_heartbeats_of(255)
    r.from_endpoint(eps[0], hb + cmd, now=0.0)  # type: ignore[arg-type]
    assert vehicle.data == cmd
    assert eps[0].counters.held_heartbeats == 1  # type: ignore[attr-defined]
    r.hold_heartbeats_of(0)
    r.from_endpoint(eps[0], hb, now=0.0)  # type: ignore[arg-type]
    assert vehicle.data == cmd + hb
    sinks[1].ok = False
    r.from_vehicle(b"".join(_vehicle_frames(4)))
    assert eps[1].counters.dropped_out_frames == 4  # type: ignore[attr-defined]
    line = summary_line(r.stats())
    assert line.startswith("forward: ep0 out") and "unsent 4" in line and "held heartbeats 1" in line


def test_stream_endpoint_frames_split_across_chunks() -> None:
    vehicle = _Sink()
    r = ForwardRouter(vehicle, vehicle_stream=True)
    sink = _Sink()
    ep = r.add_endpoint("tcp", sink, stream=True)
    frames = _vehicle_frames(10, seed=5)
    blob = b"".join(frames)
    cut = len(frames[0]) + 7
    r.from_vehicle(blob[:cut])
    r.from_vehicle(blob[cut:])
    assert sink.data == blob
    r.from_endpoint(ep, blob[:cut], now=0.0)
    r.from_endpoint(ep, blob[cut:], now=0.0)
    assert vehicle.data == blob


def test_own_frames_go_to_endpoints_only() -> None:
    r, vehicle, sinks, _ = _router(2)
    app = MavCodec(245, 190)
    nvf = app.pack(app.mav.named_value_float_encode(1, b"DHAT_N", 0.5))
    r.own(nvf)
    assert vehicle.got == []
    assert all(s.data == nvf for s in sinks)
    assert r.stats()["own_frames"] == 1


@pytest.mark.parametrize("url, transport", [("udpout:127.0.0.1:14550", Transport.UDP_OUT),
                                            ("udpin:127.0.0.1:14551", Transport.UDP_IN),
                                            ("tcpin:127.0.0.1:5762", Transport.TCP_IN),
                                            ("tcpin://0.0.0.0:5763", Transport.TCP_IN)])
def test_forward_urls(url: str, transport: Transport) -> None:
    assert parse_forward_url(url).transport is transport


@pytest.mark.parametrize("url", ["tcp:127.0.0.1:5760", "/dev/ttyUSB0", "udpout:127.0.0.1", "bogus:1:2", ""])
def test_forward_urls_refused(url: str) -> None:
    with pytest.raises(UnsupportedUrl):
        parse_forward_url(url)
