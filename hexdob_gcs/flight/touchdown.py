"""When a landing has touched down: the vehicle's word, the height estimate, or the thrust."""

from __future__ import annotations

import math

#: Touchdown by the estimate: within this of the take-off height (m), still (|vz| below
#: TOUCHDOWN_STILL_M_S) for TOUCHDOWN_STILL_S of vehicle time.
TOUCHDOWN_NEAR_M = 0.08
TOUCHDOWN_STILL_M_S = 0.1
TOUCHDOWN_STILL_S = 0.5
#: Touchdown by the thrust: the landing's command held at its lower limit, below hover,
#: for this long (s of vehicle time). A vehicle in the air would be falling at most of g
#: all that time; one on the ground whose height estimate drifts (a baro, a starved
#: estimator: PX4's SITL under CPU load read 0.4-0.9 m above the ground while resting on
#: it, for a minute) is seen by this one.
TOUCHDOWN_LOW_THRUST_S = 2.0
#: ... while the estimate is within this of the take-off height (m).
TOUCHDOWN_LOW_THRUST_NEAR_M = 2.0


class Touchdown:
    """When a landing has touched down, from one control period after another.

    On the ground when the vehicle says so (``ON_GROUND``), or by the estimate: within
    :data:`TOUCHDOWN_NEAR_M` of the take-off height and still for :data:`TOUCHDOWN_STILL_S`,
    or by the thrust: the command at its lower limit for :data:`TOUCHDOWN_LOW_THRUST_S`
    within :data:`TOUCHDOWN_LOW_THRUST_NEAR_M` of the take-off height (all vehicle time).
    ``ground_down_m``: the take-off height (NED down, m), ``None`` when unknown (then only
    the vehicle's word counts).
    """

    def __init__(self, ground_down_m: float | None) -> None:
        self.ground_down_m = ground_down_m
        self._still_since = math.nan
        self._low_since = math.nan
        self.how = ""  # what decided it: "vehicle", "estimate" or "thrust"

    def update(self, t_s: float, down_m: float, v_down_m_s: float, thrust_at_floor: bool,
               vehicle_on_ground: bool) -> bool:
        """One period: vehicle time (s), height and vertical speed estimates (NED, m, m/s),
        whether the command is at its lower thrust limit, the vehicle's landed state."""
        if vehicle_on_ground:
            self.how = "vehicle"
            return True
        g = self.ground_down_m
        if g is None or not (math.isfinite(t_s) and math.isfinite(down_m)):
            return False
        if down_m > g - TOUCHDOWN_NEAR_M and abs(v_down_m_s) < TOUCHDOWN_STILL_M_S:
            if not math.isfinite(self._still_since):
                self._still_since = t_s
            if t_s - self._still_since >= TOUCHDOWN_STILL_S:
                self.how = "estimate"
                return True
        else:
            self._still_since = math.nan
        if thrust_at_floor and down_m > g - TOUCHDOWN_LOW_THRUST_NEAR_M:
            if not math.isfinite(self._low_since):
                self._low_since = t_s
            if t_s - self._low_since >= TOUCHDOWN_LOW_THRUST_S:
                self.how = "thrust"
                return True
        else:
            self._low_since = math.nan
        return False
