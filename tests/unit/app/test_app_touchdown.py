"""When a landing has touched down (:class:`hexdob_gcs.api.Touchdown`), period by period."""

from __future__ import annotations

import math

from hexdob_gcs.api import TOUCHDOWN_LOW_THRUST_S, TOUCHDOWN_STILL_S, Touchdown

DT = 1.0 / 30.0  # PX4's state stream on its SITL's link


def _fly(td: Touchdown, rows: list[tuple[float, float, bool]], on_ground: bool = False) -> float | None:
    """Feed (down_m, v_down_m_s, thrust_at_floor) one period each; the time it said yes."""
    for i, (z, vz, floor) in enumerate(rows):
        t = 10.0 + i * DT
        if td.update(t, z, vz, floor, on_ground):
            return t - 10.0
    return None


def test_the_vehicles_own_word_decides_at_once() -> None:
    td = Touchdown(ground_down_m=0.25)
    assert _fly(td, [(-3.0, 0.5, False)], on_ground=True) == 0.0 and td.how == "vehicle"
    assert Touchdown(None).update(0.0, math.nan, math.nan, False, True)


def test_resting_near_the_take_off_height_is_a_touchdown_after_half_a_second() -> None:
    td = Touchdown(ground_down_m=0.25)
    t = _fly(td, [(0.22, 0.02, False)] * 60)
    assert t is not None and TOUCHDOWN_STILL_S - DT <= t <= TOUCHDOWN_STILL_S + DT and td.how == "estimate"
    # moving, or above the ground, is not
    assert _fly(Touchdown(0.25), [(0.22, 0.3, False)] * 60) is None
    assert _fly(Touchdown(0.25), [(0.0, 0.0, False)] * 60) is None


def test_a_drifting_estimate_at_minimum_thrust_is_a_touchdown_by_the_thrust() -> None:
    """PX4's SITL under CPU load, resting on the ground (take-off height +0.247 m): its
    estimate read 0.4-0.9 m above it, moving at up to 0.3 m/s, for a minute, and it said
    IN_AIR; the app's thrust was at its lower limit all along."""
    rows = [(0.247 - 0.4 - 0.5 * abs(math.sin(0.1 * i)), 0.25 * math.cos(0.1 * i), True) for i in range(300)]
    td = Touchdown(ground_down_m=0.247)
    t = _fly(td, rows)
    assert t is not None and TOUCHDOWN_LOW_THRUST_S - DT <= t <= TOUCHDOWN_LOW_THRUST_S + DT
    assert td.how == "thrust"
    # the same without the thrust at its floor: never
    assert _fly(Touchdown(0.247), [(z, vz, False) for z, vz, _ in rows]) is None


def test_the_thrust_floor_must_hold_and_be_near_the_ground() -> None:
    # interrupted every second: never two seconds at the floor
    rows = [(-0.5, 0.1, i % 30 != 0) for i in range(300)]
    assert _fly(Touchdown(0.0), rows) is None
    # at the floor far above the take-off height (an estimate jump in flight): not a touchdown
    assert _fly(Touchdown(0.0), [(-5.0, 0.0, True)] * 300) is None
    # unknown take-off height: only the vehicle's word
    assert _fly(Touchdown(None), [(0.0, 0.0, True)] * 300) is None
