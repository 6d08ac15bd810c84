"""Missions flown step by step through the vehicle's procedures."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from hexdob_gcs.flight import autoid, ownmodel
from hexdob_gcs.flight import mission as m
from hexdob_gcs.flight.errors import FlightAborted, GeofenceStop
from hexdob_gcs.flight.stats import StepStats
from hexdob_gcs.flight.vehicle import Vehicle
from hexdob_gcs.link.base import CommandDenied
from hexdob_gcs.types import Setpoint


async def fly_step(vehicle: Vehicle, mission: m.Mission, step: Any) -> StepStats:
    """Fly one mission step with the vehicle's procedure for its type (its speeds from
    the mission's defaults); returns the step's stats."""
    speed = mission.speed_for(step)
    climb = mission.climb_speed_for(step)
    if isinstance(step, m.TakeoffStep):
        return await vehicle.takeoff(step.alt_m, climb_speed_m_s=climb, settle_s=step.settle_s)
    if isinstance(step, m.GotoStep):
        return await vehicle.goto(*step.position_ned_m, speed_m_s=speed, climb_speed_m_s=climb,
                                  tolerance_m=step.tolerance_m, settle_s=step.settle_s, timeout_s=step.timeout_s)
    if isinstance(step, m.HoldStep):
        return await vehicle.hold(step.duration_s)
    if isinstance(step, m.PathStep):
        return await vehicle.path(step.shape, size_m=step.size_m, period_s=step.period_s, laps=step.laps)
    if isinstance(step, m.LandStep):
        return await vehicle.land(descent_speed_m_s=climb, disarm=step.disarm, timeout_s=step.timeout_s)
    if isinstance(step, m.IdentifyStep):
        return await autoid.run_step(vehicle, step)
    raise TypeError(f"unknown step {step!r}")  # pragma: no cover - parse_mission builds only these


def _prepare(vehicle: Vehicle, mission: m.Mission, step: Any, has_dob: bool) -> None:
    """What a step sets before it flies: the mission's DOB switch, the step's heading."""
    if has_dob:
        vehicle.set_dob(mission.dob_for(step))
    if step.yaw_deg is not None:
        sp = vehicle.loop.setpoint
        vehicle.loop.setpoint = Setpoint(sp.position_ned_m, yaw_rad=math.radians(step.yaw_deg))


async def _step_or_raise(vehicle: Vehicle, mission: m.Mission, i: int, step: Any) -> StepStats:
    """:func:`fly_step`, its errors named after the step (``mission.step_name``); at the
    geofence: hold there, land, and end the mission."""
    try:
        return await fly_step(vehicle, mission, step)
    except GeofenceStop as exc:
        if vehicle.steps:
            vehicle.steps[-1].index = i
        # hold at the fence, then land: the mission ends there
        await vehicle.fence_hold_and_land()
        held = vehicle.geofence.land_after_s if vehicle.geofence else 0
        raise GeofenceStop(f"{mission.step_name(i)}: {exc}; held {held:g} s "
                           "at the fence, then landed") from None
    except FlightAborted as exc:
        if vehicle.steps:
            vehicle.steps[-1].index = i
        raise type(exc)(f"{mission.step_name(i)}: {exc}") from None
    except CommandDenied as exc:
        exc.args = (f"{mission.step_name(i)}: {exc}",)
        raise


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
        _prepare(vehicle, mission, step, has_dob)
        n0 = len(vehicle.steps)
        st = await _step_or_raise(vehicle, mission, i, step)
        if isinstance(step, m.IdentifyStep):
            await ownmodel.check_fit(vehicle, n0)  # a first fit of this vehicle: against the cascade
            _part_of(vehicle, n0, i)
        st.index = i
        st.name = m.step_type(step) if not isinstance(step, m.PathStep) else f"path:{step.shape}"
        out.append(st)
        if on_step is not None:
            on_step(i, st)
        if isinstance(step, m.TakeoffStep) and ownmodel.pending(vehicle) and not _identifies(mission):
            n0 = len(vehicle.steps)
            run = await ownmodel.identify_now(vehicle)  # the vehicle's own model, by default
            _part_of(vehicle, n0, i)  # its probe, excitation and check: part of the take-off's step
            if run.stats is not None:
                out.append(run.stats)  # its progress goes to the identification's own events
    return out


def _part_of(vehicle: Vehicle, since: int, index: int) -> None:
    """The steps flown since ``vehicle.steps[since]`` (an identification's probe,
    excitation and check) belong to the mission's step ``index``."""
    for extra in vehicle.steps[since:]:
        extra.index = index


def _identifies(mission: Any) -> bool:
    """The mission has an identify step of its own that fits and applies a model."""
    return any(isinstance(s, m.IdentifyStep) and s.fit and s.apply for s in mission.steps)
