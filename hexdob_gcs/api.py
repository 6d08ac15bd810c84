"""The public Python API for scripts: connect, take off, fly, hold, land.

::

    import asyncio
    from hexdob_gcs.api import connect, excite

    async def main():
        async with connect("udpin:127.0.0.1:14540") as vehicle:
            await vehicle.takeoff(2.0)
            await vehicle.hold(30)
            await excite(vehicle, amplitude_deg=3.0)  # roll/pitch doublets, to identify
            await vehicle.land()

    asyncio.run(main())

This module only re-exports: the vehicle and its procedures live in
:mod:`hexdob_gcs.flight.vehicle`, ``connect`` in :mod:`hexdob_gcs.flight.session`, the
control loop in :mod:`hexdob_gcs.flight.loop`, missions in :mod:`hexdob_gcs.flight.mission`,
excitation and in-flight identification in :mod:`hexdob_gcs.flight.excite` and
:mod:`hexdob_gcs.flight.autoid` (see ``docs/architecture.md``).
"""

from __future__ import annotations

from hexdob_gcs.flight.errors import FlightAborted, GeofenceStop, TakenOver, UnsafeFailsafe
from hexdob_gcs.flight.excite import ExcitationAborted, excite
from hexdob_gcs.flight.limits import VehicleLimits, read_vehicle_limits, watchdog_stop_for
from hexdob_gcs.flight.loop import ControlLoop, LoopSample
from hexdob_gcs.flight.mission import Mission, parse_mission
from hexdob_gcs.flight.procedures import run_mission
from hexdob_gcs.flight.session import connect
from hexdob_gcs.flight.stats import StepStats, VehicleEvent
from hexdob_gcs.flight.touchdown import TOUCHDOWN_LOW_THRUST_S, TOUCHDOWN_STILL_S, Touchdown
from hexdob_gcs.flight.vehicle import ON_EXIT, Vehicle, climb_reference

__all__ = [
    "ON_EXIT", "TOUCHDOWN_LOW_THRUST_S", "TOUCHDOWN_STILL_S", "ControlLoop", "ExcitationAborted",
    "FlightAborted", "GeofenceStop", "LoopSample", "Mission", "StepStats", "TakenOver", "Touchdown",
    "UnsafeFailsafe", "Vehicle", "VehicleEvent", "VehicleLimits", "climb_reference", "connect", "excite",
    "parse_mission", "read_vehicle_limits", "run_mission", "watchdog_stop_for",
]
