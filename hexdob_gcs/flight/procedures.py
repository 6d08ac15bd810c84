"""Missions flown step by step through the vehicle's procedures."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from hexdob_gcs.flight import autoid
from hexdob_gcs.flight import mission as m
from hexdob_gcs.flight.errors import FlightAborted, GeofenceStop
from hexdob_gcs.flight.stats import StepStats
from hexdob_gcs.flight.vehicle import Vehicle
from hexdob_gcs.link.base import CommandDenied
from hexdob_gcs.types import Setpoint


async def run_mission(vehicle: Vehicle, mission: Any,
                      on_step: Callable[[int, StepStats], None] | None = None) -> list[StepStats]:
    """Fly a :class:`hexdob_gcs.flight.mission.Mission` step by step; returns the step stats.

    Raises :class:`FlightAborted` (the message names the step) if a step cannot finish,
    :class:`CommandDenied` if the vehicle refuses OFFBOARD or arming.
    """
    has_dob = bool(getattr(vehicle.loop.controller, "has_dob", False))
    spec = getattr(mission, "geofence", None)
    if spec is not None and vehicle.geofence is None:
        vehicle.set_geofence(spec.fence())  # the command line's fence, when given, wins
    out: list[StepStats] = []
    for i, step in enumerate(mission.steps):
        if has_dob:
            vehicle.set_dob(mission.dob_for(step))
        speed = mission.speed_for(step)
        climb = mission.climb_speed_for(step)
        if step.yaw_deg is not None:
            sp = vehicle.loop.setpoint
            vehicle.loop.setpoint = Setpoint(sp.position_ned_m, yaw_rad=math.radians(step.yaw_deg))
        try:
            if isinstance(step, m.TakeoffStep):
                st = await vehicle.takeoff(step.alt_m, climb_speed_m_s=climb, settle_s=step.settle_s)
            elif isinstance(step, m.GotoStep):
                st = await vehicle.goto(*step.position_ned_m, speed_m_s=speed, climb_speed_m_s=climb,
                                        tolerance_m=step.tolerance_m, settle_s=step.settle_s,
                                        timeout_s=step.timeout_s)
            elif isinstance(step, m.HoldStep):
                st = await vehicle.hold(step.duration_s)
            elif isinstance(step, m.PathStep):
                st = await vehicle.path(step.shape, size_m=step.size_m, period_s=step.period_s, laps=step.laps)
            elif isinstance(step, m.LandStep):
                st = await vehicle.land(descent_speed_m_s=climb, disarm=step.disarm, timeout_s=step.timeout_s)
            elif isinstance(step, m.IdentifyStep):
                st = await autoid.run_step(vehicle, step)
            else:  # pragma: no cover - parse_mission only builds the types above
                raise TypeError(f"unknown step {step!r}")
        except GeofenceStop as exc:
            if vehicle.steps:
                vehicle.steps[-1].index = i
            # hold at the fence, then land: the mission ends there
            await vehicle.fence_hold_and_land()
            raise GeofenceStop(f"{mission.step_name(i)}: {exc}; held {vehicle.geofence.land_after_s if vehicle.geofence else 0:g} s "
                               "at the fence, then landed") from None
        except FlightAborted as exc:
            if vehicle.steps:
                vehicle.steps[-1].index = i
            raise type(exc)(f"{mission.step_name(i)}: {exc}") from None
        except CommandDenied as exc:
            exc.args = (f"{mission.step_name(i)}: {exc}",)
            raise
        st.index = i
        st.name = m.step_type(step) if not isinstance(step, m.PathStep) else f"path:{step.shape}"
        out.append(st)
        if on_step is not None:
            on_step(i, st)
    return out
