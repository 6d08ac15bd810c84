"""FaultProxy over real loopback sockets (UDP in/out, TCP client/server) between pymavlink peers."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.proxy import FaultProxy, ProxyError, ProxyOpenError, ProxyUrlError

pytestmark = pytest.mark.timeout(60)


def _port(url: str) -> int:
    return int(url.rsplit(":", 1)[1])


async def test_udp_both_ways_forwards_the_bytes_untouched(mav_peer: Callable[..., Any]) -> None:
    vehicle, app = await mav_peer(1, 1), await mav_peer(255, 190)
    async with FaultProxy("udpin:127.0.0.1:0", "udpin:127.0.0.1:0", "clean", stats_interval_s=0) as proxy:
        assert proxy.app_url.startswith("udpout:127.0.0.1:") and proxy.vehicle_side_url.startswith("udpout:127.0.0.1:")
        vehicle.remote = ("127.0.0.1", _port(proxy.vehicle_side_url))
        app.remote = ("127.0.0.1", _port(proxy.app_url))
        vehicle.send(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3))  # nobody to forward to yet
        await proxy.wait_vehicle(5.0)
        app.send(app.mav.heartbeat_encode(6, 8, 0, 0, 4))
        await vehicle.wait_until(lambda: len(vehicle.msgs) == 1, what="the app's heartbeat at the vehicle")
        datagrams = []
        for k in range(10):  # five frames per datagram
            frames = [vehicle.mav.attitude_encode(10 * k + i, 0, 0, 0, 0, 0, 0).pack(vehicle.mav) for i in range(5)]
            datagrams.append(b"".join(frames))
            vehicle.send_raw(datagrams[-1])
        await app.wait_until(lambda: len(app.msgs) == 50, what="50 ATTITUDE at the app")
        assert app.raw == datagrams  # same datagrams, same bytes
        s = proxy.stats()
        assert s["downlink"]["frames_in"] == 51 and s["downlink"]["frames_out"] == 50
        assert s["downlink"]["dropped"]["no_peer"] == 1  # the heartbeat before the app spoke
        assert s["uplink"]["frames_out"] == 1 and s["internal_errors"] == 0
        assert s["peers"]["vehicle"] == f"127.0.0.1:{vehicle.address[1]}"


async def test_frames_the_transport_cannot_deliver_are_not_counted_as_corrupted_or_duplicated(
        mav_peer: Callable[..., Any]) -> None:
    vehicle, app = await mav_peer(1, 1), await mav_peer()
    prof = {"downlink": {"corrupt": 1.0, "duplicate": 1.0}}
    async with FaultProxy("udpin:127.0.0.1:0", "udpin:127.0.0.1:0", prof, stats_interval_s=0) as proxy:
        vehicle.remote = ("127.0.0.1", _port(proxy.vehicle_side_url))
        app.remote = ("127.0.0.1", _port(proxy.app_url))
        vehicle.send(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3))  # the app is not known yet
        await proxy.wait_vehicle(5.0)
        s = proxy.stats()["downlink"]
        assert (s["dropped"]["no_peer"], s["corrupted"], s["corrupted_bits"], s["duplicated"]) == (1, 0, 0, 0)
        app.send(app.mav.heartbeat_encode(6, 8, 0, 0, 4))
        await proxy.wait_app(5.0)
        vehicle.send(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3))
        await app.wait_until(lambda: app.bad == 2, what="the corrupted frame and its copy")
        s = proxy.stats()["downlink"]
        assert (s["corrupted"], s["duplicated"], s["frames_out"]) == (1, 1, 2)
        assert s["frames_in"] == s["frames_out"] - s["duplicated"] + s["dropped_total"]


async def test_a_stranger_sending_garbage_does_not_steal_the_link(mav_peer: Callable[..., Any]) -> None:
    vehicle, app, stranger = await mav_peer(1, 1), await mav_peer(), await mav_peer(66, 1)
    async with FaultProxy("udpin:127.0.0.1:0", "udpin:127.0.0.1:0", "clean", stats_interval_s=0) as proxy:
        vehicle.remote = ("127.0.0.1", _port(proxy.vehicle_side_url))
        app.remote = ("127.0.0.1", _port(proxy.app_url))
        stranger.remote = vehicle.remote
        app.send(app.mav.heartbeat_encode(6, 8, 0, 0, 4))
        await proxy.wait_app(5.0)
        vehicle.send(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3))
        await app.wait_until(lambda: len(app.msgs) == 1, what="the vehicle's heartbeat")
        junk = b"\xfd\x09garbage, not MAVLink \xfe\x00"
        stranger.send_raw(junk)
        await app.wait_until(lambda: junk in app.raw, what="the garbage, forwarded untouched")
        app.send(app.mav.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0))
        await vehicle.wait_until(lambda: any(m.get_type() == "COMMAND_LONG" for m in vehicle.msgs),
                                 what="the command at the real vehicle")
        s = proxy.stats()
        assert s["peers"]["vehicle"] == f"127.0.0.1:{vehicle.address[1]}"
        assert s["downlink"]["garbage_bytes_in"] == len(junk) == s["downlink"]["garbage_bytes_out"]
        assert not stranger.raw


async def test_tcp_vehicle_side_splits_a_stream_and_reconnects_and_tcpin_serves_the_app() -> None:
    mav: Any = mavlink2.MAVLink(None, 1, 1)
    frames = []
    for i in range(30):
        frames.append(mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
        mav.seq += 1
    conns: asyncio.Queue[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = asyncio.Queue()

    async def on_conn(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        await conns.put((r, w))

    server = await asyncio.start_server(on_conn, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    rx: Any = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    try:
        async with FaultProxy("tcpin:127.0.0.1:0", f"tcp:127.0.0.1:{port}", "clean", stats_interval_s=0) as proxy:
            assert proxy.app_url.startswith("tcp:127.0.0.1:")
            v_r, v_w = await asyncio.wait_for(conns.get(), 5.0)
            a_r, a_w = await asyncio.open_connection("127.0.0.1", _port(proxy.app_url))

            async def app_reads(n: int) -> list[Any]:
                got: list[Any] = []
                while len(got) < n:
                    data = await asyncio.wait_for(a_r.read(4096), 5.0)
                    assert data, "the proxy closed the app's connection"
                    got += [m for m in rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
                return got

            # wait until the proxy has accepted the app (it answers nothing until then)
            a_w.write(mavlink2.MAVLink(None, 255, 190).heartbeat_encode(6, 8, 0, 0, 4).pack(mav))
            await a_w.drain()
            got = await asyncio.wait_for(v_r.read(4096), 5.0)
            assert rx.parse_buffer(got)[0].get_type() == "HEARTBEAT"
            stream = b"".join(frames[:15])
            for i in range(0, len(stream), 7):  # 7-byte chunks: frames span the writes
                v_w.write(stream[i : i + 7])
                await v_w.drain()
            assert [m.time_boot_ms for m in await app_reads(15)] == list(range(15))
            # the vehicle drops the connection: the proxy reconnects by itself
            v_w.close()
            v_r, v_w = await asyncio.wait_for(conns.get(), 10.0)
            v_w.write(b"".join(frames[15:]))
            await v_w.drain()
            assert [m.time_boot_ms for m in await app_reads(15)] == list(range(15, 30))
            s = proxy.stats()
            assert s["downlink"]["frames_in"] == 30 == s["downlink"]["frames_out"] and s["internal_errors"] == 0
            a_w.close()
            v_w.close()
    finally:
        server.close()
        await server.wait_closed()


async def test_an_injected_clock_drives_the_release_of_delayed_frames(mav_peer: Callable[..., Any]) -> None:
    now = [100.0]
    vehicle, app = await mav_peer(1, 1), await mav_peer()
    async with FaultProxy(f"udpout:127.0.0.1:{app.address[1]}", "udpin:127.0.0.1:0", {"downlink": {"delay_s": 10.0}},
                          clock=lambda: now[0], stats_interval_s=0) as proxy:
        assert proxy.app_url == f"udpin:127.0.0.1:{app.address[1]}"
        vehicle.remote = ("127.0.0.1", _port(proxy.vehicle_side_url))
        vehicle.send(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3))
        await proxy.wait_vehicle(5.0)
        s = proxy.stats()["downlink"]
        assert s["queued"] == 1 and s["frames_out"] == 0
        now[0] += 9.999
        proxy.poll()
        assert proxy.stats()["downlink"]["queued"] == 1
        now[0] += 0.001
        proxy.poll()
        await app.wait_until(lambda: len(app.msgs) == 1, what="the delayed heartbeat")
        assert proxy.stats()["downlink"]["delay_p50_ms"] == pytest.approx(10_000, rel=0.01)


async def test_runtime_control_blackout_and_profile(mav_peer: Callable[..., Any]) -> None:
    vehicle, app = await mav_peer(1, 1), await mav_peer()
    now = [0.0]
    async with FaultProxy(f"udpout:127.0.0.1:{app.address[1]}", "udpin:127.0.0.1:0", "clean",
                          clock=lambda: now[0], stats_interval_s=0) as proxy:
        vehicle.remote = ("127.0.0.1", _port(proxy.vehicle_side_url))
        proxy.blackout(1.0, "downlink")
        vehicle.send(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3))
        await proxy.wait_vehicle(5.0)
        assert proxy.stats()["downlink"]["dropped"]["blackout"] == 1
        now[0] = 1.0  # the blackout is over
        proxy.set_profile("loss30", {"downlink.loss": 0.0, "downlink.duplicate": 1.0})
        vehicle.send(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3))
        await app.wait_until(lambda: len(app.msgs) == 2, what="a heartbeat and its duplicate")
        assert proxy.profile.name == "loss30" and proxy.stats()["downlink"]["duplicated"] == 1
        with pytest.raises(ValueError, match="direction"):
            proxy.blackout(1.0, "sideways")


async def test_clear_errors_for_bad_urls_busy_ports_and_no_server() -> None:
    with pytest.raises(ProxyUrlError, match="serial"):
        FaultProxy("udpin:127.0.0.1:0", "/dev/ttyUSB0,57600")
    with pytest.raises(ProxyUrlError, match="--listen.*accepted forms"):
        FaultProxy("bogus:1:2", "udpin:127.0.0.1:0")
    both = FaultProxy("udpin://127.0.0.1:0", "tcp://127.0.0.1:5760")  # MAVSDK spellings too
    assert (str(both.listen.transport.value), both.vehicle.port) == ("udpin", 5760)
    with pytest.raises(ProxyError, match="not running"):
        FaultProxy("udpin:127.0.0.1:0", "udpin:127.0.0.1:0").stats()
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:
        with pytest.raises(ProxyOpenError, match="cannot bind"):
            async with FaultProxy("udpin:127.0.0.1:0", f"udpin:127.0.0.1:{busy.getsockname()[1]}"):
                pass
    finally:
        busy.close()
    free = socket.socket()
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()  # nothing listens there now
    with pytest.raises(ProxyOpenError, match="cannot connect"):
        async with FaultProxy("udpin:127.0.0.1:0", f"tcp:127.0.0.1:{port}", connect_timeout_s=0.3):
            pass


async def test_proxy_survives_random_datagrams_on_both_sides(mav_peer: Callable[..., Any]) -> None:
    import random

    rnd = random.Random(17)
    vehicle, app = await mav_peer(1, 1), await mav_peer()
    async with FaultProxy("udpin:127.0.0.1:0", "udpin:127.0.0.1:0", "corrupt", seed=3, stats_interval_s=0) as proxy:
        vehicle.remote = ("127.0.0.1", _port(proxy.vehicle_side_url))
        app.remote = ("127.0.0.1", _port(proxy.app_url))
        valid = len(vehicle.send(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3)))
        valid += len(app.send(app.mav.heartbeat_encode(6, 8, 0, 0, 4)))
        await proxy.wait_vehicle()
        await vehicle.wait_until(lambda: len(vehicle.raw) == 1, what="the app's heartbeat at the vehicle")
        sent = 0
        for i in range(400):
            junk = bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 600)))
            if i % 3 == 0:
                junk = bytes([0xFD]) + junk[:rnd.randint(0, 20)]  # truncated frame starts
            src, dst = (vehicle, app) if i % 2 else (app, vehicle)
            n_before = len(dst.raw)
            src.send_raw(junk)
            sent += len(junk)
            # one at a time, so no datagram is lost in a full socket buffer: it comes out
            # the other side (garbage is forwarded, untouched)
            await dst.wait_until(lambda d=dst, n=n_before: len(d.raw) > n, what=f"junk datagram {i} forwarded")
        s = proxy.stats()
        total_in = sum(s[d]["garbage_bytes_in"] + s[d]["bytes_in"] for d in ("uplink", "downlink"))
        assert total_in == sent + valid  # every byte accounted for, as a frame or as garbage
        assert s["uplink"]["garbage_bytes_in"] + s["downlink"]["garbage_bytes_in"] > sent * 0.9
        # still forwarding: a fresh heartbeat from the vehicle reaches the app
        n = len(app.msgs)
        for _ in range(20):  # 5 % corruption: send a few
            vehicle.send(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3))
        await app.wait_until(lambda: len(app.msgs) > n, what="a heartbeat after the garbage")
        assert proxy.stats()["internal_errors"] == 0
