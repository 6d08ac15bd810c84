"""The app hands the vehicle back to its own hold when it decides to stop.

Against the bundled SITL over loopback: a failure inside the control loop (PX4 face)
and a hold the vehicle never confirms (ArduPilot face: the app stops its heartbeat and
the vehicle's GCS failsafe takes over); the check command on both faces.
"""

from __future__ import annotations

import asyncio
import sys
from typing import Any

import pytest

from hexdob_gcs.api import FlightAborted, UnsafeFailsafe, connect
from hexdob_gcs.link import open_link
from hexdob_gcs.link.base import LinkError
from hexdob_gcs.types import FlightMode, Heartbeat, StatusText
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _watch(link: Any, mode: FlightMode) -> asyncio.Event:
    seen = asyncio.Event()
    link.add_listener(lambda ev: seen.set() if isinstance(ev, Heartbeat) and ev.mode is mode and ev.armed
                      else None)
    return seen


async def test_a_failure_in_the_control_loop_hands_the_vehicle_to_its_own_hold() -> None:
    async with SitlProcess(wind="steady-5", seed=3, lockstep=True) as sitl:
        assert sitl.gcs_url is not None
        async with open_link(sitl.gcs_url) as gcs, connect(sitl.client_url, clock="lockstep") as vehicle:
            in_hold = _watch(gcs, FlightMode.HOLD)
            handed = asyncio.Event()
            vehicle.on_hand_back = lambda res: handed.set()
            await vehicle.takeoff(1.5, settle_s=0.5)
            hold = asyncio.create_task(vehicle.hold(60.0))
            t0 = vehicle.loop.last_sample.t_s  # type: ignore[union-attr]
            await vehicle.loop.wait_for(lambda s: s.t_s >= t0 + 0.5, 10.0)

            def broken(state: Any, dt_s: float) -> None:
                raise ZeroDivisionError("a bug in a period")

            vehicle.loop._period = broken  # type: ignore[method-assign]
            await asyncio.wait_for(handed.wait(), 15.0)
            with pytest.raises(FlightAborted, match="handed the vehicle back|control loop failed"):
                await asyncio.wait_for(hold, 5.0)
            res = vehicle.handed_back
            assert res is not None and res.confirmed and res.mode == "HOLD", res
            await asyncio.wait_for(in_hold.wait(), 5.0)  # the vehicle's own word, on another link
            assert "ZeroDivisionError" in vehicle.loop.failure
            assert any(e.kind == "handover" and "control loop failed" in e.text for e in vehicle.events)
            assert gcs.snapshot.status.armed  # holding, not dropped


async def test_ardupilot_hold_never_confirmed_is_left_to_its_gcs_failsafe() -> None:
    async with SitlProcess(wind="steady-5", seed=4, lockstep=True, autopilot="ardupilot") as sitl:
        assert sitl.gcs_url is not None
        async with open_link(sitl.gcs_url, source_system=250) as gcs, \
                connect(sitl.client_url, clock="lockstep", failsafe="configure") as vehicle:
            texts: list[str] = []
            gcs.add_listener(lambda ev: texts.append(ev.text) if isinstance(ev, StatusText) else None)
            landing = _watch(gcs, FlightMode.LAND)
            pre = vehicle.preflight
            assert pre is not None and pre.report.safe and pre.report.takeover_s == 2.0
            assert vehicle.link.source_system == 255  # ArduPilot's GCS id, taken by default
            await vehicle.takeoff(1.5, settle_s=0.5)

            async def no_answer(mode: FlightMode) -> None:  # a link that carries nothing up
                raise LinkError(f"set mode {mode.value}: no COMMAND_ACK")

            vehicle.link.set_mode = no_answer  # type: ignore[method-assign]
            res = await asyncio.wait_for(vehicle.release(), 20.0)
            assert res is not None and not res.confirmed, res
            assert "failsafe took over (LAND)" in res.how, res
            await asyncio.wait_for(landing.wait(), 5.0)
            assert any("GCS Failsafe" in t for t in texts), texts


def _check_cli(url: str, *extra: str) -> Any:
    return asyncio.create_subprocess_exec(sys.executable, "-m", "hexdob_gcs.cli", "check", "--connect", url,
                                          *extra, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)


async def _run(url: str, *extra: str) -> tuple[int, str, str]:
    p = await _check_cli(url, *extra)
    out, err = await asyncio.wait_for(p.communicate(), 60.0)
    assert p.returncode is not None
    return p.returncode, out.decode(), err.decode()


async def test_check_command_refuses_configures_and_passes_on_the_ardupilot_face() -> None:
    async with SitlProcess(wind="calm", seed=5, autopilot="ardupilot") as sitl:
        assert sitl.gcs_url is not None
        rc, out, err = await _run(sitl.gcs_url)
        assert rc == 4, (out, err)
        assert "UNSAFE" in out and "FS_GCS_ENABLE=1 FS_GCS_TIMEOUT=2" in out and "Traceback" not in err
        rc, out, err = await _run(sitl.gcs_url, "--configure-failsafe")
        assert rc == 0, (out, err)
        assert "changed FS_GCS_ENABLE: 0 -> 1" in out and "changed FS_GCS_TIMEOUT: 5 -> 2" in out
        rc, out, _ = await _run(sitl.gcs_url, "--json")
        import json

        doc = json.loads(out)
        assert rc == 0 and doc["report"]["safe"] and doc["report"]["takeover_s"] == 2.0
        # an explicit id that is not the vehicle's GCS id: refused, naming the fix
        rc, out, _ = await _run(sitl.gcs_url, "--source-system", "245")
        assert rc == 4 and "MAV_GCS_SYSID=245" in out and "--source-system 255" in out


async def test_fly_refuses_take_off_on_a_vehicle_with_no_usable_failsafe() -> None:
    async with SitlProcess(wind="calm", seed=6, lockstep=True) as sitl:
        assert sitl.gcs_url is not None
        async with open_link(sitl.gcs_url) as gcs:
            await gcs.wait_vehicle(timeout_s=10.0)
            assert await gcs.set_param("COM_OBL_RC_ACT", 7) == 7  # disarm when offboard is lost: it falls
        async with connect(sitl.client_url, clock="lockstep") as vehicle:
            with pytest.raises(UnsafeFailsafe, match="COM_OBL_RC_ACT = 7") as exc:
                await vehicle.takeoff(1.0)
            assert exc.value.report.fix_text() == "COM_OBL_RC_ACT=5"
            assert not vehicle.link.snapshot.status.armed  # nothing was armed
