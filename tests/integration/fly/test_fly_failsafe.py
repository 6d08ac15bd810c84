"""Cutting the link mid-flight: the app's watchdog trips (level hold at 0.3 s, stream
stopped at 1 s), then the SITL's own offboard-loss failsafe takes the vehicle to HOLD.

The cut is real: the app talks to the SITL through a loopback UDP relay that drops every
datagram in both directions while cut, like a radio going out of range.
"""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import pytest

from hexdob_gcs.api import FlightAborted, connect
from hexdob_gcs.flight.loop import Watchdog
from hexdob_gcs.link import open_link
from hexdob_gcs.types import FlightMode, Heartbeat, StatusText
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.slow]


class UdpRelay:
    """SITL (udpout to ``vehicle_port``) <-> relay <-> app (udpin on ``app_port``)."""

    def __init__(self, vehicle_port: int) -> None:
        self.vehicle_port = vehicle_port
        self.cut = False  # both directions
        self.cut_down = False  # vehicle -> app only (telemetry lost, uplink still up)
        self.dropped = 0
        self.vehicle_addr: Any = None
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        self.app_port = s.getsockname()[1]
        s.close()
        self._up: asyncio.DatagramTransport | None = None
        self._down: asyncio.DatagramTransport | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        relay = self

        class FromVehicle(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                relay.vehicle_addr = addr
                if relay.cut or relay.cut_down:
                    relay.dropped += 1
                elif relay._down is not None:
                    relay._down.sendto(data, ("127.0.0.1", relay.app_port))

        class FromApp(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                if relay.cut or relay.vehicle_addr is None:
                    relay.dropped += 1
                elif relay._up is not None:
                    relay._up.sendto(data, relay.vehicle_addr)

        self._up, _ = await loop.create_datagram_endpoint(FromVehicle, local_addr=("127.0.0.1", self.vehicle_port))
        self._down, _ = await loop.create_datagram_endpoint(FromApp, local_addr=("127.0.0.1", 0))

    def close(self) -> None:
        for t in (self._up, self._down):
            if t is not None:
                t.close()


CASES = [
    # pymavlink in lockstep, the whole link goes
    pytest.param("pymavlink", True, "both", id="pymavlink-lockstep-cut"),
    # MAVSDK on a real-time clock, only telemetry goes: MAVSDK would keep re-sending the
    # last setpoint at 20 Hz forever; the app's watchdog must stop that resend.
    pytest.param("mavsdk", False, "down", id="mavsdk-telemetry-cut"),
]


@pytest.mark.parametrize(("backend", "lockstep", "cut"), CASES)
async def test_fly_link_cut_trips_app_watchdog_then_sitl_failsafe(backend: str, lockstep: bool, cut: str) -> None:
    sitl = SitlProcess(wind="calm", seed=5, lockstep=lockstep, speed=1.0)
    relay = UdpRelay(sitl.api_port)
    await relay.start()
    gcs_texts: list[str] = []
    got_failsafe_text = asyncio.Event()
    in_hold_seen = asyncio.Event()

    def on_gcs(ev: Any) -> None:
        if isinstance(ev, StatusText):
            gcs_texts.append(ev.text)
            if "offboard lost" in ev.text.lower():
                got_failsafe_text.set()
        if isinstance(ev, Heartbeat) and ev.mode is FlightMode.HOLD and ev.armed:
            in_hold_seen.set()

    url = f"udpin://127.0.0.1:{relay.app_port}" if backend == "mavsdk" else f"udpin:127.0.0.1:{relay.app_port}"
    rate = 100.0 if lockstep else 50.0
    try:
        async with sitl:
            assert sitl.gcs_url is not None
            async with open_link(sitl.gcs_url) as gcs, connect(url, backend, clock="lockstep" if lockstep else "vehicle", rate_hz=rate) as vehicle:
                gcs.add_listener(on_gcs)
                await vehicle.takeoff(1.0, settle_s=0.5)
                hold = asyncio.create_task(vehicle.hold(120.0))
                t_now = vehicle.loop.last_sample.t_s  # type: ignore[union-attr]
                await vehicle.loop.wait_for(lambda s: s.t_s >= t_now + 1.0, 10.0)
                if cut == "both":
                    relay.cut = True
                else:
                    relay.cut_down = True
                t_cut = time.monotonic()
                s_hold = await vehicle.loop.wait_for(lambda s: s.watchdog is Watchdog.HOLD, 3.0)
                s_stop = await vehicle.loop.wait_for(lambda s: s.watchdog is Watchdog.STOPPED, 3.0)
                t_hold, t_stop = s_hold.mono_s - t_cut, s_stop.mono_s - t_cut
                assert 0.25 <= t_hold <= 0.5, t_hold
                assert s_hold.target is not None and s_hold.target.roll_rad == 0.0  # level hover
                assert 0.95 <= t_stop <= 1.3, t_stop
                with pytest.raises(FlightAborted, match="telemetry lost"):
                    await asyncio.wait_for(hold, 5.0)
                # The vehicle is in its own HOLD (seen on its GCS link, which the cut does
                # not touch): with the whole link gone the SITL got no setpoint for
                # COM_OF_LOSS_T = 1 s and fell back to HOLD, saying so; with only telemetry
                # gone the app's hand-back (HOLD commanded as it gave up) got there first.
                await asyncio.wait_for(in_hold_seen.wait(), 6.0)
                t_failsafe = time.monotonic() - t_cut
                if cut == "both":
                    await asyncio.wait_for(got_failsafe_text.wait(), 6.0)
                print(f"{backend}: hold {t_hold:.2f} s, stop {t_stop:.2f} s, SITL failsafe {t_failsafe:.2f} s after the cut")
                # app stop at 1 s + COM_OF_LOSS_T 1 s: without the app stopping MAVSDK's
                # resend, the SITL would only fall back after MAVSDK gives the system up
                # (measured ~11 s).
                assert t_failsafe < 3.0, t_failsafe
                # Link back: the app sees the vehicle in HOLD; its stream stays stopped.
                relay.cut = relay.cut_down = False
                in_hold = asyncio.Event()
                vehicle.link.add_listener(
                    lambda ev: in_hold.set() if isinstance(ev, Heartbeat) and ev.mode is FlightMode.HOLD else None
                )
                await asyncio.wait_for(in_hold.wait(), 5.0)
                assert vehicle.loop.watchdog is Watchdog.STOPPED
                texts = [e.text for e in vehicle.failsafes()]
                assert any("watchdog OK -> HOLD" in t for t in texts), texts
                assert any("HOLD -> STOPPED" in t for t in texts), texts
                assert any("OFFBOARD -> HOLD" in t for t in texts), texts
                st = vehicle.loop.stats()
                assert st["watchdog_hold_events"] == 1 and st["watchdog_stop_events"] == 1
    finally:
        relay.close()
    assert relay.dropped > 0
