"""The app flies ArduPilot's own ArduCopter SITL (hexa): missions end disarmed, a pilot's
mode change stops the targets, a lost link leaves ArduPilot to its own failsafe, and no
STATUSTEXT complains about a message ArduPilot does not have."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from hexdob_gcs.api import TakenOver, connect, run_mission
from hexdob_gcs.cli.fly import resolve_mission_path
from hexdob_gcs.flight.mission import load_mission
from hexdob_gcs.link import open_link
from hexdob_gcs.proxy import FaultProxy
from hexdob_gcs.types import FlightMode

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(240)]

SPEEDUP = 5.0


def _complaints(vehicle: Any) -> list[str]:
    return [e.text for e in vehicle.events if e.kind == "statustext" and "No ap_message" in e.text]


async def test_ardupilot_mission_ends_disarmed_without_complaints(ardupilot_factory: Any) -> None:
    ap = await ardupilot_factory(speedup=SPEEDUP, wind="steady-5")
    ap.start_wind()
    mission = load_mission(resolve_mission_path("ci_hover"))
    async with connect(ap.client_url, controller="pid", failsafe="configure") as vehicle:
        steps = await run_mission(vehicle, mission)
        assert all(s.completed for s in steps)
        assert not vehicle.link.snapshot.status.armed  # success means disarmed
        assert vehicle.loop.clock == "telemetry"  # a real-time vehicle, asked not timed
        info = vehicle.link.vehicle_info
        assert info is not None and not info.bundled_sitl
        st = vehicle.loop.stats()
        assert st["states_reused"] == 0 and st["invalid_targets"] == 0
        assert st["telemetry_rate_hz"] == pytest.approx(100.0, rel=0.15)
        hold = steps[1]
        assert hold.rms_err_m < 0.5  # holds in 5 m/s (ArduPilot's own hover thrust and tilt limit)
        assert vehicle.loop.controller.hover_thrust_norm == pytest.approx(0.39, abs=0.06)  # MOT_THST_HOVER
        assert vehicle.loop.controller.tilt_max_deg <= 30.0 + 1e-9  # ATC_ANGLE_MAX caps the 35 deg
        assert _complaints(vehicle) == []


async def test_ardupilot_pilot_mode_change_stops_the_targets(ardupilot_factory: Any) -> None:
    ap = await ardupilot_factory(speedup=SPEEDUP)
    async with open_link(ap.gcs_url, source_system=255) as gcs:
        await gcs.wait_vehicle(10.0)
        async with connect(ap.client_url, controller="pid", on_exit="land", failsafe="configure") as vehicle:
            sent = [0]
            vehicle.link.add_packet_listener(
                lambda d, b: sent.__setitem__(0, sent[0] + 1) if d == "out" and len(b) > 9
                and int.from_bytes(b[7:10], "little") == 82 else None)
            await vehicle.takeoff(1.5, settle_s=1.0)
            hold = asyncio.create_task(vehicle.hold(60.0))
            t0 = vehicle.loop.last_sample.t_s  # type: ignore[union-attr]
            await vehicle.loop.wait_for(lambda s: s.t_s >= t0 + 1.0, 20.0)
            await gcs.set_mode(FlightMode.HOLD)  # the pilot flips to LOITER
            with pytest.raises(TakenOver, match="LOITER|HOLD"):
                await asyncio.wait_for(hold, 20.0)
            n = sent[0]
            t1 = (await vehicle.link.next_state(-1.0, 5.0)).t_s
            await vehicle.link.next_state(t1 + 2.0, 20.0)  # two seconds of ArduPilot's time
            assert sent[0] == n  # not one more target
            assert _complaints(vehicle) == []
        # and leaving connect() (on_exit = land) did not touch the pilot's LOITER
        t2 = (await gcs.next_state(-1.0, 5.0)).t_s
        await gcs.next_state(t2 + 1.0, 20.0)
        assert gcs.snapshot.status.mode is FlightMode.HOLD


async def test_ardupilot_link_loss_leaves_it_to_its_own_failsafe(ardupilot_factory: Any) -> None:
    """The app as ArduPilot's ground station (system 255, MAV_GCS_SYSID): with
    FS_GCS_ENABLE = 1 ArduPilot switches to RTL (or LAND this close to home) when the
    GCS heartbeats stop for FS_GCS_TIMEOUT (the app takes the vehicle's GCS id and beats every
    0.25 s of its time by itself: no option needed). When the link is back the app sees the mode
    it did not ask for, reports it as a take-over and sends nothing more (ARDUPILOT.md)."""
    ap = await ardupilot_factory(speedup=SPEEDUP, params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 2})
    async with FaultProxy("tcpin:127.0.0.1:0", ap.client_url, "clean", seed=1) as proxy, \
            connect(proxy.app_url, controller="pid") as vehicle:
        await vehicle.takeoff(2.0, settle_s=1.0)
        hold = asyncio.create_task(vehicle.hold(120.0))
        t0 = vehicle.loop.last_sample.t_s  # type: ignore[union-attr]
        await vehicle.loop.wait_for(lambda s: s.t_s >= t0 + 1.0, 20.0)
        proxy.blackout(2.0)  # wall seconds: ~10 s of ArduPilot's time at speedup 5
        with pytest.raises(TakenOver, match="RTL|LAND"):
            await asyncio.wait_for(hold, 60.0)
        assert vehicle.link.snapshot.status.mode in (FlightMode.RTL, FlightMode.LAND)
        assert any(e.kind == "takeover" for e in vehicle.events)
        n_sent = vehicle.loop.stats()["sent"]
        t_back = (await vehicle.link.next_state(-1.0, 30.0)).t_s
        await vehicle.link.next_state(t_back + 2.0, 30.0)  # two seconds of its time later
        assert vehicle.loop.stats()["sent"] == n_sent  # the app does not fight the failsafe
        assert vehicle.link.snapshot.status.mode in (FlightMode.RTL, FlightMode.LAND)
        # its own word for it ("GCS Failsafe On" may be lost in the blackout, "... Cleared"
        # follows the mode change the app reacted to)
        assert any(e.kind == "statustext" and "failsafe" in e.text.lower() for e in vehicle.events)
