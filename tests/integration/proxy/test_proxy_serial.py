"""The serial path: the bundled SITL behind the proxy's pty (a SiK radio at 57600 baud), and the
app opening the pty's device as it opens a USB telemetry radio (``/dev/pts/N,57600``).

Waits are on received messages with deadlines. The one timing claim, that the serial line
carries no more than its baud rate allows, is an upper bound: a loaded machine only slows
the bytes down, never speeds them up.
"""

from __future__ import annotations

import asyncio
import os
import stat
from typing import Any

import pytest

from hexdob_gcs.link import open_link
from hexdob_gcs.proxy import FaultProxy
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.timeout(60)]

BAUD = 57600
LINE_BYTES_S = BAUD / 10  # 8N1


async def _bytes_rate(proxy: FaultProxy, window_s: float) -> tuple[float, dict[str, Any]]:
    """Downlink bytes/s written to the pty over ``window_s`` of the loop's clock, and the final stats."""
    loop = asyncio.get_running_loop()
    a, ta = proxy.stats(), loop.time()
    await asyncio.sleep(window_s)  # a measuring window, not a synchronisation
    b, tb = proxy.stats(), loop.time()
    return (b["downlink"]["bytes_out"] - a["downlink"]["bytes_out"]) / (tb - ta), b


async def _first_state(link: Any) -> Any:
    await link.wait_vehicle(timeout_s=20.0)
    s1 = await link.next_state(after_t_s=-1.0, timeout_s=10.0)
    return await link.next_state(after_t_s=s1.t_s, timeout_s=10.0)


async def test_pymavlink_over_the_pty_through_a_sik_radio() -> None:
    async with SitlProcess(wind="calm", seed=5, gcs=False, speed=1.0) as sitl, \
            FaultProxy(f"pty:{BAUD}", sitl.client_url, "sik-57k6", seed=1, stats_interval_s=0) as proxy:
        url = proxy.app_url
        dev = url.split(",")[0]
        assert url.endswith(f",{BAUD}") and dev.startswith("/dev/pts/") and stat.S_ISCHR(os.stat(dev).st_mode)
        assert proxy.app_url_mavsdk == f"serial://{dev}:{BAUD}"
        await proxy.wait_vehicle(20.0)
        async with open_link(url, "pymavlink") as link:
            s = await _first_state(link)
            assert link.heartbeat is not None and s.t_s > 0.0
            await proxy.wait_app(10.0)  # the app's heartbeats came up through the pty
            rate, st = await _bytes_rate(proxy, 3.0)
            status = link.link_status
        down, up = st["downlink"], st["uplink"]
        print(f"sik-57k6 over the pty: SITL sends {down['bytes_in'] / st['elapsed_s']:.0f} B/s, "
              f"the pty carried {rate:.0f} B/s (line {LINE_BYTES_S:.0f} B/s); queue drops "
              f"{down['dropped']['queue']} of {down['frames_in']} frames, queueing delay mean "
              f"{down['queue_delay_mean_ms']:.0f} ms max {down['queue_delay_max_ms']:.0f} ms, "
              f"uplink {up['queue_delay_mean_ms']:.0f}/{up['queue_delay_max_ms']:.0f} ms; "
              f"turnarounds {st['radio']['turnarounds']}; app link {status}")
        # heard, whole frames only (with half the frames dropped at the radio's buffer, three
        # heartbeats in a row can go missing on a loaded machine: "connected" is not the point)
        assert link.heartbeat is not None and status.messages_received > 50 and status.bad_packets == 0
        assert 0 < rate <= LINE_BYTES_S * 1.05
        # the SITL's streams do not fit: the radio's buffer fills and drops, and its delay shows
        assert down["dropped"]["queue"] > 0 and down["queue_max_bytes"] <= 1850
        assert down["queue_delay_max_ms"] > 100.0
        # every uplink frame taken went on the air, but those still in the radio's buffer
        waiting = up["frames_in"] - up["dropped"]["queue"] - up["air_frames"]
        assert up["frames_out"] > 0 and 0 <= waiting <= 3 and (waiting == 0 or up["queued_bytes"] > 0), up
        assert st["peers"]["app"] == f"{dev}:{BAUD}"


async def test_mavsdk_over_the_pty() -> None:
    async with SitlProcess(wind="calm", seed=5, gcs=False, speed=1.0) as sitl, \
            FaultProxy(f"pty:{BAUD}", sitl.client_url, "clean", seed=1, stats_interval_s=0) as proxy:
        await proxy.wait_vehicle(20.0)
        async with open_link(proxy.app_url_mavsdk, "mavsdk") as link:
            s = await _first_state(link)
            assert s.t_s > 0.0
            await proxy.wait_app(10.0)
            rate, st = await _bytes_rate(proxy, 2.0)
        print(f"MAVSDK over the pty ({proxy.app_url_mavsdk}): {rate:.0f} B/s down, "
              f"{st['uplink']['frames_in']} frames up, overflow drops {st['downlink']['dropped']['overflow']}")
        assert 0 < rate <= LINE_BYTES_S * 1.05 and st["uplink"]["frames_in"] > 0


class _Vehicle(asyncio.DatagramProtocol):
    """A UDP 'vehicle': counts the bytes the proxy forwards up to it."""

    def __init__(self) -> None:
        self.got = 0
        self.changed = asyncio.Event()

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.got += len(data)
        self.changed.set()


async def _until(event: asyncio.Event, cond: Any, timeout_s: float) -> None:
    async def wait() -> None:
        while not cond():
            event.clear()
            await event.wait()

    await asyncio.wait_for(wait(), timeout_s)


async def test_the_pty_paces_both_ways_at_the_baud_rate() -> None:
    """No SITL: a UDP 'vehicle' floods the pty; the reader sees no more than the line carries,
    and what the app writes reaches the vehicle no faster than the line carries it."""
    import serial  # type: ignore[import-untyped, unused-ignore]
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    loop = asyncio.get_running_loop()
    mav: Any = mavlink2.MAVLink(None, 1, 1)
    async with FaultProxy("pty:19200", "udpin:127.0.0.1:0", "clean", seed=1, stats_interval_s=0) as proxy:
        port = int(proxy.vehicle_side_url.rsplit(":", 1)[1])
        tr, vehicle = await loop.create_datagram_endpoint(_Vehicle, remote_addr=("127.0.0.1", port))
        ser = serial.Serial(proxy.app_url.split(",")[0], 19200, timeout=0)
        readable = asyncio.Event()
        loop.add_reader(ser.fileno(), readable.set)
        got = bytearray()
        try:
            frame = mav.attitude_encode(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(mav)
            t0 = loop.time()
            for _ in range(40):  # 40 frames at once, 1.6 kB: 0.8 s of a 19200-baud line
                tr.sendto(frame)

            def all_read() -> bool:
                got.extend(ser.read(4096))
                return len(got) >= 40 * len(frame)

            await _until(readable, all_read, 20.0)
            assert bytes(got) == frame * 40
            assert loop.time() - t0 >= 39 * len(frame) * 10 / 19200  # the last frame cannot come earlier
            up = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
            t1 = loop.time()
            ser.write(up * 20)
            await _until(vehicle.changed, lambda: vehicle.got >= 20 * len(up), 20.0)
            assert vehicle.got == 20 * len(up) and proxy.stats()["uplink"]["frames_in"] == 20
            assert loop.time() - t1 >= 19 * len(up) * 10 / 19200
        finally:
            loop.remove_reader(ser.fileno())
            ser.close()
            tr.close()
