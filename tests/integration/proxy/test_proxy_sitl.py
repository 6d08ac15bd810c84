"""Real bundled SITL ↔ FaultProxy ↔ pymavlink client over loopback UDP.

Decisions are made on counts (frames, sequence numbers, the SITL's own exit counters)
and on the vehicle's clock, never on wall-clock timing.
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Callable
from typing import Any

import pytest

pytestmark = [pytest.mark.timeout(120)]

VEHICLE = (1, 1)


async def test_clean_profile_passes_heartbeats_telemetry_and_commands(rig: Callable[..., Any]) -> None:
    async with rig("clean") as r:
        c = r.client
        await c.wait_until(lambda: len(c.of("HIGHRES_IMU")) >= 200 and c.of("HEARTBEAT"),
                           what="a heartbeat and 200 HIGHRES_IMU")
        await r.barrier()  # a command goes up, its ACK comes down
        assert c.of("HOME_POSITION")
        down, up, counts = await r.freeze()
        s = r.proxy.stats()
        assert c.frames_seen == down == s["downlink"]["frames_in"] - s["downlink"]["dropped"]["blackout"] \
            - s["downlink"]["dropped"]["no_peer"]
        assert c.lost.get(VEHICLE, 0) == 0 and c.bad_crc == 0 and c.bad_other == 0
        assert {"LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "DEBUG_VECT"} <= {m.get_type() for m in c.msgs}
        assert s["downlink"]["delay_p99_ms"] == 0.0 and s["internal_errors"] == 0
        # the client's first heartbeat may arrive before the proxy has heard the SITL (no peer yet)
        assert up + s["uplink"]["dropped"]["no_peer"] == s["uplink"]["frames_in"] == c.sent
        assert s["uplink"]["dropped"]["no_peer"] <= 1 and s["uplink"]["dropped_total"] == s["uplink"]["dropped"]["no_peer"]
        assert up - 2 <= counts["api_rx_messages"] <= up and counts["api_rx_bad"] == 0


async def test_loss30_leaves_thirty_percent_sequence_gaps(rig: Callable[..., Any]) -> None:
    async with rig("loss30", seed=3) as r:
        c = r.client
        sent_up = 0
        while c.received.get(VEHICLE, 0) < 2500:
            n = c.received.get(VEHICLE, 0)
            await c.wait_until(lambda n=n: c.received.get(VEHICLE, 0) >= n + 10, what="10 more frames")
            c.heartbeat()  # uplink traffic, one per 10 frames down
            sent_up += 1
        _, up_sent, counts = await r.freeze()
        got, lost = c.received[VEHICLE], c.lost.get(VEHICLE, 0)
        client_rate = lost / (got + lost)
        s = r.proxy.stats()
        d = s["downlink"]
        proxy_rate = d["dropped"]["loss"] / (d["frames_in"] - d["dropped"]["blackout"] - d["dropped"]["no_peer"])
        print(f"loss30 through the proxy: client sequence gaps {client_rate:.4f} over {got + lost} frames, "
              f"proxy {proxy_rate:.4f}")
        assert 0.25 < client_rate < 0.37
        # the client's gaps are the proxy's drops (a few before its first frame do not count)
        assert abs(d["dropped"]["loss"] - lost) <= 0.02 * (got + lost) + 10
        up = s["uplink"]
        assert up["dropped_total"] + up["frames_out"] == up["frames_in"] == c.sent
        assert 0.2 < up["dropped"]["loss"] / up["frames_in"] < 0.4
        assert up_sent - 2 <= counts["api_rx_messages"] <= up_sent  # the SITL saw only what was forwarded


async def test_a_blackout_stops_both_directions_for_its_duration_then_traffic_resumes(rig: Callable[..., Any]) -> None:
    # 2 s of vehicle time, 3 s after the proxy first heard the vehicle
    async with rig("clean", overrides={"clock": "vehicle", "both.blackouts": [[3.0, 2.0]]}, speed=2.0) as r:
        c, proxy = r.client, r.proxy
        # the rig is up once the vehicle's heartbeat came through; its clock starts with the
        # first time-stamped frame, which may follow it (a loaded machine)
        await c.wait_until(lambda: proxy.stats()["vehicle_origin_ms"] is not None, 20.0,
                           "a time-stamped vehicle frame through the proxy")
        origin = proxy.stats()["vehicle_origin_ms"]
        assert origin is not None
        start_ms, end_ms = origin + 3000, origin + 5000

        async def keep_sending() -> None:
            while True:  # uplink traffic throughout (a paced source, not a synchronisation)
                c.heartbeat()
                await asyncio.sleep(0.02)

        sender = asyncio.create_task(keep_sending())
        try:
            await c.wait_until(lambda: c.times_ms and c.times_ms[-1] >= end_ms + 1000, 60.0,
                               "vehicle time past the blackout")
        finally:
            sender.cancel()
        inside = [t for t in c.times_ms if start_ms <= t < end_ms]
        assert not inside, f"{len(inside)} frames of the blackout window arrived"
        assert any(start_ms - 1000 <= t < start_ms for t in c.times_ms)
        assert any(end_ms <= t < end_ms + 1000 for t in c.times_ms)  # traffic resumed
        s = proxy.stats()
        assert s["downlink"]["dropped"]["blackout"] > 0 and s["uplink"]["dropped"]["blackout"] > 0
        await r.barrier()  # commands flow again after it
        # a blackout started now on the proxy's clock: both directions, then it ends by itself
        before = proxy.stats()
        proxy.blackout(2.0, "both")
        n = len(c.times_ms)
        await r.barrier(timeout_s=30.0, retry_s=0.2)  # answered only once the blackout is over
        after = proxy.stats()
        assert after["uplink"]["dropped"]["blackout"] > before["uplink"]["dropped"]["blackout"]
        assert after["downlink"]["dropped"]["blackout"] > before["downlink"]["dropped"]["blackout"]
        assert len(c.times_ms) > n
        _, up_sent, counts = await r.freeze()
        assert up_sent - 2 <= counts["api_rx_messages"] <= up_sent  # blacked-out frames never arrived
        assert counts["api_rx_messages"] < c.sent


async def test_corrupted_frames_are_rejected_by_the_receivers_crc(rig: Callable[..., Any]) -> None:
    overrides = {"downlink.corrupt": 0.05, "downlink.corrupt_bits": 3, "uplink.corrupt": 0.2,
                 "uplink.corrupt_bits": 1}
    async with rig("clean", seed=2, overrides=overrides) as r:
        c = r.client
        while c.frames_seen < 2000:
            n = c.frames_seen
            await c.wait_until(lambda n=n: c.frames_seen >= n + 10, what="10 more frames")
            c.heartbeat()
        seen, up_sent, counts = await r.freeze()
        d = r.proxy.stats()["downlink"]
        print(f"corruption through the proxy: {d['corrupted']} of {seen} frames corrupted, "
              f"pymavlink rejected {c.bad_crc}")
        assert c.bad_crc == d["corrupted"] > 0 and len(c.msgs) == seen - d["corrupted"]
        assert c.bad_other == 0
        up = r.proxy.stats()["uplink"]
        # the SITL's parser rejects exactly the corrupted uplink frames (give or take the last in flight)
        assert up["corrupted"] > 0
        assert up["corrupted"] - 2 <= counts["api_rx_bad"] <= up["corrupted"]
        assert up_sent - up["corrupted"] - 2 <= counts["api_rx_messages"] <= up_sent - counts["api_rx_bad"]


async def test_the_proxy_survives_garbage_from_both_sides(rig: Callable[..., Any]) -> None:
    rnd = random.Random(2024)
    async with rig("loss10", seed=4) as r:
        c, proxy = r.client, r.proxy
        await c.wait_until(lambda: len(c.of("HEARTBEAT")) >= 1, what="a heartbeat")
        sitl_peer = proxy.stats()["peers"]["vehicle"]
        loop = asyncio.get_running_loop()
        stranger, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0))
        vehicle_port = int(proxy.vehicle_side_url.rsplit(":", 1)[1])
        good = c.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(c.mav)
        sent = 0
        try:
            for i in range(300):
                kind = i % 4
                if kind == 0:
                    junk = bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 500)))
                elif kind == 1:
                    junk = good[: rnd.randrange(1, len(good))]  # truncated frame
                elif kind == 2:
                    junk = bytes([0xFD, rnd.randrange(256)]) + bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 40)))
                else:
                    b = bytearray(good * 3)
                    b[rnd.randrange(len(b))] ^= 1 << rnd.randrange(8)
                    junk = bytes(b)
                c.send_raw(junk)  # into the app side
                stranger.sendto(junk, ("127.0.0.1", vehicle_port))  # into the vehicle side, from a stranger
                sent += 2 * len(junk)
                if i % 25 == 0:
                    n = c.received.get(VEHICLE, 0)
                    await c.wait_until(lambda n=n: c.received.get(VEHICLE, 0) > n, what="telemetry between the junk")
        finally:
            stranger.close()
        await r.barrier()  # still forwarding both ways
        s = proxy.stats()
        assert s["internal_errors"] == 0
        assert s["peers"]["vehicle"] == sitl_peer  # the stranger's garbage did not take the link
        assert s["uplink"]["garbage_bytes_in"] > 0 and s["downlink"]["garbage_bytes_in"] > 0
        _, _, counts = await r.freeze()
        assert counts["api_rx_bad"] > 0  # the garbage was forwarded untouched, and the SITL rejected it

