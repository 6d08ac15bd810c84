"""The SITL's parameter table, as a MAVLink parameter server sees it.

Real PX4 / ArduPilot names where the real autopilot has the parameter (``COM_OF_LOSS_T``,
``MPC_THR_HOVER``, ``GUID_OPTIONS`` ...), ``SIM_*`` names for what only a simulator has
(wind, delay). Every entry has a range; a PARAM_SET outside it, non-finite or of an
unknown name is refused (the current value is sent back, as PX4 does) and counted.

Values are stored as Python floats. On the wire a MAVLink PARAM_VALUE carries a float:
REAL32 parameters as themselves, INT32 parameters either *bytewise* (PX4: the int's four
bytes reinterpreted as a float, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``) or *cast*
(ArduPilot: ``float(int)``), chosen by :attr:`ParamTable.bytewise`.

Pure: no I/O, no clocks.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True, slots=True)
class ParamDef:
    """One parameter: MAVLink name (≤ 16 chars), default, allowed range, type and doc."""

    name: str
    default: float
    lo: float
    hi: float
    is_int: bool = False
    doc: str = ""
    faces: str = "px4,ardupilot"  # which autopilot faces publish it


def _p(name: str, default: float, lo: float, hi: float, doc: str, *, is_int: bool = False,
       faces: str = "px4,ardupilot") -> ParamDef:
    return ParamDef(name, float(default), float(lo), float(hi), is_int, doc, faces)


# The table. Defaults follow PX4 v1.15 / ArduCopter 4.6 unless stated.
PARAM_DEFS: tuple[ParamDef, ...] = (
    # --- PX4 commander / offboard failsafe
    _p("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "offboard setpoint loss timeout (s)", faces="px4"),
    _p("COM_OBL_RC_ACT", 4, 0, 7,
       "offboard loss action after COM_FAIL_ACT_T in Hold: 0 position/1 altitude/2 manual/5 hold = "
       "stay in Hold, 3 return (simulated as land), 4 land, 6 terminate, 7 disarm. "
       "PX4's default is 0; the SITL uses 4 (land) so a lost link ends on the ground",
       is_int=True, faces="px4"),
    _p("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "time held in Hold before the failsafe action (s)", faces="px4"),
    _p("NAV_RCL_ACT", 2, 0, 6, "RC-loss action (not simulated: the SITL has no RC)", is_int=True, faces="px4"),
    _p("NAV_DLL_ACT", 0, 0, 6, "data-link loss action (not simulated: the offboard-loss failsafe acts first)",
       is_int=True, faces="px4"),
    _p("COM_DL_LOSS_T", 10.0, 0.0, 300.0, "data-link loss timeout (s)", faces="px4"),
    _p("COM_DISARM_LAND", 2.0, -1.0, 20.0, "auto-disarm this long after landing (s, <0 off)", faces="px4"),
    _p("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "auto-disarm if armed but not taken off (s, <0 off)", faces="px4"),
    # --- PX4 multicopter position control (used by the onboard Hold/Land/Takeoff)
    _p("MPC_THR_HOVER", 0.5, 0.1, 0.8, "hover thrust (normalized); set from the plant at boot", faces="px4"),
    _p("MPC_XY_P", 0.95, 0.0, 2.0, "hold: horizontal position gain (1/s)", faces="px4"),
    _p("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "hold: horizontal velocity P (m/s² per m/s)", faces="px4"),
    _p("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "hold: horizontal velocity I (m/s² per m)", faces="px4"),
    _p("MPC_XY_VEL_D_ACC", 0.2, 0.0, 2.0, "hold: horizontal velocity D (m/s² per m/s²)", faces="px4"),
    # the same four gains under ArduPilot's names on its face (its PSC_NE_* position controller;
    # values the PX4 face's, so both faces hold alike)
    _p("PSC_NE_POS_P", 0.95, 0.0, 2.0, "hold: horizontal position gain (1/s)", faces="ardupilot"),
    _p("PSC_NE_VEL_P", 1.8, 0.0, 6.0, "hold: horizontal velocity P (m/s² per m/s)", faces="ardupilot"),
    _p("PSC_NE_VEL_I", 0.4, 0.0, 60.0, "hold: horizontal velocity I (m/s² per m)", faces="ardupilot"),
    _p("PSC_NE_VEL_D", 0.2, 0.0, 2.0, "hold: horizontal velocity D (m/s² per m/s²)", faces="ardupilot"),
    _p("MPC_Z_P", 1.0, 0.1, 1.5, "hold: vertical position gain (1/s)"),
    _p("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "hold: vertical velocity P (m/s² per m/s)"),
    _p("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "hold: vertical velocity I (m/s² per m)"),
    _p("MPC_XY_VEL_MAX", 5.0, 0.0, 20.0, "hold: horizontal speed limit (m/s)"),
    _p("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "hold/takeoff: climb speed limit (m/s)"),
    _p("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "hold: descent speed limit (m/s)"),
    _p("MPC_LAND_SPEED", 0.7, 0.6, 2.0, "land: descent speed (m/s)"),
    _p("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "tilt limit of the onboard position hold (deg)"),
    _p("MIS_TAKEOFF_ALT", 2.5, 0.0, 100.0, "takeoff altitude above home (m)"),
    _p("MAV_SYS_ID", 1, 1, 250, "system id (read only in the SITL)", is_int=True),
    # --- ArduPilot Copter guided-attitude semantics
    _p("GUID_OPTIONS", 0, 0, 1023,
       "bit 3 (8): SET_ATTITUDE_TARGET thrust is normalized thrust; else a climb-rate demand",
       is_int=True, faces="ardupilot"),
    _p("GUID_TIMEOUT", 3.0, 0.1, 5.0, "guided attitude target timeout: then level and hold altitude (s)",
       faces="ardupilot"),
    _p("ATC_ANGLE_MAX", 30.0, 10.0, 80.0, "tilt limit applied to attitude targets (deg)", faces="ardupilot"),
    _p("MOT_THST_HOVER", 0.35, 0.125, 0.6875, "hover thrust (normalized); set from the plant at boot",
       faces="ardupilot"),
    _p("PILOT_SPEED_UP", 2.5, 0.5, 5.0, "climb rate for a climb-rate thrust of 1.0 (m/s)", faces="ardupilot"),
    _p("PILOT_SPEED_DN", 1.5, 0.5, 5.0, "descent rate for a climb-rate thrust of 0.0 (m/s)", faces="ardupilot"),
    _p("LAND_SPEED", 0.5, 0.3, 2.0, "land: final descent speed (m/s)", faces="ardupilot"),
    _p("SYSID_THISMAV", 1, 1, 255, "system id (read only in the SITL)", is_int=True, faces="ardupilot"),
    # --- ArduPilot Copter GCS failsafe (ArduCopter 4.8's names and defaults)
    _p("FS_GCS_ENABLE", 0, 0, 7,
       "GCS failsafe when the GCS heartbeat stops: 0 off, 1 RTL, 3/4 SmartRTL, 5 LAND, 7 BRAKE "
       "(all simulated as LAND)", is_int=True, faces="ardupilot"),
    _p("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0, "GCS failsafe timeout (s of vehicle time)", faces="ardupilot"),
    _p("FS_OPTIONS", 16, 0, 65535,
       "failsafe options: bit 4 (16) continue in pilot-controlled modes (LOITER, ALT_HOLD) on a GCS failsafe",
       is_int=True, faces="ardupilot"),
    _p("MAV_GCS_SYSID", 255, 1, 255, "the GCS whose heartbeat the GCS failsafe counts", is_int=True,
       faces="ardupilot"),
    _p("MAV_GCS_SYSID_HI", 0, 0, 255, "upper end of a range of GCS ids (0: only MAV_GCS_SYSID)", is_int=True,
       faces="ardupilot"),
    _p("FENCE_ENABLE", 0, 0, 1, "fence (not simulated)", is_int=True, faces="ardupilot"),
    _p("FENCE_ACTION", 1, 0, 7, "fence action (not simulated)", is_int=True, faces="ardupilot"),
    _p("FENCE_RADIUS", 150.0, 30.0, 10000.0, "fence radius (m, not simulated)", faces="ardupilot"),
    # --- simulator (the plant); applied at run time where the plant allows it
    _p("SIM_ATT_DELAY", 0.1, 0.0, 1.0,
       "extra delay in the attitude-target path (s); read at start (--attitude-delay-s)"),
    _p("SIM_WIND_ON", 1, 0, 1, "1: the --wind model blows; 0: calm (applied at run time)", is_int=True),
    _p("SIM_WIND_SPD", 0.0, 0.0, 40.0,
       "extra uniform horizontal wind added to the --wind model at run time (m/s)"),
    _p("SIM_WIND_DIR", 0.0, 0.0, 360.0,
       "direction the extra wind comes FROM (deg, 0 = from the north; ArduPilot's convention)"),
    _p("SIM_WIND_VEL", 0, 0, 1,
       "1: after each DEBUG_VECT WIND_TRUE also send DEBUG_VECT WIND_VEL, the true air velocity "
       "(m/s, NED) at the vehicle; 0 (default): not sent, so lockstep clients that end a burst on a "
       "DEBUG_VECT see one per state", is_int=True),
    _p("SIM_LAND_DET_T", 1.0, 0.0, 10.0,
       "land detector: time in ground contact at low thrust (< half the hover thrust) before the "
       "vehicle reports ON_GROUND and accepts a disarm (s); ArduPilot and PX4 need about a second"),
    _p("SIM_LOCKSTEP", 0, 0, 1,
       "1: setpoints drive the clock (lockstep, --lockstep); clients read it to know, set it to switch",
       is_int=True),
    _p("SIM_LS_ECHO", 0, 0, 1,
       "lockstep echo: 1 = a target steps the plant only when its time_boot_ms echoes the latest "
       "state's (a re-sent or stale target is applied but does not step, and the latest state is "
       "sent again); 0 = every target steps (clients that cannot stamp their targets, e.g. MAVSDK)",
       is_int=True),
    _p("SIM_LOCKSTEP_T", 0.01, 0.001, 0.1, "lockstep: sim time advanced per setpoint (s)"),
    _p("SIM_IDLE_T", 0.5, 0.05, 10.0, "lockstep: wall time without setpoints before free-running (s)"),
    _p("SIM_SPEED", 1.0, 0.01, 1000.0, "real-time factor of the free-running clock"),
    _p("SIM_SP_MAX_TILT", 80.0, 1.0, 90.0,
       "attitude setpoints tilted more than this (deg) are counted as out of range and clipped"),
)


def encode_int_bytewise(value: int) -> float:
    """PX4 wire form of an INT32 parameter: its bytes reinterpreted as a float32."""
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def decode_int_bytewise(wire: float) -> int:
    """Inverse of :func:`encode_int_bytewise`."""
    return int(struct.unpack("<i", struct.pack("<f", wire))[0])


class ParamTable:
    """Named parameters with ranges, MAVLink indices and change callbacks.

    Parameters
    ----------
    face : str
        ``"px4"`` or ``"ardupilot"``: which parameters are published, and how INT32 values
        are encoded on the wire (bytewise for PX4, cast for ArduPilot).
    overrides : mapping name -> value, optional
        Start-up values (from the CLI or the plant), range-checked.
    """

    def __init__(self, face: str = "px4", overrides: dict[str, float] | None = None,
                 defs: Iterable[ParamDef] = PARAM_DEFS) -> None:
        if face not in ("px4", "ardupilot"):
            raise ValueError(f"face must be 'px4' or 'ardupilot', got {face!r}")
        self.face = face
        self.bytewise = face == "px4"
        self._defs: dict[str, ParamDef] = {d.name: d for d in defs if face in d.faces.split(",")}
        self._names: list[str] = list(self._defs)
        self._values: dict[str, float] = {n: d.default for n, d in self._defs.items()}
        self._listeners: list[Callable[[str, float], None]] = []
        self.rejected_sets = 0
        for name, value in (overrides or {}).items():
            if name in self._defs:
                ok, why = self.set(name, float(value))
                if not ok:
                    raise ValueError(f"parameter {name}: {why}")

    # ----------------------------------------------------------------- access
    def __contains__(self, name: object) -> bool:
        return name in self._defs

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def get(self, name: str, default: float) -> float:
        """Value of ``name``, or ``default`` when this face does not publish it."""
        return self._values.get(name, default)

    def __len__(self) -> int:
        return len(self._names)

    @property
    def names(self) -> list[str]:
        return list(self._names)

    def definition(self, name: str) -> ParamDef:
        return self._defs[name]

    def index_of(self, name: str) -> int:
        return self._names.index(name)

    def name_at(self, index: int) -> str | None:
        return self._names[index] if 0 <= index < len(self._names) else None

    def on_change(self, callback: Callable[[str, float], None]) -> None:
        """Call ``callback(name, value)`` after every accepted change."""
        self._listeners.append(callback)

    def set(self, name: str, value: float) -> tuple[bool, str]:
        """Set a parameter; return ``(accepted, reason)``. Never raises for bad input."""
        d = self._defs.get(name)
        if d is None:
            self.rejected_sets += 1
            return False, f"unknown parameter {name!r}"
        if not math.isfinite(value):
            self.rejected_sets += 1
            return False, f"{name}: value must be finite, got {value!r}"
        if d.is_int:
            value = float(round(value))
        if not d.lo <= value <= d.hi:
            self.rejected_sets += 1
            return False, f"{name}: {value:g} out of range [{d.lo:g}, {d.hi:g}] ({d.doc})"
        self._values[name] = float(value)
        for cb in self._listeners:
            cb(name, float(value))
        return True, ""

    # --------------------------------------------------------------- wire form
    def wire_type(self, name: str) -> int:
        return MAV_PARAM_TYPE_INT32 if self._defs[name].is_int else MAV_PARAM_TYPE_REAL32

    def wire_value(self, name: str) -> float:
        """The float a PARAM_VALUE carries for ``name`` (bytewise or cast for INT32)."""
        v = self._values[name]
        if self._defs[name].is_int and self.bytewise:
            return encode_int_bytewise(int(v))
        return v

    def from_wire(self, name: str, wire: float, param_type: int) -> float:
        """Decode the float of a PARAM_SET for ``name``.

        For PX4 an INT32 parameter arrives bytewise (its bits, which can look like any
        float, even NaN), so the bits are decoded; every other value is taken as a float
        (NaN stays NaN and :meth:`set` refuses it).
        """
        d = self._defs.get(name)
        if d is not None and d.is_int and self.bytewise and param_type in (1, 2, 3, 4, 5, 6):
            return float(decode_int_bytewise(wire))
        return float(wire)
