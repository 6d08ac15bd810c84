"""The SITL's onboard flight logic: arming, modes, offboard rules, failsafes, position hold.

Pure (standard library only, no I/O, no clocks): every method takes the simulated time ``t_s``. The
server feeds it commands decoded from MAVLink and calls :meth:`FlightStack.update` at the
autopilot rate with the plant's estimates; it returns the attitude/thrust target for the
plant's attitude loop (:class:`PlantCommand`).

Two faces share one state machine:

PX4 (``face="px4"``)
    Modes OFFBOARD (main 6), HOLD (AUTO.LOITER 4/3), LAND (AUTO.LAND 4/6), TAKEOFF
    (AUTO.TAKEOFF 4/2). OFFBOARD is refused (DENIED + STATUSTEXT) unless setpoints stream:
    the newest is younger than 0.5 s (a stream slower than 2 Hz has larger gaps). In
    OFFBOARD, ``COM_OF_LOSS_T`` (1.0 s) without a setpoint switches to HOLD and, after
    ``COM_FAIL_ACT_T`` (5 s), runs ``COM_OBL_RC_ACT`` (default 4: LAND), each step said in
    a STATUSTEXT. ``COM_DISARM_LAND`` / ``COM_DISARM_PRFLT`` auto-disarm as PX4 does.
ArduPilot (``face="ardupilot"``)
    Modes by number: STABILIZE 0, ALT_HOLD 2, GUIDED 4, LOITER 5, LAND 9, POSHOLD 16,
    GUIDED_NOGPS 20. GUIDED and GUIDED_NOGPS follow SET_ATTITUDE_TARGET; thrust is
    normalized (with angle boost) when ``GUID_OPTIONS`` bit 3 is set, else a climb-rate
    demand (0.5 holds, 1 climbs at PILOT_SPEED_UP, 0 descends at PILOT_SPEED_DN); tilt is
    limited by ``ATC_ANGLE_MAX``; after ``GUID_TIMEOUT`` without a target the vehicle
    levels and holds altitude. A non-unit quaternion or a thrust-ignore bit is refused and
    the vehicle holds instead.

Hold, land, takeoff and the climb-rate channel use :class:`PositionHold`, a small PX4-like
cascade (position P → velocity PID → acceleration → tilt + thrust) on the plant's position
estimate. Its gains are the ``MPC_*`` parameters.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from hexdob_gcs.frames import (
    GRAVITY_M_S2,
    dcm_to_quat_floats,
    tilt_from_unit_quat,
    yaw_from_unit_quat,
)
from hexdob_gcs.types import fast_init
from sitl.param_table import ParamTable

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6

OFFBOARD_STREAM_MAX_AGE_S = 0.5  # "setpoints stream > 2 Hz"


class Mode(enum.Enum):
    """Internal flight modes; the faces map them to custom_mode numbers."""

    OFFBOARD = "OFFBOARD"  # PX4 OFFBOARD, ArduPilot GUIDED / GUIDED_NOGPS
    HOLD = "HOLD"  # PX4 AUTO.LOITER, ArduPilot LOITER / POSHOLD
    LAND = "LAND"
    TAKEOFF = "TAKEOFF"
    ALT_HOLD = "ALT_HOLD"  # ArduPilot STABILIZE / ALT_HOLD without sticks: level, hold altitude


# PX4 (main, sub) <-> Mode
PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 4, 6
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_LAND = 2, 3, 6
PX4_MAIN_NAMES = {1: "Manual", 2: "Altitude", 3: "Position", 5: "Acro", 7: "Stabilized", 8: "Rattitude"}
PX4_SUB_NAMES = {1: "Ready", 4: "Mission", 5: "Return", 7: "RTGS", 8: "Follow", 9: "Precland"}

# ArduPilot Copter mode numbers
AP_MODES: dict[int, tuple[str, Mode]] = {
    0: ("STABILIZE", Mode.ALT_HOLD),
    2: ("ALT_HOLD", Mode.ALT_HOLD),
    4: ("GUIDED", Mode.OFFBOARD),
    5: ("LOITER", Mode.HOLD),
    9: ("LAND", Mode.LAND),
    16: ("POSHOLD", Mode.HOLD),
    17: ("BRAKE", Mode.HOLD),
    20: ("GUIDED_NOGPS", Mode.OFFBOARD),
}
#: ArduPilot's pilot-controlled modes (FS_OPTIONS bit 4 lets a GCS failsafe leave them be)
AP_PILOT_MODES = (0, 2, 5, 16)
AP_GUIDED, AP_GUIDED_NOGPS = 4, 20


@fast_init
@dataclass(frozen=True, slots=True)
class Estimate:
    """What the onboard logic sees of the vehicle (NED m, m/s; FRD rad/s)."""

    t_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    on_ground: bool


@fast_init
@dataclass(frozen=True, slots=True)
class PlantCommand:
    """Attitude target for the plant's attitude loop: unit quaternion, thrust in [0, 1]."""

    q_wxyz: tuple[float, float, float, float]
    thrust_norm: float


@dataclass
class Counters:
    """Bad or refused input, counted (logged by the server on exit)."""

    setpoints: int = 0
    setpoints_rejected: int = 0  # NaN / non-unit quaternion / NaN thrust
    setpoints_clipped: int = 0  # thrust outside [0, 1] or tilt over SIM_SP_MAX_TILT
    setpoints_unsupported: int = 0  # type_mask we do not follow (rates only ...)
    commands_denied: int = 0
    nan_params: int = 0
    arms: int = 0  # disarmed -> armed transitions
    setpoints_armed: int = 0  # setpoints that came while armed (ones that could move it)


def _yaw_quat(yaw_rad: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))


def _quat_from_z_yaw(zx: float, zy: float, zz: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Unit quaternion whose body z axis (down, NED) is the unit vector z and whose x axis is
    as close to heading ``yaw_rad`` as z allows (pure Python: this runs at 250 Hz)."""
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)
    # y_b = z × x_c, x_c = (cx, cy, 0)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / n, yy / n, yz / n
    # x_b = y_b × z_b
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    # rotation matrix columns (x_b, y_b, z_b) -> quaternion, w >= 0
    return dcm_to_quat_floats(xx, yx, zx, xy, yy, zy, xz, yz, zz)


def accel_to_attitude(accel_ned_m_s2: Sequence[float], yaw_rad: float, hover_thrust_norm: float,
                      tilt_max_rad: float, thrust_min: float = 0.05) -> PlantCommand:
    """Attitude and normalized thrust that produce an inertial acceleration (NED, m/s²).

    Thrust acts along −z_body, so ``−T z_b = m (a − g e3)``: z_b is the unit vector of
    ``−(a − g e3)`` and ``thrust = hover · |a − g e3| / g``. The horizontal part is shrunk
    to respect ``tilt_max_rad``; at most 0.9 g downwards is asked so z_b never points up.
    """
    ax, ay, az = float(accel_ned_m_s2[0]), float(accel_ned_m_s2[1]), float(accel_ned_m_s2[2])
    fz = min(az, 0.9 * GRAVITY_M_S2) - GRAVITY_M_S2  # < 0: thrust points up
    fh = math.hypot(ax, ay)
    lim = -fz * math.tan(tilt_max_rad)
    if fh > lim and fh > 0:
        ax, ay = ax * lim / fh, ay * lim / fh
    norm = math.sqrt(ax * ax + ay * ay + fz * fz)
    q = _quat_from_z_yaw(-ax / norm, -ay / norm, -fz / norm, yaw_rad)
    thrust = hover_thrust_norm * norm / GRAVITY_M_S2
    return PlantCommand(q, min(1.0, max(thrust_min, thrust)))


def limit_tilt(q_wxyz: Sequence[float], tilt_max_rad: float) -> tuple[tuple[float, float, float, float], bool]:
    """Scale the tilt of a unit quaternion down to ``tilt_max_rad`` keeping its axis and yaw."""
    tilt = tilt_from_unit_quat(q_wxyz)
    if tilt <= tilt_max_rad:
        return (float(q_wxyz[0]), float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3])), False
    w, x, y, z = (float(v) for v in q_wxyz)
    # body z axis in NED: third column of R(q)
    zx, zy = 2 * (x * z + w * y), 2 * (y * z - w * x)
    h = math.hypot(zx, zy) or 1.0
    st, ct = math.sin(tilt_max_rad), math.cos(tilt_max_rad)
    return _quat_from_z_yaw(zx / h * st, zy / h * st, ct, yaw_from_unit_quat(q_wxyz)), True


class PositionHold:
    """PX4-like position → velocity → acceleration cascade producing attitude targets.

    Position error → velocity demand (P, limited), velocity error → acceleration (PID with
    anti-windup), acceleration → tilt and thrust (:func:`accel_to_attitude`). Any axis may
    be given a velocity demand instead of a position (``None`` position component).
    Pure Python floats: it runs at the autopilot rate and numpy's per-call cost on
    3-vectors would dominate.
    """

    ACC_LIMIT_M_S2 = (8.0, 8.0, 6.0)
    I_LIMIT_M_S2 = 3.0
    D_FILTER_TAU_S = 0.05

    #: the face's names of (position P, velocity P, I, D)
    XY_GAIN_NAMES = {"px4": ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC"),
                     "ardupilot": ("PSC_NE_POS_P", "PSC_NE_VEL_P", "PSC_NE_VEL_I", "PSC_NE_VEL_D")}

    def __init__(self, params: ParamTable) -> None:
        self.p = params
        self._xy_names = self.XY_GAIN_NAMES[params.face]
        self.reset()

    def reset(self) -> None:
        self._i = [0.0, 0.0, 0.0]
        self._v_prev: tuple[float, float, float] | None = None
        self._dv = [0.0, 0.0, 0.0]

    def update(self, dt_s: float, est: Estimate, pos_sp: Sequence[float | None],
               vel_ff: Sequence[float], yaw_rad: float, hover_thrust_norm: float,
               tilt_max_rad: float) -> PlantCommand:
        g = self.p.get
        pos, vel = est.position_ned_m, est.velocity_ned_m_s
        n_p, n_vp, n_vi, n_vd = self._xy_names
        kp_xy, kp_z = g(n_p, 0.95), g("MPC_Z_P", 1.0)
        v_sp = [float(vel_ff[0]), float(vel_ff[1]), float(vel_ff[2])]
        for k, kp in ((0, kp_xy), (1, kp_xy), (2, kp_z)):
            target = pos_sp[k]
            if target is not None:
                v_sp[k] += kp * (target - pos[k])
        vxy_max = g("MPC_XY_VEL_MAX", 5.0)
        h = math.hypot(v_sp[0], v_sp[1])
        if h > vxy_max:
            v_sp[0] *= vxy_max / h
            v_sp[1] *= vxy_max / h
        v_sp[2] = min(max(v_sp[2], -g("MPC_Z_VEL_MAX_UP", 3.0)), g("MPC_Z_VEL_MAX_DN", 1.5))
        kv_xy, kv_z = g(n_vp, 1.8), g("MPC_Z_VEL_P_ACC", 4.0)
        ki_xy, ki_z = g(n_vi, 0.4), g("MPC_Z_VEL_I_ACC", 2.0)
        kd_xy = g(n_vd, 0.2)
        # derivative of the measured velocity, low-passed (the estimate is noisy)
        if self._v_prev is not None and dt_s > 0:
            alpha = dt_s / (self.D_FILTER_TAU_S + dt_s)
            for k in range(3):
                self._dv[k] += alpha * ((vel[k] - self._v_prev[k]) / dt_s - self._dv[k])
        self._v_prev = (vel[0], vel[1], vel[2])
        acc = [0.0, 0.0, 0.0]
        for k in range(3):
            kv, ki, kd = (kv_xy, ki_xy, kd_xy) if k < 2 else (kv_z, ki_z, 0.0)
            err = v_sp[k] - vel[k]
            a = kv * err + self._i[k] - kd * self._dv[k]
            lim = self.ACC_LIMIT_M_S2[k]
            saturated = abs(a) >= lim
            acc[k] = min(lim, max(-lim, a))
            # anti-windup: integrate unless saturated in the direction of the error
            if not saturated or (err > 0) != (self._i[k] > 0):
                il = self.I_LIMIT_M_S2
                self._i[k] = min(il, max(-il, self._i[k] + ki * err * dt_s))
        return accel_to_attitude(acc, yaw_rad, hover_thrust_norm, tilt_max_rad)


@dataclass
class _Target:
    kind: str  # "attitude" | "accel" | "position"
    t_s: float
    q_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    thrust: float = 0.0
    accel_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pos_sp: tuple[float | None, float | None, float | None] = (None, None, None)
    vel_ff: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None


@dataclass
class Event:
    """Something the server must tell the world: a STATUSTEXT (severity, text)."""

    severity: int
    text: str


@dataclass
class _Failsafe:
    hold_since_s: float
    action_done: bool = False


@dataclass
class FlightStack:
    """Arming, modes, offboard rules and failsafes of the SITL (see the module doc).

    Parameters
    ----------
    params : ParamTable
        Live parameters (read at every update, so PARAM_SET takes effect at once).
    face : str
        ``"px4"`` or ``"ardupilot"``.
    hover_thrust_norm : float
        The plant's hover thrust (normalized); also written to MPC_THR_HOVER / MOT_THST_HOVER.
    """

    params: ParamTable
    face: str = "px4"
    hover_thrust_norm: float = 0.5
    armed: bool = False
    mode: Mode = Mode.HOLD
    ap_mode_number: int = 0  # ArduPilot custom mode number of `mode`
    counters: Counters = field(default_factory=Counters)
    events: list[Event] = field(default_factory=list)
    heartbeat_now: bool = False  # set on arm/mode change; the server clears it
    _target: _Target | None = None
    _last_setpoint_t: float = -math.inf
    _failsafe: _Failsafe | None = None
    _armed_t: float = 0.0
    _airborne_since_arm: bool = False
    _on_ground_since: float | None = 0.0
    _low_thrust_since: float | None = 0.0  # land detector: on the ground at low thrust since
    landed: bool = True  # the land detector's verdict (EXTENDED_SYS_STATE ON_GROUND)
    _thrust_cmd: float = 0.0
    _hold_pos: tuple[float, float, float] | None = None
    _hold_yaw: float = 0.0
    _takeoff_alt_m: float = 2.5
    _last_update_t: float | None = None
    _last_est: Estimate | None = None
    _hold: PositionHold | None = None
    _target_timeout_latched: _Target | None = None
    home_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _gcs_heartbeat_t: float | None = None  # ArduPilot face: vehicle time of the GCS's last heartbeat
    gcs_failsafe: bool = False

    def __post_init__(self) -> None:
        if self.face not in ("px4", "ardupilot"):
            raise ValueError(f"face must be 'px4' or 'ardupilot', got {self.face!r}")
        self._hold = PositionHold(self.params)
        hover_name = "MPC_THR_HOVER" if self.face == "px4" else "MOT_THST_HOVER"
        d = self.params.definition(hover_name)
        self.params.set(hover_name, min(d.hi, max(d.lo, self.hover_thrust_norm)))
        if self.face == "ardupilot":
            self.mode, self.ap_mode_number = Mode.ALT_HOLD, 0  # boots in STABILIZE

    # ------------------------------------------------------------- encodings
    @property
    def hover(self) -> float:
        return self.params.get("MPC_THR_HOVER" if self.face == "px4" else "MOT_THST_HOVER",
                               self.hover_thrust_norm)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: PX4 ``(sub << 24) | (main << 16)``, ArduPilot the number."""
        if self.face == "ardupilot":
            return self.ap_mode_number
        main, sub = {
            Mode.OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
            Mode.HOLD: (PX4_MAIN_AUTO, PX4_SUB_LOITER),
            Mode.LAND: (PX4_MAIN_AUTO, PX4_SUB_LAND),
            Mode.TAKEOFF: (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF),
            Mode.ALT_HOLD: (2, 0),
        }[self.mode]
        return (sub << 24) | (main << 16)

    @property
    def base_mode(self) -> int:
        """HEARTBEAT.base_mode: CUSTOM_MODE_ENABLED, +128 armed, +16 stabilize, +8/+4 guided/auto."""
        bm = 1 | 16
        if self.armed:
            bm |= 128
        if self.mode in (Mode.OFFBOARD, Mode.HOLD, Mode.LAND, Mode.TAKEOFF):
            bm |= 8
        if self.face == "px4" and self.mode in (Mode.HOLD, Mode.LAND, Mode.TAKEOFF):
            bm |= 4
        return bm

    @property
    def system_status(self) -> int:
        """MAV_STATE: 3 standby (disarmed), 4 active (armed)."""
        return 4 if self.armed else 3

    def landed_state(self, on_ground: bool) -> int:
        """MAV_LANDED_STATE: 1 on ground (the land detector's verdict, not mere contact), 2 in
        air, 3 taking off, 4 landing."""
        if self.landed:
            return 1
        if self.mode is Mode.TAKEOFF:
            return 3
        if self.mode is Mode.LAND:
            return 4
        return 2

    def mode_name(self) -> str:
        if self.face == "ardupilot":
            return AP_MODES[self.ap_mode_number][0]
        return {Mode.OFFBOARD: "Offboard", Mode.HOLD: "Hold", Mode.LAND: "Land",
                Mode.TAKEOFF: "Takeoff", Mode.ALT_HOLD: "Altitude"}[self.mode]

    # --------------------------------------------------------------- helpers
    def _say(self, severity: int, text: str) -> None:
        self.events.append(Event(severity, text[:50]))

    def pop_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    def _enter(self, mode: Mode, t_s: float, ap_number: int | None = None) -> None:
        changed = mode is not self.mode or (ap_number is not None and ap_number != self.ap_mode_number)
        prev = self.mode
        self.mode = mode
        if ap_number is not None:
            self.ap_mode_number = ap_number
        elif self.face == "ardupilot":
            self.ap_mode_number = {Mode.HOLD: 5, Mode.LAND: 9, Mode.ALT_HOLD: 2,
                                   Mode.OFFBOARD: AP_GUIDED, Mode.TAKEOFF: AP_GUIDED}[mode]
        if changed:
            self.heartbeat_now = True
            est = self._last_est
            if est is not None:
                # hold where the mode was entered, with the heading of that moment
                self._hold_pos = est.position_ned_m
                self._hold_yaw = yaw_from_unit_quat(est.q_wxyz)
            if self._hold is not None and prev is Mode.OFFBOARD:
                self._hold.reset()

    def setpoints_streaming(self, t_s: float) -> bool:
        """True when the newest offboard setpoint is younger than 0.5 s (stream > 2 Hz)."""
        return t_s - self._last_setpoint_t <= OFFBOARD_STREAM_MAX_AGE_S

    @property
    def last_setpoint_t_s(self) -> float:
        return self._last_setpoint_t

    @property
    def failsafe_active(self) -> bool:
        return self._failsafe is not None

    # -------------------------------------------------------------- commands
    def arm(self, t_s: float, arm: bool, force: bool, on_ground: bool) -> tuple[int, str]:
        """MAV_CMD_COMPONENT_ARM_DISARM; idempotent (arming an armed vehicle is ACCEPTED)."""
        if arm == self.armed:
            return ACCEPTED, ""
        if arm:
            if self.mode is Mode.LAND and self.face == "ardupilot":
                self.counters.commands_denied += 1
                return DENIED, "Arm: Mode not armable"
            self.armed = True
            self.counters.arms += 1
            self._armed_t = t_s
            if self._last_est is not None and on_ground:
                self.home_ned_m = self._last_est.position_ned_m  # PX4 sets home at arming
            self._airborne_since_arm = not on_ground
            self._failsafe = None
            if self._hold is not None:
                self._hold.reset()
            self.heartbeat_now = True
            self._say(SEV_INFO, "Armed by external command" if self.face == "px4" else "Arming motors")
            return ACCEPTED, ""
        if not self.landed and not force:
            # As the real autopilots: disarming waits for the land detector, which needs
            # SIM_LAND_DET_T at low thrust on the ground after touchdown. PX4 says why and
            # answers DENIED; ArduPilot answers FAILED without a word.
            self.counters.commands_denied += 1
            if self.face == "px4":
                self._say(SEV_CRITICAL, "Disarming denied: not landed")
                return DENIED, "not landed"
            return FAILED, "not landed"
        self._disarm("Disarmed by external command" if self.face == "px4" else "Disarming motors")
        return ACCEPTED, ""

    def _disarm(self, text: str) -> None:
        self.armed = False
        self._failsafe = None
        self.heartbeat_now = True
        self._say(SEV_INFO, text)

    def set_mode_px4(self, t_s: float, main: int, sub: int) -> tuple[int, str]:
        """DO_SET_MODE for PX4 (main, sub); ACK result and, when refused, the reason."""
        if main == PX4_MAIN_OFFBOARD:
            return self._request_offboard(t_s, None)
        if main == PX4_MAIN_AUTO and sub in (PX4_SUB_LOITER, PX4_SUB_LAND, PX4_SUB_TAKEOFF):
            mode = {PX4_SUB_LOITER: Mode.HOLD, PX4_SUB_LAND: Mode.LAND, PX4_SUB_TAKEOFF: Mode.TAKEOFF}[sub]
            if mode is Mode.TAKEOFF:
                return self.takeoff(t_s, None)
            self._failsafe = None
            self._enter(mode, t_s)
            return ACCEPTED, ""
        name = PX4_MAIN_NAMES.get(main) or (PX4_SUB_NAMES.get(sub) if main == PX4_MAIN_AUTO else None)
        self.counters.commands_denied += 1
        if name is None:
            return UNSUPPORTED, f"unknown PX4 mode main={main} sub={sub}"
        self._say(SEV_CRITICAL, f"Switching to {name} is currently not available")
        return DENIED, f"{name} not available in the SITL (no RC / no mission)"

    def set_mode_ardupilot(self, t_s: float, number: int) -> tuple[int, str]:
        """DO_SET_MODE for ArduPilot Copter (mode number)."""
        entry = AP_MODES.get(number)
        if entry is None:
            self.counters.commands_denied += 1
            return UNSUPPORTED, f"mode {number} not simulated"
        name, mode = entry
        if mode is Mode.OFFBOARD:
            self._enter(mode, t_s, number)
            return ACCEPTED, ""
        self._enter(mode, t_s, number)
        return ACCEPTED, ""

    def _request_offboard(self, t_s: float, ap_number: int | None) -> tuple[int, str]:
        if self.mode is Mode.OFFBOARD:
            return ACCEPTED, ""  # idempotent: MAVSDK retries
        if not self.setpoints_streaming(t_s):
            self.counters.commands_denied += 1
            self._say(SEV_CRITICAL, "Switching to Offboard is currently not available")
            return DENIED, "offboard setpoints must stream (> 2 Hz) before the switch"
        self._failsafe = None
        self._enter(Mode.OFFBOARD, t_s, ap_number)
        return ACCEPTED, ""

    def takeoff(self, t_s: float, alt_above_home_m: float | None) -> tuple[int, str]:
        """MAV_CMD_NAV_TAKEOFF / AUTO.TAKEOFF: climb to the altitude (or MIS_TAKEOFF_ALT), then hold."""
        if not self.armed:
            self.counters.commands_denied += 1
            self._say(SEV_CRITICAL, "Takeoff denied: vehicle not armed")
            return DENIED, "arm first"
        alt = alt_above_home_m
        if alt is None or not math.isfinite(alt) or alt <= 0:
            alt = self.params.get("MIS_TAKEOFF_ALT", 2.5)
        self._takeoff_alt_m = min(alt, 100.0)
        self._failsafe = None
        self._enter(Mode.TAKEOFF, t_s)
        self._say(SEV_INFO, f"Takeoff to {self._takeoff_alt_m:.1f} m")
        return ACCEPTED, ""

    def land(self, t_s: float) -> tuple[int, str]:
        self._failsafe = None
        self._enter(Mode.LAND, t_s)
        return ACCEPTED, ""

    # ------------------------------------------------------------- setpoints
    def on_attitude_target(self, t_s: float, q_wxyz: Sequence[float], thrust: float,
                           type_mask: int) -> bool:
        """SET_ATTITUDE_TARGET; returns False when refused (counted). Never raises."""
        self.counters.setpoints += 1
        self.counters.setpoints_armed += self.armed
        ignore_att = bool(type_mask & 128)
        ignore_thrust = bool(type_mask & 64)
        rates_given = (~type_mask) & 7
        prev = self._target if (self._target and self._target.kind == "attitude") else None
        if self.face == "ardupilot" and (ignore_thrust or ignore_att or rates_given not in (0, 7)):
            # ArduPilot holds instead of following such targets
            self.counters.setpoints_unsupported += 1
            self._target = None
            return False
        if ignore_att:
            if prev is None:
                self.counters.setpoints_unsupported += 1
                self._last_setpoint_t = t_s  # PX4 still counts a rate setpoint as a signal
                return False
            q = prev.q_wxyz
        else:
            qa = [float(v) for v in q_wxyz] if len(q_wxyz) != 4 else None
            if qa is None:
                w, x, y, z = float(q_wxyz[0]), float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3])
                # an inf or nan component makes the sum inf or nan: refused below either way
                n = math.sqrt(w * w + x * x + y * y + z * z)
            else:
                n = math.sqrt(sum(v * v for v in qa)) if all(math.isfinite(v) for v in qa) else math.nan
            if not math.isfinite(n) or abs(n - 1.0) > 0.1:
                self.counters.setpoints_rejected += 1
                return False
            if qa is not None:
                w, x, y, z = qa[0], qa[1], qa[2], qa[3]
            q = (w / n, x / n, y / n, z / n)
        if ignore_thrust:
            thrust_v = prev.thrust if prev is not None else self.hover
        else:
            if not math.isfinite(thrust):
                self.counters.setpoints_rejected += 1
                return False
            thrust_v = float(thrust)
            if not 0.0 <= thrust_v <= 1.0:
                self.counters.setpoints_clipped += 1
                thrust_v = min(1.0, max(0.0, thrust_v))
        q, clipped = limit_tilt(q, math.radians(self.params.get("SIM_SP_MAX_TILT", 80.0)))
        if clipped:
            self.counters.setpoints_clipped += 1
        self._target = _Target("attitude", t_s, q, thrust_v)  # kind, t_s, q_wxyz, thrust
        self._last_setpoint_t = t_s
        return True

    def on_local_target(self, t_s: float, type_mask: int, pos: Sequence[float], vel: Sequence[float],
                        acc: Sequence[float], yaw_rad: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED): position, velocity or acceleration."""
        self.counters.setpoints += 1
        self.counters.setpoints_armed += self.armed
        vals = [float(v) for v in (*pos, *vel, *acc)]
        use_pos = not (type_mask & 0b111)
        use_vel = not (type_mask & 0b111000)
        use_acc = not (type_mask & 0b111000000)
        used = (vals[0:3] if use_pos else []) + (vals[3:6] if use_vel else []) + (vals[6:9] if use_acc else [])
        if not (use_pos or use_vel or use_acc) or not all(math.isfinite(v) for v in used):
            self.counters.setpoints_rejected += 1
            return False
        yaw = float(yaw_rad) if not type_mask & 1024 and math.isfinite(yaw_rad) else None
        if use_acc and not use_pos and not use_vel:
            a = tuple(max(-20.0, min(20.0, v)) for v in vals[6:9])
            if a != tuple(vals[6:9]):
                self.counters.setpoints_clipped += 1
            self._target = _Target("accel", t_s, accel_ned_m_s2=a, yaw_rad=yaw)  # type: ignore[arg-type]
        else:
            psp = (vals[0], vals[1], vals[2]) if use_pos else (None, None, None)
            vff = (vals[3], vals[4], vals[5]) if use_vel else (0.0, 0.0, 0.0)
            self._target = _Target("position", t_s, pos_sp=psp, vel_ff=vff, yaw_rad=yaw)
        self._last_setpoint_t = t_s
        return True

    # ---------------------------------------------------------------- update
    def update(self, t_s: float, est: Estimate) -> PlantCommand:
        """Run the mode logic and the onboard controllers for one autopilot period."""
        dt = 0.0 if self._last_update_t is None else max(0.0, t_s - self._last_update_t)
        self._last_update_t = t_s
        first = self._last_est is None
        self._last_est = est
        if first and not self.armed:
            self.home_ned_m = est.position_ned_m
        if first or self._hold_pos is None:
            self._hold_pos = est.position_ned_m
            self._hold_yaw = yaw_from_unit_quat(est.q_wxyz)
        self._supervise(t_s, est)
        if not self.armed:
            self._thrust_cmd = 0.0
            return PlantCommand(_yaw_quat(self._hold_yaw), 0.0)  # level, idle
        cmd = self._control(t_s, dt, est)
        self._thrust_cmd = cmd.thrust_norm
        return cmd

    def _land_detector(self, t_s: float, est: Estimate) -> None:
        """Landed after SIM_LAND_DET_T (s) in ground contact with the thrust command below
        half the hover thrust (ArduPilot: throttle at its lower limit for about a second;
        PX4: its land detector's stages); in the air as soon as contact is lost."""
        low = (not self.armed) or self._thrust_cmd <= 0.5 * self.hover
        if not est.on_ground:
            self.landed = False
            self._low_thrust_since = None
            return
        if not low:
            self._low_thrust_since = None
            return
        if self._low_thrust_since is None:
            self._low_thrust_since = t_s
        if not self.landed and t_s - self._low_thrust_since >= self.params.get("SIM_LAND_DET_T", 1.0):
            self.landed = True

    def _supervise(self, t_s: float, est: Estimate) -> None:
        p = self.params
        if not est.on_ground:
            self._airborne_since_arm = True
            self._on_ground_since = None
        elif self._on_ground_since is None:
            self._on_ground_since = t_s
        self._land_detector(t_s, est)
        if not self.armed:
            return
        # auto-disarm (PX4): after landing, or when armed but never taken off
        ground_for = t_s - self._on_ground_since if self._on_ground_since is not None else 0.0
        if self.face == "px4":
            d_land = p.get("COM_DISARM_LAND", 2.0)
            d_prflt = p.get("COM_DISARM_PRFLT", 10.0)
            if self._airborne_since_arm and self.landed and d_land >= 0 and ground_for >= d_land:
                self._disarm("Disarmed by landing")
                return
            if (not self._airborne_since_arm and d_prflt >= 0 and t_s - self._armed_t >= d_prflt
                    and self.mode is not Mode.TAKEOFF):
                self._disarm("Disarmed by auto preflight disarming")
                return
        elif self.mode is Mode.LAND and self._airborne_since_arm and self.landed:
            self._disarm("Disarming motors: landed")
            return
        else:
            self._gcs_failsafe_check(t_s)
        # offboard loss (PX4) and guided timeout (ArduPilot, handled in _control)
        if self.face == "px4":
            loss_t = p.get("COM_OF_LOSS_T", 1.0)
            if self.mode is Mode.OFFBOARD and t_s - self._last_setpoint_t > loss_t:
                self._failsafe = _Failsafe(hold_since_s=t_s)
                self._enter(Mode.HOLD, t_s)
                delay = p.get("COM_FAIL_ACT_T", 5.0)
                act = self._obl_action_name()
                self._say(SEV_WARNING, f"Offboard lost: Hold, {act} in {delay:.1f}s")
            fs = self._failsafe
            if (fs is not None and not fs.action_done and self.mode is Mode.HOLD
                    and t_s - fs.hold_since_s >= p.get("COM_FAIL_ACT_T", 5.0)):
                fs.action_done = True
                self._run_obl_action(t_s)
        if self.mode is Mode.TAKEOFF:
            home_z = self._takeoff_ref_z()
            if -(est.position_ned_m[2] - home_z) >= self._takeoff_alt_m - 0.15:
                self._enter(Mode.HOLD, t_s)
                self._say(SEV_INFO, "Takeoff complete, holding")

    def on_gcs_heartbeat(self, t_s: float, system_id: int) -> None:
        """A ground station's HEARTBEAT: the ArduPilot face's GCS failsafe counts those from
        MAV_GCS_SYSID (.. MAV_GCS_SYSID_HI) only, as ArduPilot does."""
        if self.face != "ardupilot":
            return
        lo = int(self.params.get("MAV_GCS_SYSID", 255))
        hi = max(lo, int(self.params.get("MAV_GCS_SYSID_HI", 0)))
        if lo <= system_id <= hi:
            self._gcs_heartbeat_t = t_s
            if self.gcs_failsafe:
                self.gcs_failsafe = False
                self._say(SEV_INFO, "GCS Failsafe Cleared")

    def _gcs_failsafe_check(self, t_s: float) -> None:
        """ArduPilot Copter's GCS failsafe: FS_GCS_ENABLE after FS_GCS_TIMEOUT without the
        GCS's heartbeat (once one was heard), armed; FS_OPTIONS bit 4 leaves pilot modes be."""
        p = self.params
        enable = int(p.get("FS_GCS_ENABLE", 0))
        last = self._gcs_heartbeat_t
        if (enable == 0 or last is None or self.gcs_failsafe or not self.armed
                or t_s - last <= p.get("FS_GCS_TIMEOUT", 5.0)):
            return
        self.gcs_failsafe = True
        pilot_mode = self.ap_mode_number in AP_PILOT_MODES
        if (pilot_mode and int(p.get("FS_OPTIONS", 16)) & 16) or self.mode is Mode.LAND:
            self._say(SEV_WARNING, "GCS Failsafe On: continuing")
            return
        self._say(SEV_WARNING, "GCS Failsafe")
        self._enter(Mode.LAND, t_s, 9)

    def _takeoff_ref_z(self) -> float:
        return self.home_ned_m[2]

    def _obl_action_name(self) -> str:
        a = int(self.params.get("COM_OBL_RC_ACT", 4))
        return {3: "Land", 4: "Land", 6: "Terminate", 7: "Disarm"}.get(a, "stay in Hold")

    def _run_obl_action(self, t_s: float) -> None:
        a = int(self.params.get("COM_OBL_RC_ACT", 4))
        if a in (3, 4):
            self._enter(Mode.LAND, t_s)
            self._say(SEV_WARNING, "Failsafe: offboard lost, landing")
        elif a in (6, 7):
            self._disarm("Failsafe: offboard lost, disarming")
        else:
            self._say(SEV_WARNING, "Failsafe: offboard lost, holding")

    def _control(self, t_s: float, dt: float, est: Estimate) -> PlantCommand:
        assert self._hold is not None and self._hold_pos is not None
        hover = self.hover
        tilt_max = math.radians(self.params.get("MPC_TILTMAX_AIR", 45.0) if self.face == "px4"
                                else self.params.get("ATC_ANGLE_MAX", 30.0))
        hp = self._hold_pos
        if self.mode is Mode.OFFBOARD:
            return self._offboard(t_s, dt, est, hover, tilt_max)
        idle = PlantCommand(_yaw_quat(self._hold_yaw), 0.0)
        if self.mode is Mode.HOLD:
            if est.on_ground and not self._airborne_since_arm:
                return idle  # Hold on the ground: motors idle, as PX4
            return self._hold.update(dt, est, hp, (0.0, 0.0, 0.0), self._hold_yaw, hover, tilt_max)
        if self.mode is Mode.ALT_HOLD:
            if est.on_ground and not self._airborne_since_arm:
                return idle
            return self._hold.update(dt, est, (None, None, hp[2]), (0.0, 0.0, 0.0), self._hold_yaw,
                                     hover, tilt_max)
        if self.mode is Mode.LAND:
            if est.on_ground:
                return idle
            speed = self.params.get("MPC_LAND_SPEED", 0.7) if self.face == "px4" else self.params.get(
                "LAND_SPEED", 0.5)
            return self._hold.update(dt, est, (hp[0], hp[1], None), (0.0, 0.0, speed), self._hold_yaw,
                                     hover, tilt_max)
        # TAKEOFF: climb at a moderate rate to the target above the start point
        target_z = self._takeoff_ref_z() - self._takeoff_alt_m
        return self._hold.update(dt, est, (hp[0], hp[1], target_z), (0.0, 0.0, 0.0), self._hold_yaw,
                                 hover, tilt_max)

    def _offboard(self, t_s: float, dt: float, est: Estimate, hover: float,
                  tilt_max: float) -> PlantCommand:
        assert self._hold is not None and self._hold_pos is not None
        tg = self._target
        if self.face == "ardupilot":
            timeout = self.params.get("GUID_TIMEOUT", 3.0)
            if tg is None or t_s - tg.t_s > timeout:
                # level and hold altitude (GUIDED holds position) from the moment it timed out
                if tg is not None and self._target_timeout_latched is not tg:
                    self._target_timeout_latched = tg
                    self._hold_pos = est.position_ned_m
                    self._hold.reset()
                hp = self._hold_pos
                if est.on_ground and not self._airborne_since_arm:
                    return PlantCommand(_yaw_quat(self._hold_yaw), 0.0)
                pos_sp = hp if self.ap_mode_number == AP_GUIDED else (None, None, hp[2])
                return self._hold.update(dt, est, pos_sp, (0.0, 0.0, 0.0), self._hold_yaw, hover, tilt_max)
        if tg is None:
            return PlantCommand(_yaw_quat(self._hold_yaw), 0.0)
        if tg.kind == "attitude":
            if self.face == "px4":
                return PlantCommand(tg.q_wxyz, tg.thrust)
            q, _ = limit_tilt(tg.q_wxyz, tilt_max)
            tilt = tilt_from_unit_quat(q)
            cos_t = max(math.cos(tilt), 0.5)
            if int(self.params.get("GUID_OPTIONS", 0)) & 8:
                # normalized thrust with ArduPilot's angle boost
                return PlantCommand(q, min(1.0, tg.thrust / cos_t))
            # climb-rate demand: 0.5 holds, 1 climbs at PILOT_SPEED_UP, 0 descends at PILOT_SPEED_DN
            c = tg.thrust - 0.5
            vz_up = 2 * c * (self.params.get("PILOT_SPEED_UP", 2.5) if c > 0 else self.params.get(
                "PILOT_SPEED_DN", 1.5))
            if est.on_ground and vz_up <= 0:
                return PlantCommand(q, 0.0)
            vert = self._hold.update(dt, est, (None, None, None), (0.0, 0.0, -vz_up), yaw_from_unit_quat(q),
                                     hover, math.radians(1.0))
            # the z-loop's thrust for a level vehicle, boosted for the commanded tilt
            return PlantCommand(q, min(1.0, vert.thrust_norm / cos_t))
        yaw = tg.yaw_rad if tg.yaw_rad is not None else self._hold_yaw
        if tg.kind == "accel":
            return accel_to_attitude(tg.accel_ned_m_s2, yaw, hover, tilt_max)
        return self._hold.update(dt, est, tg.pos_sp, tg.vel_ff, yaw, hover, tilt_max)

    def reset_controllers(self) -> None:
        """Forget integrator state (the server calls it when the plant is re-initialised)."""
        if self._hold is not None:
            self._hold.reset()
        self._last_update_t = None
        self._last_est = None
        self._hold_pos = None
