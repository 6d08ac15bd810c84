"""PX4 and ArduPilot mode encodings and the FlightMode mapping."""

from __future__ import annotations

import pytest

from hexdob_gcs.link import flavours as fl
from hexdob_gcs.types import Autopilot, FlightMode


def test_px4_custom_mode_matches_the_documented_constants() -> None:
    assert fl.px4_custom_mode(4, 3) == 0x03040000  # HOLD
    assert fl.px4_custom_mode(6) == 0x00060000  # OFFBOARD
    assert fl.px4_split(0x03040000) == (4, 3)


ARDUPILOT_ONLY = (FlightMode.GUIDED, FlightMode.BRAKE)


@pytest.mark.parametrize("mode", [m for m in FlightMode if m is not FlightMode.UNKNOWN and m not in ARDUPILOT_ONLY])
def test_px4_round_trip(mode: FlightMode) -> None:
    main, sub = fl.px4_encode(mode)
    assert fl.px4_decode(fl.px4_custom_mode(main, sub)) is mode


def test_px4_decodes_main_mode_with_unexpected_sub_and_unknowns() -> None:
    assert fl.px4_decode(fl.px4_custom_mode(3, 9)) is FlightMode.POSCTL
    assert fl.px4_decode(fl.px4_custom_mode(4, 9)) is FlightMode.UNKNOWN
    assert fl.px4_decode(fl.px4_custom_mode(42)) is FlightMode.UNKNOWN
    for mode in ARDUPILOT_ONLY:
        with pytest.raises(ValueError, match=f"{mode.value} has no PX4 equivalent"):
            fl.px4_encode(mode)


def test_ardupilot_mapping() -> None:
    assert fl.copter_encode(FlightMode.OFFBOARD) == 20  # GUIDED_NOGPS
    assert fl.copter_encode(FlightMode.HOLD) == 5  # LOITER
    assert fl.copter_encode(FlightMode.LAND) == 9
    assert fl.copter_encode(FlightMode.GUIDED) == 4
    for number in (0, 2, 4, 5, 9, 16, 20):
        assert fl.copter_encode(fl.copter_decode(number)) == number
    assert fl.copter_decode(7) is FlightMode.UNKNOWN  # CIRCLE: no app name
    with pytest.raises(ValueError, match="TAKEOFF has no ArduPilot"):
        fl.copter_encode(FlightMode.TAKEOFF)


def test_set_mode_params_per_flavour() -> None:
    p = fl.set_mode_params(Autopilot.PX4, FlightMode.OFFBOARD, armed=True)
    assert (p.base_mode, p.p2, p.p3, p.expected_custom_mode) == (129.0, 6.0, 0.0, 0x00060000)
    p = fl.set_mode_params(Autopilot.ARDUPILOT, FlightMode.OFFBOARD)
    assert (p.base_mode, p.p2, p.expected_custom_mode) == (1.0, 20.0, 20)
    p = fl.set_mode_params(Autopilot.PX4, FlightMode.HOLD)
    assert (p.p2, p.p3) == (4.0, 3.0)


def test_detection_and_decoding_from_heartbeat_fields() -> None:
    assert fl.autopilot_from_heartbeat(12) is Autopilot.PX4
    assert fl.autopilot_from_heartbeat(3) is Autopilot.ARDUPILOT
    assert fl.autopilot_from_heartbeat(0) is Autopilot.GENERIC
    assert fl.decode_mode(Autopilot.ARDUPILOT, 1, 20) is FlightMode.OFFBOARD
    assert fl.decode_mode(Autopilot.PX4, 1, 0x03040000) is FlightMode.HOLD
    assert fl.decode_mode(Autopilot.PX4, 0, 0x03040000) is FlightMode.UNKNOWN  # no custom flag
    assert fl.mode_name(Autopilot.PX4, 0x03040000) == "AUTO.LOITER"
    assert fl.mode_name(Autopilot.ARDUPILOT, 20) == "GUIDED_NOGPS"


def test_thrust_semantics() -> None:
    assert fl.thrust_semantics(Autopilot.PX4, None) is fl.ThrustSemantics.NORMALIZED
    assert fl.thrust_semantics(Autopilot.ARDUPILOT, None) is fl.ThrustSemantics.UNKNOWN
    assert fl.thrust_semantics(Autopilot.ARDUPILOT, 0) is fl.ThrustSemantics.CLIMB_RATE
    assert fl.thrust_semantics(Autopilot.ARDUPILOT, 8) is fl.ThrustSemantics.NORMALIZED
    assert fl.thrust_semantics(Autopilot.ARDUPILOT, 9) is fl.ThrustSemantics.NORMALIZED
