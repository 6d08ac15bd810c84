"""MAVSDK 4 (native) flies the SITL unmodified: discovery, telemetry, arm, offboard attitude."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from typing import Any, TypeVar

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

T = TypeVar("T")


async def first(gen: AsyncIterator[T], cond: Callable[[T], bool] = lambda _: True,
                timeout_s: float = 5.0) -> T:
    """First item of a MAVSDK stream matching ``cond``; the stream is always closed."""
    async def _find() -> T:
        async for item in gen:
            if cond(item):
                return item
        raise AssertionError("stream ended")
    try:
        return await asyncio.wait_for(_find(), timeout_s)
    finally:
        await gen.aclose()  # type: ignore[attr-defined]


async def test_mavsdk_sees_px4_hexarotor_and_flies_offboard_attitude() -> None:
    async with SitlProcess(gcs=False, seed=2) as sitl:
        mav: Any = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await mav.add_any_connection(sitl.mavsdk_url)
            system = await mav.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK found no autopilot"
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            info = InfoAsync(system)
            assert Autopilot(await system.autopilot_type()) is Autopilot.PX4
            assert Vehicle(await system.vehicle_type()) is Vehicle.MULTICOPTER
            assert await system.has_autopilot()
            version = await info.get_version()
            assert version.flight_sw_major == 1
            pv = await first(tel.subscribe_position_velocity_ned())
            assert abs(pv.position.down_m) < 0.2
            att = await first(tel.subscribe_attitude_euler())
            assert abs(att.roll_deg) < 2 and abs(att.pitch_deg) < 2
            imu = await first(tel.subscribe_imu())
            assert -10.3 < imu.acceleration_frd.down_m_s2 < -9.3
            await first(tel.subscribe_home())
            assert FlightMode(await first(tel.subscribe_flight_mode())) is FlightMode.HOLD

            await act.arm()
            await first(tel.subscribe_armed(), lambda a: bool(a))
            await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.6))
            await off.start()
            await first(tel.subscribe_flight_mode(), lambda m: FlightMode(m) is FlightMode.OFFBOARD)
            # climb with thrust, then descend
            await first(tel.subscribe_position_velocity_ned(), lambda p: p.position.down_m < -2.0,
                        timeout_s=10.0)
            await first(tel.subscribe_in_air(), lambda a: bool(a))
            await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.2))
            await first(tel.subscribe_position_velocity_ned(), lambda p: p.velocity.down_m_s > 1.0,
                        timeout_s=10.0)
            await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.37))
            await off.stop()
            mode = await first(tel.subscribe_flight_mode(), lambda m: FlightMode(m) is not FlightMode.OFFBOARD)
            assert FlightMode(mode) is FlightMode.HOLD
        finally:
            mav.destroy()
