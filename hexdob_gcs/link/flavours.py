"""Autopilot flavours: how PX4 and ArduPilot Copter spell flight modes and what they need.

PX4 packs its mode into HEARTBEAT.custom_mode as ``(sub_mode << 24) | (main_mode << 16)``
and is switched with DO_SET_MODE(p1 = custom-mode flag, p2 = main, p3 = sub). ArduPilot
Copter's custom_mode is simply the mode number, switched with DO_SET_MODE(p1 = 1,
p2 = number). ArduPilot streams nothing but HEARTBEAT until asked
(SET_MESSAGE_INTERVAL), and its SET_ATTITUDE_TARGET thrust is a climb-rate demand unless
GUID_OPTIONS bit 3 is set (see ARDUPILOT.md).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from hexdob_gcs.types import Autopilot, FlightMode

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# -- PX4 ------------------------------------------------------------------------------

PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}

# FlightMode -> (main, sub)
_PX4_ENCODE: dict[FlightMode, tuple[int, int]] = {
    FlightMode.MANUAL: (1, 0),
    FlightMode.ALTCTL: (2, 0),
    FlightMode.POSCTL: (3, 0),
    FlightMode.TAKEOFF: (4, 2),
    FlightMode.HOLD: (4, 3),
    FlightMode.MISSION: (4, 4),
    FlightMode.RTL: (4, 5),
    FlightMode.LAND: (4, 6),
    FlightMode.ACRO: (5, 0),
    FlightMode.OFFBOARD: (6, 0),
    FlightMode.STABILIZED: (7, 0),
}


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode for a main/sub mode pair (low 16 bits reserved = 0)."""
    return ((sub_mode & 0xFF) << 24) | ((main_mode & 0xFF) << 16)


def px4_split(custom_mode: int) -> tuple[int, int]:
    """``(main_mode, sub_mode)`` of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def px4_decode(custom_mode: int) -> FlightMode:
    """FlightMode of a PX4 custom_mode (UNKNOWN for modes the app has no name for)."""
    main, sub = px4_split(custom_mode)
    for mode, (m, s) in _PX4_ENCODE.items():
        # AUTO is told apart by its sub mode; for the others PX4 may fill a sub mode
        # (e.g. POSCTL orbit) and the main mode decides.
        if m == main and (m != 4 or s == sub):
            return mode
    return FlightMode.UNKNOWN


def px4_encode(mode: FlightMode) -> tuple[int, int]:
    """``(main, sub)`` for DO_SET_MODE p2/p3; ValueError for a mode PX4 has no equivalent of."""
    try:
        return _PX4_ENCODE[mode]
    except KeyError:
        raise ValueError(
            f"flight mode {mode.value} has no PX4 equivalent; use one of "
            f"{', '.join(m.value for m in _PX4_ENCODE)}"
        ) from None


# -- ArduPilot Copter ------------------------------------------------------------------

COPTER_MODES = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
}
COPTER_MODE_NAMES = {v: k for k, v in COPTER_MODES.items()}

_COPTER_ENCODE: dict[FlightMode, int] = {
    FlightMode.STABILIZED: 0,
    FlightMode.MANUAL: 0,  # Copter has no MANUAL: STABILIZE is the closest
    FlightMode.ACRO: 1,
    FlightMode.ALTCTL: 2,
    FlightMode.MISSION: 3,
    FlightMode.GUIDED: 4,
    FlightMode.HOLD: 5,
    FlightMode.RTL: 6,
    FlightMode.LAND: 9,
    FlightMode.POSCTL: 16,
    FlightMode.BRAKE: 17,
    FlightMode.OFFBOARD: 20,  # attitude + thrust targets without GPS: GUIDED_NOGPS
}
_COPTER_DECODE: dict[int, FlightMode] = {
    0: FlightMode.STABILIZED,
    1: FlightMode.ACRO,
    2: FlightMode.ALTCTL,
    3: FlightMode.MISSION,
    4: FlightMode.GUIDED,
    5: FlightMode.HOLD,
    6: FlightMode.RTL,
    9: FlightMode.LAND,
    16: FlightMode.POSCTL,
    17: FlightMode.BRAKE,
    20: FlightMode.OFFBOARD,
}


def copter_decode(custom_mode: int) -> FlightMode:
    """FlightMode of an ArduCopter mode number."""
    return _COPTER_DECODE.get(custom_mode, FlightMode.UNKNOWN)


def copter_encode(mode: FlightMode) -> int:
    """ArduCopter mode number for DO_SET_MODE p2; ValueError if Copter has none."""
    try:
        return _COPTER_ENCODE[mode]
    except KeyError:
        raise ValueError(
            f"flight mode {mode.value} has no ArduPilot Copter equivalent; use one of "
            f"{', '.join(m.value for m in _COPTER_ENCODE)}"
        ) from None


# -- common ----------------------------------------------------------------------------


def autopilot_from_heartbeat(mav_autopilot: int) -> Autopilot:
    """Flavour of a HEARTBEAT.autopilot value (12 PX4, 3 ArduPilot, else GENERIC)."""
    if mav_autopilot == MAV_AUTOPILOT_PX4:
        return Autopilot.PX4
    if mav_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Autopilot.ARDUPILOT
    return Autopilot.GENERIC


def decode_mode(autopilot: Autopilot, base_mode: int, custom_mode: int) -> FlightMode:
    """FlightMode shown by a heartbeat, in the given flavour."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return FlightMode.UNKNOWN
    if autopilot is Autopilot.ARDUPILOT:
        return copter_decode(custom_mode)
    # GENERIC autopilots are read as PX4: the bundled SITL's default face.
    return px4_decode(custom_mode)


@dataclass(frozen=True, slots=True)
class SetModeParams:
    """COMMAND_LONG DO_SET_MODE (176) parameters p1..p3 and the custom_mode expected after."""

    base_mode: float
    p2: float
    p3: float
    expected_custom_mode: int


def set_mode_params(autopilot: Autopilot, mode: FlightMode, armed: bool = False) -> SetModeParams:
    """DO_SET_MODE parameters for ``mode`` in the given flavour (ValueError if none)."""
    base = float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0))
    if autopilot is Autopilot.ARDUPILOT:
        number = copter_encode(mode)
        return SetModeParams(float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number), 0.0, number)
    main, sub = px4_encode(mode)
    return SetModeParams(base, float(main), float(sub), px4_custom_mode(main, sub))


def mode_name(autopilot: Autopilot, custom_mode: int) -> str:
    """A human name of a custom_mode, in the autopilot's own words (e.g. ``AUTO.LOITER``)."""
    if autopilot is Autopilot.ARDUPILOT:
        return COPTER_MODE_NAMES.get(custom_mode, f"mode {custom_mode}")
    main, sub = px4_split(custom_mode)
    main_name = {v: k for k, v in PX4_MAIN.items()}.get(main, f"main {main}")
    if main == 4:
        sub_name = {v: k for k, v in PX4_AUTO_SUB.items()}.get(sub, f"sub {sub}")
        return f"AUTO.{sub_name}"
    return main_name


def flight_mode_name(autopilot: Autopilot, mode: FlightMode) -> str:
    """``mode`` in the autopilot's own words, for what the app reports: ArduPilot Copter's
    mode names (``GUIDED_NOGPS`` for the app's OFFBOARD, ``LOITER`` for HOLD, ``ALT_HOLD``,
    ``STABILIZE``, ``POSHOLD``, ``AUTO``, ``BRAKE``, ``RTL``, ``LAND``); PX4's (and a generic
    autopilot's, read as PX4) are the app's own (``OFFBOARD``, ``HOLD``, ``POSCTL``, ``RTL``,
    ``LAND``); a mode the autopilot has no number for keeps the app's name."""
    if autopilot is Autopilot.ARDUPILOT and mode in _COPTER_ENCODE:
        return COPTER_MODE_NAMES[_COPTER_ENCODE[mode]]
    return mode.value


# -- ArduPilot streams and thrust semantics -------------------------------------------

# Message ids the app needs from ArduPilot, asked for with SET_MESSAGE_INTERVAL.
ARDUPILOT_STREAMS: dict[str, int] = {
    "ATTITUDE": 30,
    "ATTITUDE_QUATERNION": 31,
    "LOCAL_POSITION_NED": 32,
    "HIGHRES_IMU": 105,
    "EXTENDED_SYS_STATE": 245,
    "SYS_STATUS": 1,
}
# Streams only the bundled SITL has (its true wind): asked for only when AUTOPILOT_VERSION
# says the vehicle is the bundled SITL. A real ArduPilot answers an unknown id with
# COMMAND_ACK DENIED and a STATUSTEXT "No ap_message for mavlink id (250)" every time.
SITL_ONLY_STREAMS: dict[str, int] = {"DEBUG_VECT": 250}
ARDUPILOT_SLOW_STREAMS = {"SYS_STATUS", "EXTENDED_SYS_STATE"}
ARDUPILOT_SLOW_STREAM_INTERVAL_US = 2e5  # 5 Hz
# How often the link checks that the streams still come at the rate asked for (another
# client may have changed them); only streams that fell below STREAM_RATE_OK of their
# rate are asked for again, and a refused stream is never asked for again.
ARDUPILOT_STREAM_CHECK_S = 5.0
STREAM_RATE_OK = 0.7


def ardupilot_stream_requests(stream_rate_hz: float, bundled_sitl: bool = False) -> list[tuple[str, int, float]]:
    """``(name, message id, interval µs)`` to ask ArduPilot for with SET_MESSAGE_INTERVAL."""
    fast_us = 1e6 / stream_rate_hz
    streams = {**ARDUPILOT_STREAMS, **(SITL_ONLY_STREAMS if bundled_sitl else {})}
    return [(name, msg_id, ARDUPILOT_SLOW_STREAM_INTERVAL_US if name in ARDUPILOT_SLOW_STREAMS else fast_us)
            for name, msg_id in streams.items()]


# -- the bundled SITL's identity and vehicle parameters --------------------------------

#: AUTOPILOT_VERSION.vendor_id / product_id of the bundled SITL ("HD", "SI").
BUNDLED_SITL_VENDOR_ID = 0x4844
BUNDLED_SITL_PRODUCT_ID = 0x5349
#: Bundled SITL parameters of its lockstep protocol (see ``sitl/clock.py``).
SITL_LOCKSTEP_PARAM = "SIM_LOCKSTEP"
SITL_LOCKSTEP_ECHO_PARAM = "SIM_LS_ECHO"


def is_bundled_sitl(vendor_id: int, product_id: int) -> bool:
    """True for the bundled SITL's AUTOPILOT_VERSION ids."""
    return vendor_id == BUNDLED_SITL_VENDOR_ID and product_id == BUNDLED_SITL_PRODUCT_ID


@dataclass(frozen=True, slots=True)
class VehicleParamNames:
    """Names of the vehicle's own parameters the app reads (hover thrust, tilt limit,
    offboard-loss timeout, horizontal position-controller gains)."""

    hover_thrust: str
    tilt_max_deg: str
    offboard_loss_s: str  # how long the vehicle keeps flying stale targets before its failsafe
    #: (position P, velocity P, velocity I, velocity D) name sets, newest firmware first; the
    #: gains are in the cascade's units (1/s, m/s² per m/s, per m, per m/s²).
    xy_gains: tuple[tuple[str, str, str, str], ...] = ()


VEHICLE_PARAMS: dict[Autopilot, VehicleParamNames] = {
    Autopilot.PX4: VehicleParamNames("MPC_THR_HOVER", "MPC_TILTMAX_AIR", "COM_OF_LOSS_T",
                                     (("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC"),)),
    # current ArduPilot (the peer SITL here) names them PSC_NE_*; older firmware PSC_POSXY_P, PSC_VELXY_*
    Autopilot.ARDUPILOT: VehicleParamNames("MOT_THST_HOVER", "ATC_ANGLE_MAX", "GUID_TIMEOUT",
                                           (("PSC_NE_POS_P", "PSC_NE_VEL_P", "PSC_NE_VEL_I", "PSC_NE_VEL_D"),
                                            ("PSC_POSXY_P", "PSC_VELXY_P", "PSC_VELXY_I", "PSC_VELXY_D"))),
}

GUID_OPTIONS_THRUST_BIT = 8  # bit 3: SET_ATTITUDE_TARGET thrust is normalized thrust


class ThrustSemantics(enum.Enum):
    """What the vehicle does with SET_ATTITUDE_TARGET.thrust."""

    NORMALIZED = "normalized"  # 0..1 collective thrust (PX4; ArduPilot with GUID_OPTIONS bit 3)
    CLIMB_RATE = "climb_rate"  # ArduPilot default: 0.5 holds altitude
    UNKNOWN = "unknown"


def thrust_semantics(autopilot: Autopilot, guid_options: int | None) -> ThrustSemantics:
    """Thrust semantics of a vehicle given its flavour and (ArduPilot) GUID_OPTIONS."""
    if autopilot is not Autopilot.ARDUPILOT:
        return ThrustSemantics.NORMALIZED
    if guid_options is None:
        return ThrustSemantics.UNKNOWN
    if int(guid_options) & GUID_OPTIONS_THRUST_BIT:
        return ThrustSemantics.NORMALIZED
    return ThrustSemantics.CLIMB_RATE
