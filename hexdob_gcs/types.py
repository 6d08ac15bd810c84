"""Typed values that flow between the link, the control loop, the log and the console.

All frames NED/FRD, quaternions ``[w, x, y, z]``, units in the names. These are plain
frozen dataclasses: no I/O, no numpy arrays that can be mutated behind your back
(vectors are tuples).
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from typing import Any, TypeVar

T = TypeVar("T")


def fast_init(cls: type[T]) -> type[T]:
    """Give the frozen, slotted dataclass ``cls`` a faster ``__init__``, the same otherwise.

    The generated ``__init__`` of a frozen dataclass sets each field with
    ``object.__setattr__(self, name, value)``; this one calls each slot's own descriptor
    (``member_descriptor.__set__``): the same signature and defaults, the same object,
    still frozen (assignment raises ``FrozenInstanceError``), about 40 % less time per
    construction. A lockstep control period builds a dozen such objects (state, target,
    diagnostics, sensor samples).

    Raises ``TypeError`` for a class it does not apply to (not a slotted dataclass, or
    one with ``__post_init__``, ``default_factory``, ``init=False`` or keyword-only fields).
    """
    if not dataclasses.is_dataclass(cls) or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__} is not a slotted dataclass")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} has __post_init__")
    ns: dict[str, Any] = {}
    params: list[str] = []
    body: list[str] = []
    for i, f in enumerate(dataclasses.fields(cls)):
        if not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{f.name}: only plain init fields are supported")
        ns[f"_set{i}"] = cls.__dict__[f.name].__set__
        if f.default is dataclasses.MISSING:
            params.append(f.name)
        else:
            ns[f"_default{i}"] = f.default
            params.append(f"{f.name}=_default{i}")
        body.append(f"    _set{i}(self, {f.name})\n")
    src = f"def __init__(self, {', '.join(params)}):\n{''.join(body) or '    pass'}\n"
    exec(src, ns)
    init = ns["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    init.__doc__ = cls.__init__.__doc__
    setattr(cls, "__init__", init)  # noqa: B010 - a class attribute, not a method call
    return cls


Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class Autopilot(enum.Enum):
    """Autopilot flavour, detected from HEARTBEAT.autopilot (12 PX4, 3 ArduPilot)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    GENERIC = "generic"


class FlightMode(enum.Enum):
    """Flight modes the app asks for, independent of the autopilot's encoding."""

    UNKNOWN = "UNKNOWN"
    MANUAL = "MANUAL"
    STABILIZED = "STABILIZED"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    OFFBOARD = "OFFBOARD"  # PX4 OFFBOARD; ArduPilot GUIDED_NOGPS (attitude targets)
    HOLD = "HOLD"  # PX4 AUTO.LOITER; ArduPilot LOITER
    LAND = "LAND"
    TAKEOFF = "TAKEOFF"
    RTL = "RTL"
    MISSION = "MISSION"
    GUIDED = "GUIDED"  # ArduPilot GUIDED
    BRAKE = "BRAKE"  # ArduPilot BRAKE: stop and hold position and height, no pilot input needed
    ACRO = "ACRO"


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@fast_init
@dataclass(frozen=True, slots=True)
class VehicleState:
    """Kinematic state as the controller needs it, stamped with vehicle time.

    ``accel_ned_m_s2`` is the inertial (kinematic) acceleration with gravity removed:
    ``R(q)·f_imu + [0, 0, g]``; it is what the DOB is fed (CONTROL.md, care 1).
    """

    t_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    q_wxyz: Quat
    rates_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)
    accel_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)


@fast_init
@dataclass(frozen=True, slots=True)
class Setpoint:
    """What the position loop should hold or track (NED, m, m/s, m/s², rad)."""

    position_ned_m: Vec3
    velocity_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    accel_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0


@fast_init
@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """An attitude/thrust target as sent in SET_ATTITUDE_TARGET.

    ``thrust_norm`` is normalized collective thrust in ``[0, 1]`` (PX4 semantics). The
    Euler angles are ZYX and redundant with ``q_wxyz``; they are carried for logs and for
    MAVSDK, whose ``Attitude`` takes degrees.
    """

    q_wxyz: Quat
    thrust_norm: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@fast_init
@dataclass(frozen=True, slots=True)
class ControlDiagnostics:
    """What one control period computed, for logs and the console (NED x, y; m/s²)."""

    u_r_m_s2: Vec2  # raw command of the position loop
    u_m_s2: Vec2  # command after DOB correction and saturation, as sent
    d_hat_m_s2: Vec2  # disturbance estimate (equivalent acceleration)
    tilt_deg: float
    thrust_norm: float
    tilt_saturated: bool
    thrust_saturated: bool
    dob_enabled: bool


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """A decoded heartbeat of the target vehicle."""

    t_mono_s: float
    autopilot: Autopilot
    mav_type: int
    base_mode: int
    custom_mode: int
    system_status: int
    armed: bool
    mode: FlightMode


@dataclass(frozen=True, slots=True)
class VehicleInfo:
    """What the vehicle says it is (AUTOPILOT_VERSION), read once after connecting.

    ``bundled_sitl`` is True for this project's own SITL (its vendor/product ids,
    :data:`hexdob_gcs.link.flavours.BUNDLED_SITL_VENDOR_ID`): only then does the app ask
    for the SITL-only streams (the true wind) and use its lockstep protocol. ``uid`` is
    the board's 64-bit unique id and ``uid2`` its 18-byte form (MAVLink 2 extension;
    empty when not sent), both zero when the vehicle has none
    (:class:`hexdob_gcs.identify.store.VehicleIdentity` keys the model store on them).
    """

    system_id: int
    vendor_id: int = 0
    product_id: int = 0
    flight_sw_version: int = 0
    uid: int = 0
    capabilities: int = 0
    bundled_sitl: bool = False
    uid2: bytes = b""

    @property
    def version_text(self) -> str:
        """``major.minor.patch`` of flight_sw_version (MAVLink packs it as 0xMMmmpptt)."""
        v = self.flight_sw_version
        return f"{(v >> 24) & 0xFF}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}"


@dataclass(frozen=True, slots=True)
class VehicleRebooted:
    """The vehicle's clock went back (``time_boot_ms`` restarted): it rebooted."""

    t_mono_s: float
    previous_t_s: float
    new_t_s: float


@dataclass(frozen=True, slots=True)
class CommandResult:
    """Outcome of a COMMAND_LONG (MAV_RESULT) plus the reason a user should read."""

    command: int
    result: int  # MAV_RESULT: 0 accepted, 1 temporarily rejected, 2 denied, 3 unsupported, 4 failed
    text: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == 0


@dataclass(frozen=True, slots=True)
class StatusText:
    """A STATUSTEXT from the vehicle."""

    t_mono_s: float
    severity: int
    text: str


@fast_init
@dataclass(frozen=True, slots=True)
class WindTruth:
    """The SITL's true disturbance (its DEBUG_VECT "WIND_TRUE"), NED."""

    t_s: float
    accel_ned_m_s2: Vec3


@dataclass(frozen=True, slots=True)
class WindVelocityTruth:
    """The bundled SITL's true air velocity at the vehicle (its DEBUG_VECT "WIND_VEL",
    sent when ``SIM_WIND_VEL = 1``), m/s NED: the velocity *of the air*."""

    t_s: float
    velocity_ned_m_s: Vec3


@dataclass(frozen=True, slots=True)
class AutopilotWind:
    """The autopilot's own wind estimate: ArduPilot ``WIND`` (168) or PX4 ``WIND_COV`` (231).

    ``velocity_ned_m_s`` is the air velocity (m/s, NED; ``[-5, 0, 0]`` = 5 m/s from the
    north); ``speed_m_s`` its horizontal speed and ``from_deg`` the meteorological direction
    it blows FROM (degrees in [0, 360), 0 = north, 90 = east). ``var_horiz_m2_s2`` is
    WIND_COV's horizontal variability (NaN when not sent, and always for WIND). ``t_s`` is
    the vehicle time when the message carries one (WIND_COV), else NaN; ``t_mono_s`` the
    arrival (monotonic).
    """

    t_mono_s: float
    t_s: float
    velocity_ned_m_s: Vec3
    speed_m_s: float
    from_deg: float
    source: str  # "WIND" | "WIND_COV"
    var_horiz_m2_s2: float = float("nan")


@dataclass(slots=True)
class LinkStatus:
    """Health of the link, updated by the backend (mutable counters)."""

    connected: bool = False
    heartbeat_age_s: float = float("inf")
    messages_received: int = 0
    messages_per_s: float = 0.0
    packets_lost: int = 0
    bad_packets: int = 0
    last_telemetry_mono_s: float = float("nan")
    signing: bool = False  # this link signs and accepts only signed messages
    unsigned_rejected: int = 0  # messages dropped for carrying no signature
    bad_signature: int = 0  # messages dropped for a wrong signature or a replayed timestamp


def _finite_or_none(v: float) -> float | None:
    return v if v == v and v not in (float("inf"), float("-inf")) else None


@dataclass(frozen=True, slots=True)
class LinkQuality:
    """The link as measured in flight (:class:`hexdob_gcs.link.meter.LinkMeter`).

    Times in seconds; NaN where not measured (``as_dict`` gives ``None`` there).

    Attributes
    ----------
    t_mono_s
        When it was computed (ground ``time.monotonic``, s).
    rtt_s, rtt_p95_s
        Round trip of TIMESYNC: the median of the last three answers (follows a step
        within two answers), and the 95th percentile over the last minute.
    downlink_s
        Median one-way age of the states (LOCAL_POSITION_NED, ATTITUDE_QUATERNION,
        ATTITUDE, HIGHRES_IMU) over the last second: arrival minus the vehicle's time
        stamp mapped onto the ground clock (``source == "timesync"``), or the excess over
        the fastest frame of the last 30 s plus an assumed floor (``"timestamps"``).
    uplink_s
        Ground → vehicle delay of the TIMESYNC requests (their RTT minus their own
        downlink), or half the RTT where the directions cannot be told apart (``note``).
    jitter_s
        The largest, over the state streams, of p95 − p50 of the one-way age (last 3 s).
    clock_offset_s, vehicle_clock_rate
        Vehicle clock − ground clock (from the lowest-RTT answers, RTT/2 each way), and
        the vehicle clock's rate against the wall clock (1.0 for a real vehicle).
    loss_link
        Fraction of the vehicle's frames missing from its MAVLink sequence numbers (last
        10 s); NaN when the backend hides them (MAVSDK).
    loss_streams, rates_hz, downlink_streams_s
        Per state stream: fraction missing from its time stamps against its own interval
        (includes what the vehicle itself did not send), its received rate (Hz), and its
        median one-way age (s).
    rx_bytes_per_s, tx_bytes_per_s
        Bytes the link carried in each direction (last 5 s); NaN when unknown.
    timesync_sent, timesync_answered
        TIMESYNC requests sent and answers paired with them.
    source
        ``"timesync"``, ``"timestamps"``, ``"rtt-only"`` (one-way ages unavailable) or
        ``"none"``.
    note
        What the figures rest on, in words, when it is not the plain TIMESYNC case.
    revision
        Increases whenever the delay estimate moved by more than the meter's threshold
        (or its source changed): a consumer re-evaluates its model when it changes.
    """

    t_mono_s: float = float("nan")
    rtt_s: float = float("nan")
    rtt_p95_s: float = float("nan")
    downlink_s: float = float("nan")
    uplink_s: float = float("nan")
    jitter_s: float = float("nan")
    clock_offset_s: float = float("nan")
    vehicle_clock_rate: float = float("nan")
    loss_link: float = float("nan")
    loss_streams: dict[str, float] = field(default_factory=dict)
    rates_hz: dict[str, float] = field(default_factory=dict)
    downlink_streams_s: dict[str, float] = field(default_factory=dict)
    rx_bytes_per_s: float = float("nan")
    tx_bytes_per_s: float = float("nan")
    timesync_sent: int = 0
    timesync_answered: int = 0
    source: str = "none"
    note: str = ""
    revision: int = 0

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN as ``None``)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float):
                v = _finite_or_none(v)
            elif isinstance(v, dict):
                v = {k: _finite_or_none(x) for k, x in v.items()}
            out[f.name] = v
        return out

    def text(self) -> str:
        """One line: RTT, one-way delays, jitter, loss, throughput."""

        def ms(v: float) -> str:
            return f"{v * 1e3:.0f}" if v == v and abs(v) != float("inf") else "-"

        loss = "-" if self.loss_link != self.loss_link else f"{self.loss_link * 100:.1f} %"
        kbit = "/".join("-" if v != v else f"{v * 8e-3:.1f}" for v in (self.rx_bytes_per_s, self.tx_bytes_per_s))
        return (f"link: rtt {ms(self.rtt_s)} ms (p95 {ms(self.rtt_p95_s)}), down {ms(self.downlink_s)} / "
                f"up {ms(self.uplink_s)} ms, jitter {ms(self.jitter_s)} ms, loss {loss}, "
                f"rx/tx {kbit} kbit/s [{self.source}]")


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """Non-kinematic status of the vehicle."""

    armed: bool = False
    mode: FlightMode = FlightMode.UNKNOWN
    landed_state: LandedState = LandedState.UNDEFINED
    battery_voltage_v: float = float("nan")
    battery_remaining_pct: float = float("nan")
    autopilot: Autopilot = Autopilot.GENERIC


@dataclass(frozen=True, slots=True)
class Snapshot:
    """Latest of everything the link knows, as one immutable value."""

    state: VehicleState | None = None
    status: VehicleStatus = field(default_factory=VehicleStatus)
    truth: WindTruth | None = None
    t_mono_s: float = float("nan")  # monotonic time the state arrived
