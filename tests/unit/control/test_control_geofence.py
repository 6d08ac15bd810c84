"""The geofence's geometry: setpoints kept inside, the vehicle's breaches described."""

from __future__ import annotations

import math

import pytest

from hexdob_gcs.control.geofence import Geofence, breach, contain
from hexdob_gcs.flight.mission import parse_mission
from hexdob_gcs.schema import ConfigError

C = (10.0, -5.0, 0.0)  # take-off point NED (ground at down = 0)
F = Geofence(radius_m=5.0, max_alt_m=4.0, min_alt_m=1.0, land_after_s=3.0, margin_m=0.5)


def test_setpoint_inside_is_left_alone() -> None:
    p = (12.0, -4.0, -2.0)
    assert contain(F, C, p) == (p, False)
    assert breach(F, C, p) == ""


def test_setpoint_outside_goes_to_the_nearest_point_inside_the_margin() -> None:
    p, moved = contain(F, C, (10.0 + 20.0, -5.0, -2.0))  # 20 m north of the centre
    assert moved and p == pytest.approx((14.5, -5.0, -2.0))
    p, moved = contain(F, C, (10.0 + 3.0, -5.0 + 4.0, -9.0))  # 5 m out diagonally and 9 m up
    assert moved and math.hypot(p[0] - 10.0, p[1] + 5.0) == pytest.approx(4.5)
    assert p[2] == pytest.approx(-3.5)
    p, moved = contain(F, C, (10.0, -5.0, -0.2))  # under the floor, once it applies
    assert moved and p[2] == pytest.approx(-1.5)
    assert contain(F, C, (10.0, -5.0, -0.2), floor=False) == ((10.0, -5.0, -0.2), False)


def test_breach_says_where_and_by_how_much() -> None:
    assert breach(F, C, (16.0, -5.0, -2.0)) == "1.00 m outside the 5 m radius"
    assert breach(F, C, (10.0, -5.0, -4.5)) == "0.50 m above the 4 m ceiling"
    assert breach(F, C, (10.0, -5.0, -0.5)) == "0.50 m below the 1 m floor"
    assert breach(F, C, (10.0, -5.0, -0.5), floor=False) == ""


def test_bad_fences_are_refused() -> None:
    with pytest.raises(ValueError, match="radius_m"):
        Geofence(radius_m=0.8, max_alt_m=5.0)
    with pytest.raises(ValueError, match="max_alt_m"):
        Geofence(radius_m=5.0, max_alt_m=1.0, min_alt_m=0.8)
    with pytest.raises(ValueError, match="finite"):
        Geofence(radius_m=float("nan"), max_alt_m=5.0)


def test_mission_geofence_table() -> None:
    steps = [{"type": "takeoff", "alt_m": 2.0}, {"type": "land"}]
    m = parse_mission({"geofence": {"radius_m": 8.0, "max_alt_m": 5.0}, "step": steps})
    assert m.geofence is not None and m.geofence.fence() == Geofence(8.0, 5.0)
    with pytest.raises(ConfigError, match=r"geofence\.radius_m"):
        parse_mission({"geofence": {"max_alt_m": 5.0}, "step": steps})
    with pytest.raises(ConfigError, match=r"geofence\.ceiling"):
        parse_mission({"geofence": {"radius_m": 8.0, "max_alt_m": 5.0, "ceiling": 3}, "step": steps})
    with pytest.raises(ConfigError, match="geofence"):
        parse_mission({"geofence": {"radius_m": 0.6, "max_alt_m": 5.0}, "step": steps})


def test_moving_outwards_the_fence_shrinks_by_the_braking_distance() -> None:
    here = (13.0, -5.0, -2.0)  # 3 m north of the centre, inside
    # 3 m/s outwards: v^2 / (2 * 1.5) = 3 m of braking, so a 4.5 m setpoint comes back to 1.5 m
    p, moved = contain(F, C, (14.5, -5.0, -2.0), position_ned_m=here, velocity_ned_m_s=(3.0, 0.0, 0.0))
    assert moved and p[0] - C[0] == pytest.approx(1.5)
    # moving inwards: no braking margin
    assert contain(F, C, (14.5, -5.0, -2.0), position_ned_m=here, velocity_ned_m_s=(-3.0, 0.0, 0.0))[1] is False
    # climbing at 2 m/s: the ceiling comes down by 4/3 m
    p, moved = contain(F, C, (10.0, -5.0, -3.0), position_ned_m=(10.0, -5.0, -2.0), velocity_ned_m_s=(0.0, 0.0, -2.0))
    assert moved and -p[2] == pytest.approx(4.0 - 0.5 - 4.0 / 3.0)
