"""The vehicle's events name modes in the autopilot's own words: ArduPilot's GUIDED_NOGPS,
BRAKE, LOITER ... (not the app's OFFBOARD, HOLD), PX4's OFFBOARD, HOLD as before."""

from __future__ import annotations

import pytest

from hexdob_gcs.flight.loop import ControlLoop
from hexdob_gcs.flight.vehicle import Vehicle, heartbeat_mode_name
from hexdob_gcs.link.flavours import (
    COPTER_MODE_NAMES,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    copter_decode,
    copter_encode,
    flight_mode_name,
    px4_custom_mode,
    px4_encode,
)
from hexdob_gcs.types import Autopilot, FlightMode, Heartbeat


@pytest.mark.parametrize(("mode", "name"), [
    (FlightMode.OFFBOARD, "GUIDED_NOGPS"), (FlightMode.HOLD, "LOITER"), (FlightMode.BRAKE, "BRAKE"),
    (FlightMode.RTL, "RTL"), (FlightMode.LAND, "LAND"), (FlightMode.STABILIZED, "STABILIZE"),
    (FlightMode.ALTCTL, "ALT_HOLD"), (FlightMode.POSCTL, "POSHOLD"), (FlightMode.MISSION, "AUTO"),
    (FlightMode.GUIDED, "GUIDED"), (FlightMode.MANUAL, "STABILIZE"), (FlightMode.UNKNOWN, "UNKNOWN"),
])
def test_app_mode_names_ardupilot_modes_have_ardupilots_names(mode: FlightMode, name: str) -> None:
    assert flight_mode_name(Autopilot.ARDUPILOT, mode) == name


def test_app_mode_names_every_copter_mode_the_app_decodes_is_named_as_copter_names_its_number() -> None:
    for number, name in COPTER_MODE_NAMES.items():
        mode = copter_decode(number)
        if mode is not FlightMode.UNKNOWN:
            assert flight_mode_name(Autopilot.ARDUPILOT, mode) == name
            assert copter_encode(mode) == number


@pytest.mark.parametrize("autopilot", [Autopilot.PX4, Autopilot.GENERIC])
def test_app_mode_names_px4_modes_keep_the_apps_names(autopilot: Autopilot) -> None:
    for mode in FlightMode:
        assert flight_mode_name(autopilot, mode) == mode.value


def _hb(autopilot: Autopilot, mode: FlightMode, custom_mode: int, t: float, armed: bool = True) -> Heartbeat:
    return Heartbeat(t, autopilot, 2, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, 4, armed, mode)


def _vehicle(fakes, autopilot: Autopilot) -> tuple[Vehicle, object]:  # type: ignore[no-untyped-def]
    link = fakes.FakeLink()
    link.autopilot = autopilot
    vehicle = Vehicle(link, ControlLoop(link, fakes.FakeController()))
    vehicle._flying = True  # as after start_offboard(): the app flies it
    return vehicle, link


async def test_app_mode_names_ardupilot_take_over_and_events_name_ardupilots_modes(fakes) -> None:  # type: ignore[no-untyped-def]
    vehicle, link = _vehicle(fakes, Autopilot.ARDUPILOT)
    ap = Autopilot.ARDUPILOT
    for hb in (_hb(ap, FlightMode.OFFBOARD, 20, 1.0), _hb(ap, FlightMode.BRAKE, 17, 2.0),
               _hb(ap, FlightMode.UNKNOWN, 7, 3.0)):
        for listener in link._listeners:
            listener(hb)
    modes = [e.text for e in vehicle.events if e.kind == "mode"]
    assert modes == ["GUIDED_NOGPS -> BRAKE", "BRAKE -> CIRCLE"]
    assert vehicle.taken_over.startswith("the vehicle left GUIDED_NOGPS for BRAKE, not asked by the app")
    assert "OFFBOARD" not in " ".join(e.text for e in vehicle.events)
    assert [e.text for e in vehicle.failsafes() if e.kind == "mode"] == ["GUIDED_NOGPS -> BRAKE"]
    assert vehicle.mode_name(FlightMode.OFFBOARD) == "GUIDED_NOGPS"


async def test_app_mode_names_px4_events_keep_px4s_names(fakes) -> None:  # type: ignore[no-untyped-def]
    vehicle, link = _vehicle(fakes, Autopilot.PX4)
    px4 = Autopilot.PX4
    for hb in (_hb(px4, FlightMode.OFFBOARD, px4_custom_mode(*px4_encode(FlightMode.OFFBOARD)), 1.0),
               _hb(px4, FlightMode.HOLD, px4_custom_mode(*px4_encode(FlightMode.HOLD)), 2.0)):
        for listener in link._listeners:
            listener(hb)
    assert [e.text for e in vehicle.events if e.kind == "mode"] == ["OFFBOARD -> HOLD"]
    assert vehicle.taken_over.startswith("the vehicle left OFFBOARD for HOLD")
    assert [e.text for e in vehicle.failsafes() if e.kind == "mode"] == ["OFFBOARD -> HOLD"]
    assert heartbeat_mode_name(_hb(px4, FlightMode.UNKNOWN, px4_custom_mode(4, 1), 3.0)) == "AUTO.READY"
