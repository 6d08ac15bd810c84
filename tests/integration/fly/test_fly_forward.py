"""``fly --forward``: MAVProxy (and a pymavlink ground station) beside the app on the
bundled SITL. The vehicle's frames reach them unchanged, the app's d̂/u_r/u as
NAMED_VALUE_FLOAT, their commands reach the vehicle, a mode change from there is a
take-over; endpoints that cannot open are refused before take-off; floods and garbage
are counted, not flown."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import TakenOver, connect
from hexdob_gcs.link import open_link
from hexdob_gcs.link.codec import MavCodec
from hexdob_gcs.types import FlightMode
from sitl.launcher import SitlProcess, free_udp_port

from .conftest import REPO, fly_cli, step
from .forward_helpers import MavProxy, named_values, seen, short_mission

pytestmark = [pytest.mark.integration, pytest.mark.slow]

APP_SYSTEM = 245
DOB_NAMES = {"DHAT_N", "DHAT_E", "UR_N", "UR_E", "U_N", "U_E", "DOB_ON"}


@pytest.mark.timeout(120)
def test_fly_forward_mavproxy_sees_vehicle_and_app_and_is_answered(tmp_path: Path) -> None:
    port = free_udp_port()
    mp = MavProxy(tmp_path, f"udpin:127.0.0.1:{port}")
    try:
        mp.wait_for("Waiting for heartbeat")
        code, s, err = fly_cli(str(short_mission(tmp_path / "m.toml")), "--sitl", "calm", "--seed", "4",
                               "--no-identify", "--forward", f"udpout:127.0.0.1:{port}", timeout_s=100.0)
        assert code == 0, (s.get("error"), err[-2000:])
        mp.wait_for("Received")  # its PARAM_REQUEST_LIST reached the vehicle, the list came back
    finally:
        lines = mp.stop()
    assert step(s, "hold")["completed"]
    ep = s["forward"]["endpoints"][f"udpout:127.0.0.1:{port}"]
    assert ep["frames_out"] > 500 and ep["frames_in"] > 0
    assert ep["dropped_garbage_bytes"] == ep["dropped_flood_frames"] == ep["dropped_out_frames"] == 0
    text = "\n".join(lines)
    assert "Detected vehicle 1:1" in text and "OFFBOARD" in text, text
    msgs = mp.tlog()
    kinds = seen(msgs)
    assert kinds[("HEARTBEAT", 1, 1)] >= 2
    assert kinds[("PARAM_VALUE", 1, 1)] >= 10
    assert named_values(msgs, APP_SYSTEM) >= DOB_NAMES
    dhat = [m for m in msgs if m.get_type() == "DEBUG_VECT" and m.get_srcSystem() == APP_SYSTEM]
    assert len(dhat) >= 3 * 10  # about 10 Hz of vehicle time, 3 vectors each, over > 5 s
    # what the text summary says
    from hexdob_gcs.cli.fly import format_summary

    assert f"forward: udpout:127.0.0.1:{port} out" in format_summary(s)


async def _flood(port: int, seed: int) -> int:
    """Garbage and a burst of 5000 heartbeats into a udpin endpoint; the bytes sent."""
    import random

    rng = random.Random(seed)
    gcs = MavCodec(251, 190)
    hb = gcs.pack(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setblocking(False)
        sent = 0
        for k in range(5000):
            data = bytes(rng.randrange(256) for _ in range(64)) if k % 10 == 0 else hb * 20
            try:
                s.sendto(data, ("127.0.0.1", port))
                sent += len(data)
            except BlockingIOError:
                await asyncio.sleep(0)
        return sent


@pytest.mark.timeout(120)
async def test_forward_second_gcs_commands_pass_takeover_seen_flood_counted() -> None:
    async with SitlProcess(wind="calm", seed=5, lockstep=True) as sitl, connect(
            sitl.client_url, clock="lockstep", on_exit="land",
            forward=["tcpin:127.0.0.1:0", "udpin:127.0.0.1:0"]) as vehicle:
        (_, tcp_port), (_, udp_port) = vehicle.forwarder.local_addresses()
        async with open_link(f"tcp:127.0.0.1:{tcp_port}", source_system=250) as gcs:
            await _second_gcs_flight(vehicle, gcs, udp_port)
        stats = vehicle.forwarder.stats()
    tcp = stats["endpoints"]["tcpin:127.0.0.1:0"]  # named as given
    udp = stats["endpoints"]["udpin:127.0.0.1:0"]
    assert tcp["frames_in"] > 0 and tcp["frames_out"] > 500 and tcp["dropped_flood_frames"] == 0
    assert udp["dropped_flood_frames"] + udp["dropped_flood_bytes"] > 0
    assert udp["dropped_garbage_bytes"] > 0
    assert udp["frames_in"] <= 2000 * 0.5 + 2000 * 60  # bounded by the guard


async def _second_gcs_flight(vehicle: Any, gcs: Any, udp_port: int) -> None:
    app_values: set[str] = set()
    parser = MavCodec()

    def on_packet(direction: str, data: bytes) -> None:
        if direction == "in" and data[0] == 0xFD and data[5] == APP_SYSTEM and data[7] == 251:  # NAMED_VALUE_FLOAT
            for m in parser.feed(data, datagram=True):
                name = m.name.decode() if isinstance(m.name, bytes) else str(m.name)
                app_values.add(name.rstrip("\x00"))

    gcs.add_packet_listener(on_packet)
    await gcs.wait_vehicle(10.0)
    assert gcs.target_system == 1  # the app's own heartbeats (a GCS) are not taken for the vehicle
    assert await gcs.get_param("COM_OF_LOSS_T", timeout_s=5.0) == pytest.approx(1.0)
    await vehicle.takeoff(1.0, settle_s=0.5)
    assert vehicle.link.target_system == 1 and vehicle.link.source_system == APP_SYSTEM
    hold = asyncio.create_task(vehicle.hold(60.0))
    t0 = vehicle.loop.last_sample.t_s
    await _flood(udp_port, seed=9)
    await vehicle.loop.wait_for(lambda s: s.t_s >= t0 + 1.0, 20.0)
    assert not hold.done()  # the flood did not stop the flight
    await gcs.set_mode(FlightMode.HOLD)  # through the forwarder; its ACK came back to the GCS
    with pytest.raises(TakenOver, match="HOLD"):
        await asyncio.wait_for(hold, 20.0)
    assert {"DHAT_N", "U_N", "DOB_ON"} <= app_values


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hexdob_gcs", "fly", "hover", *args], capture_output=True,
                          text=True, timeout=60, cwd=REPO)


def test_fly_forward_refused_before_take_off_naming_the_endpoint() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        taken = busy.getsockname()[1]
        p = _run("--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--timeout", "5",
                 "--forward", "udpout:127.0.0.1:14550", "--forward", f"udpin:127.0.0.1:{taken}")
    assert p.returncode == 3, p.stderr
    assert f"cannot open forward endpoint udpin:127.0.0.1:{taken}" in p.stderr and "Traceback" not in p.stderr
    p = _run("--forward", "tcp:127.0.0.1:5760")
    assert p.returncode == 3 and "a forward endpoint is udpout" in p.stderr and "Traceback" not in p.stderr
    p = _run("--forward", "udpout:127.0.0.1:14550", "--backend", "mavsdk")
    assert p.returncode == 2 and "use --backend pymavlink" in p.stderr and "Traceback" not in p.stderr
