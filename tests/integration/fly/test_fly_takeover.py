"""Never fight the pilot: a second ground station changes the mode or disarms mid-flight.

The bundled SITL's GCS link plays the other ground station (as MAVProxy or QGroundControl
would on a shared vehicle). The app must see it, stop its targets at once, report it as
a take-over (``fly`` exits 5), and leave the mode alone afterwards.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from typing import Any

import pytest

from hexdob_gcs.api import TakenOver, connect
from hexdob_gcs.link import open_link
from hexdob_gcs.types import FlightMode, Heartbeat
from sitl.launcher import REPO_ROOT, SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _count_targets(link: Any) -> list[int]:
    """A live count of the SET_ATTITUDE_TARGET packets the app's link sends."""
    n = [0]

    def on_packet(direction: str, data: bytes) -> None:
        # MAVLink 2: message id in bytes 7..9 (little endian); 82 = SET_ATTITUDE_TARGET
        if direction == "out" and len(data) > 9 and data[0] == 0xFD and int.from_bytes(data[7:10], "little") == 82:
            n[0] += 1

    link.add_packet_listener(on_packet)
    return n


async def _wait_mode(gcs: Any, mode: FlightMode, timeout_s: float = 5.0) -> None:
    got = asyncio.Event()
    remove = gcs.add_listener(lambda ev: got.set() if isinstance(ev, Heartbeat) and ev.mode is mode else None)
    try:
        if gcs.snapshot.status.mode is not mode:
            await asyncio.wait_for(got.wait(), timeout_s)
    finally:
        remove()


@pytest.mark.parametrize("what", ["mode", "disarm"])
async def test_fly_pilot_takes_over_app_stops_at_once(what: str) -> None:
    async with SitlProcess(wind="calm", seed=2, lockstep=True) as sitl:
        assert sitl.gcs_url is not None
        async with open_link(sitl.gcs_url, source_system=255) as gcs:
            await _fly_and_take_over(sitl, gcs, what)
            # leaving connect() (on_exit = "land") must not have touched the pilot's mode
            if what == "mode":
                await _wait_mode(gcs, FlightMode.HOLD)
                t = (await gcs.next_state(-1.0, 2.0)).t_s
                await gcs.next_state(t + 0.5, 10.0)
                assert gcs.snapshot.status.mode is FlightMode.HOLD
            else:
                assert not gcs.snapshot.status.armed


async def _fly_and_take_over(sitl: SitlProcess, gcs: Any, what: str) -> None:
    async with connect(sitl.client_url, clock="lockstep", on_exit="land") as vehicle:
        await gcs.wait_vehicle(5.0)
        sent = _count_targets(vehicle.link)
        await vehicle.takeoff(1.0, settle_s=0.5)
        hold = asyncio.create_task(vehicle.hold(60.0))
        t0 = vehicle.loop.last_sample.t_s  # type: ignore[union-attr]
        await vehicle.loop.wait_for(lambda s: s.t_s >= t0 + 1.0, 10.0)
        if what == "mode":
            await gcs.set_mode(FlightMode.HOLD)  # the pilot's "hold" switch
        else:
            await gcs.disarm(force=True)  # someone kills the motors
        with pytest.raises(TakenOver) as info:
            await asyncio.wait_for(hold, 10.0)
        reason = str(info.value)
        assert ("HOLD" in reason and "not asked by the app" in reason) if what == "mode" \
            else "disarmed, not by the app" in reason
        n_at_takeover = sent[0]
        assert vehicle.loop.handed_over
        assert any(e.kind == "takeover" for e in vehicle.events)
        # nothing more goes out, whatever telemetry comes in (the SITL free-runs now)
        t1 = (await gcs.next_state(-1.0, 2.0)).t_s
        await gcs.next_state(t1 + 1.0, 10.0)  # a second of vehicle time later
        assert sent[0] == n_at_takeover


async def test_fly_cli_exits_5_when_the_pilot_takes_over(tmp_path: Any) -> None:
    """``hexdob-gcs fly`` against a running SITL; a second GCS switches to HOLD mid-hold."""
    async with SitlProcess(wind="calm", seed=3, lockstep=True) as sitl:
        assert sitl.gcs_url is not None
        async with open_link(sitl.gcs_url, source_system=255) as gcs:
            await gcs.wait_vehicle(5.0)
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "hexdob_gcs.cli", "fly", "hover", "--connect", sitl.client_url, "--json",
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=str(REPO_ROOT))
            try:
                # wait until it flies: armed, OFFBOARD, 1.5 m up
                def flying() -> bool:
                    st = gcs.snapshot
                    return (st.status.armed and st.status.mode is FlightMode.OFFBOARD and st.state is not None
                            and st.state.position_ned_m[2] < -1.5)

                while not flying():
                    await gcs.next_state(gcs.snapshot.state.t_s if gcs.snapshot.state else -1.0, 30.0)
                await gcs.set_mode(FlightMode.HOLD)
                out, err = await asyncio.wait_for(proc.communicate(), 60.0)
            finally:
                if proc.returncode is None:
                    proc.kill()
                    await proc.wait()
    assert proc.returncode == 5, err.decode()
    summary = json.loads(out)
    assert "not asked by the app" in summary["taken_over"]
    assert any(f["text"].startswith("the vehicle left OFFBOARD for HOLD") for f in summary["failsafes"])
