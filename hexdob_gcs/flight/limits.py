"""What the vehicle itself allows: its tilt, climb and gain limits read from its parameters, and the
watchdog stop they imply."""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass

from hexdob_gcs.link.base import LinkError, VehicleLink
from hexdob_gcs.link.flavours import VEHICLE_PARAMS
from hexdob_gcs.types import Autopilot

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class VehicleLimits:
    """What the vehicle says of itself: hover thrust (normalized), tilt limit (deg), and how
    long it keeps flying a stale offboard target before its own failsafe acts (s)."""

    hover_thrust_norm: float | None = None
    tilt_max_deg: float | None = None
    offboard_loss_s: float | None = None
    #: its own horizontal position-controller gains (position P, velocity P, I, D), in the
    #: cascade's units, and the parameter names they were read from
    xy_gains: tuple[float, float, float, float] | None = None
    xy_gains_from: str = ""


#: Sane ranges of a vehicle's (position P, velocity P, I, D): the controller config's own.
XY_GAIN_RANGES = ((0.0, 20.0), (0.0, 50.0), (0.0, 50.0), (0.0, 10.0))


async def read_vehicle_limits(link: VehicleLink, timeout_s: float = 1.5, *,
                              gains: bool = True) -> VehicleLimits:
    """Read the vehicle's hover thrust and tilt limit parameters (None where it has none).

    PX4: MPC_THR_HOVER, MPC_TILTMAX_AIR; ArduPilot: MOT_THST_HOVER, ATC_ANGLE_MAX
    (degrees; older versions' ANGLE_MAX is centidegrees). With ``gains``, also its
    horizontal position-controller gains (PX4 MPC_XY_P, MPC_XY_VEL_{P,I,D}_ACC; ArduPilot
    PSC_NE_POS_P, PSC_NE_VEL_{P,I,D}, or the older PSC_POSXY_P, PSC_VELXY_{P,I,D}): all
    four of one set, or none. A value outside its sane range is ignored with a warning
    rather than flown.
    """
    names = VEHICLE_PARAMS.get(link.autopilot)
    if names is None:
        return VehicleLimits()

    async def read(name: str) -> float | None:
        try:
            v = await link.get_param(name, timeout_s=timeout_s)
        except LinkError:
            return None
        return v if v is not None and math.isfinite(v) else None

    hover = await read(names.hover_thrust)
    tilt = await read(names.tilt_max_deg)
    loss = await read(names.offboard_loss_s)
    if loss is not None and not 0.1 <= loss <= 60.0:
        log.warning("ignoring the vehicle's %s = %g (not a timeout in seconds)", names.offboard_loss_s, loss)
        loss = None
    if tilt is None and link.autopilot is Autopilot.ARDUPILOT:
        cdeg = await read("ANGLE_MAX")
        tilt = cdeg / 100.0 if cdeg is not None else None
    if hover is not None and not 0.05 <= hover <= 0.9:
        log.warning("ignoring the vehicle's %s = %g (not a hover thrust)", names.hover_thrust, hover)
        hover = None
    if tilt is not None and not 5.0 <= tilt <= 89.0:
        log.warning("ignoring the vehicle's %s = %g (not a tilt limit in degrees)", names.tilt_max_deg, tilt)
        tilt = None
    xy_gains: tuple[float, float, float, float] | None = None
    xy_from = ""
    sets = names.xy_gains if gains else ()
    # which firmware's names: asked at once, so a vehicle without them costs one timeout
    firsts = await asyncio.gather(*(read(ns[0]) for ns in sets))
    for names_set, first in zip(sets, firsts, strict=True):
        if first is None:
            continue  # not this firmware's names
        values = [first] + [await read(n) for n in names_set[1:]]
        bad = [f"{n} = {v}" for n, v, (lo, hi) in zip(names_set, values, XY_GAIN_RANGES, strict=True)
               if v is None or not lo <= v <= hi]
        if bad or values[0] == 0.0 or values[1] == 0.0:
            log.warning("ignoring the vehicle's position gains (%s): the config's mpc_xy_* fly instead",
                        ", ".join(bad) or "a zero P gain")
        else:
            xy_gains = (float(values[0]), float(values[1]), float(values[2]), float(values[3]))  # type: ignore[arg-type]
            xy_from = ", ".join(names_set)
        break
    return VehicleLimits(hover, tilt, loss, xy_gains, xy_from)


#: The app's watchdog stop (s) follows the vehicle's own offboard-loss timeout within these.
WATCHDOG_STOP_RANGE_S = (1.0, 5.0)


def watchdog_stop_for(own: VehicleLimits, hold_s: float) -> float:
    """When the app stops its stream after losing telemetry (s).

    As long as the vehicle's own failsafe waits (PX4 COM_OF_LOSS_T, ArduPilot
    GUID_TIMEOUT), within :data:`WATCHDOG_STOP_RANGE_S`: a shorter outage is ridden out
    with the level hold and the flight resumes; a longer one leaves the vehicle to its
    own failsafe at about the time it would take over anyway. Unknown: 1 s.
    """
    lo, hi = WATCHDOG_STOP_RANGE_S
    stop = own.offboard_loss_s if own.offboard_loss_s is not None else lo
    return max(hold_s + 0.2, min(hi, max(lo, stop)))
