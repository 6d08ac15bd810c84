"""The ArduPilot face: the app flies it in GUIDED_NOGPS with normalized thrust."""

from __future__ import annotations

from typing import Any

import pytest

from hexdob_gcs.api import connect
from hexdob_gcs.types import Autopilot, FlightMode
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.slow]

GUIDED_NOGPS = 20
GUID_OPTIONS_THRUST = 8


async def test_fly_ardupilot_guided_nogps_normalized_thrust(flyh: Any) -> None:
    from hexdob_gcs.link import open_link

    sitl = SitlProcess(wind="steady-5", seed=2, lockstep=True, autopilot="ardupilot")
    async with sitl:
        assert sitl.gcs_url is not None
        async with open_link(sitl.gcs_url) as gcs:  # a user retunes its position controller
            await gcs.wait_vehicle(timeout_s=10.0)
            assert await gcs.set_param("PSC_NE_VEL_P", 2.2) == pytest.approx(2.2)
        async with connect(sitl.client_url, clock="lockstep", on_exit="land",
                           failsafe="configure") as vehicle:
            await _fly_guided_nogps(vehicle, flyh)


async def _fly_guided_nogps(vehicle: Any, flyh: Any) -> None:
    link: Any = vehicle.link
    assert link.autopilot is Autopilot.ARDUPILOT  # detected from the heartbeat
    # the cascade flies the vehicle's own horizontal gains (ArduPilot's PSC_NE_* names)
    g = vehicle.loop.controller.gains
    assert (g.xy_p, g.xy_vel_p, g.xy_vel_i, g.xy_vel_d) == pytest.approx((0.95, 2.2, 0.4, 0.2))
    await vehicle.takeoff(1.5, settle_s=2.0)
    hb = link.hub.heartbeat
    assert hb.custom_mode == GUIDED_NOGPS and hb.mode is FlightMode.OFFBOARD
    guid = await link.get_param("GUID_OPTIONS")
    assert guid is not None and int(guid) & GUID_OPTIONS_THRUST  # thrust is normalized
    hold = await vehicle.hold(8.0)
    # normalized thrust holds height: the hover thrust is what the vehicle needs
    st = vehicle.link.snapshot.state
    assert st is not None and st.position_ned_m[2] == pytest.approx(vehicle.ground_down_m - 1.5, abs=0.15)
    assert hold.rms_err_m < 0.3, hold.as_dict()
    flyh.record_figure(test="ardupilot", wind="steady-5", hold_rms_m=hold.rms_err_m)
    await vehicle.land()
    assert not vehicle.link.snapshot.status.armed


# hold: BRAKE, not LOITER (LOITER follows the pilot's throttle: at its minimum it descends)
@pytest.mark.parametrize(("on_exit", "mode_number"), [("hold", 17), ("land", 9)])
async def test_fly_ardupilot_exit_leaves_brake_or_land(on_exit: str, mode_number: int) -> None:
    import asyncio

    from hexdob_gcs.link import open_link
    from hexdob_gcs.types import Heartbeat

    sitl = SitlProcess(wind="calm", seed=2, lockstep=True, autopilot="ardupilot")
    async with sitl:
        assert sitl.gcs_url is not None
        async with open_link(sitl.gcs_url) as gcs:
            seen = asyncio.Event()
            gcs.add_listener(lambda ev: seen.set() if isinstance(ev, Heartbeat) and ev.custom_mode == mode_number
                             and ev.armed else None)
            async with connect(sitl.client_url, clock="lockstep", on_exit=on_exit,
                               failsafe="configure") as vehicle:
                await vehicle.takeoff(1.0, settle_s=0.5)
                await vehicle.hold(1.0)
            # leaving the context while airborne hands the vehicle to BRAKE / LAND
            await asyncio.wait_for(seen.wait(), 5.0)
