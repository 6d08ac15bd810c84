"""The hub decodes the autopilots' own wind (ArduPilot WIND, PX4 WIND_COV) and the bundled
SITL's true air velocity (DEBUG_VECT WIND_VEL) into events; a bad field is dropped."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hexdob_gcs.link.hub import TelemetryHub
from hexdob_gcs.types import AutopilotWind, WindVelocityTruth

MAV = mavlink.MAVLink(None)


def _hub() -> tuple[TelemetryHub, list[Any]]:
    hub = TelemetryHub(target_system=1)
    got: list[Any] = []
    hub.add_listener(got.append)
    return hub, got


def test_ardupilot_wind_from_direction_and_speed() -> None:
    hub, got = _hub()
    # ArduPilot sends degrees(atan2(-wind.y, -wind.x)): air moving south-west → from 45°;
    # air moving north-west (from the south-east) → 135°; from the west: -90 → 270
    for direction, want_from, want_vel in ((45.0, 45.0, (-3.535533, -3.535533)), (135.0, 135.0, (3.535533, -3.535533)),
                                          (-90.0, 270.0, (0.0, 5.0))):
        hub.handle("WIND", MAV.wind_encode(direction, 5.0, 0.0), 1, 1, 1.0)
        w = [e for e in got if isinstance(e, AutopilotWind)][-1]
        assert w.source == "WIND" and w.from_deg == pytest.approx(want_from)
        assert w.speed_m_s == pytest.approx(5.0)
        assert w.velocity_ned_m_s[:2] == pytest.approx(want_vel, abs=1e-5)
    # its speed is the 3-D length: the horizontal part is reported
    hub.handle("WIND", MAV.wind_encode(0.0, 5.0, 3.0), 1, 1, 2.0)
    assert [e for e in got if isinstance(e, AutopilotWind)][-1].speed_m_s == pytest.approx(4.0)


def test_px4_wind_cov_and_the_sitl_truth() -> None:
    hub, got = _hub()
    hub.handle("WIND_COV", MAV.wind_cov_encode(2_000_000, -5.0, 0.0, 0.1, 0.04, 0.01, 10.0, 0.5, 0.8), 1, 1, 1.0)
    w = [e for e in got if isinstance(e, AutopilotWind)][-1]
    assert (w.source, w.t_s, w.speed_m_s, w.from_deg) == ("WIND_COV", 2.0, pytest.approx(5.0), pytest.approx(0.0))
    assert w.var_horiz_m2_s2 == pytest.approx(0.04)
    hub.handle("DEBUG_VECT", MAV.debug_vect_encode(b"WIND_VEL", 3_000_000, -5.0, 1.0, 0.0), 1, 1, 1.0)
    tv = [e for e in got if isinstance(e, WindVelocityTruth)][-1]
    assert tv.t_s == 3.0 and tv.velocity_ned_m_s == pytest.approx((-5.0, 1.0, 0.0))


def test_bad_wind_fields_are_dropped_not_raised() -> None:
    hub, got = _hub()
    hub.handle("WIND", MAV.wind_encode(math.nan, 5.0, 0.0), 1, 1, 1.0)
    hub.handle("WIND_COV", MAV.wind_cov_encode(0, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 1, 1, 1.0)
    hub.handle("DEBUG_VECT", MAV.debug_vect_encode(b"WIND_VEL", 0, 1e6, 0.0, 0.0), 1, 1, 1.0)
    assert not [e for e in got if isinstance(e, (AutopilotWind, WindVelocityTruth))]
    assert hub.rejected_messages == 3
