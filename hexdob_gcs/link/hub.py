"""The backend-independent half of a vehicle link: decoded messages -> typed state.

Both backends hand every decoded message of any source to :meth:`TelemetryHub.handle`
(on the event loop thread). The hub drops what does not come from the target
system/component, assembles :class:`VehicleState` values on the vehicle's clock, keeps
the latest :class:`Snapshot`, heartbeat, STATUSTEXT window and COMMAND_ACKs, counts
rates, and wakes waiters through asyncio events (no polling).

Messages are read by attribute (``msg.time_boot_ms``), so pymavlink messages and MAVSDK
MavlinkDirect JSON (wrapped in a namespace) both fit.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hexdob_gcs import frames
from hexdob_gcs.link.base import (
    CommandDenied,
    ConnectTimeout,
    Listener,
    StateHook,
    TelemetryTimeout,
)
from hexdob_gcs.link.flavours import (
    autopilot_from_heartbeat,
    decode_mode,
    is_bundled_sitl,
    mode_name,
)
from hexdob_gcs.link.meter import LinkMeter
from hexdob_gcs.types import (
    Autopilot,
    AutopilotWind,
    CommandResult,
    FlightMode,
    Heartbeat,
    LandedState,
    LinkQuality,
    LinkStatus,
    Snapshot,
    StatusText,
    VehicleInfo,
    VehicleRebooted,
    VehicleState,
    VehicleStatus,
    WindTruth,
    WindVelocityTruth,
)

log = logging.getLogger(__name__)

MAV_TYPE_GCS = 6
MAV_PARAM_TYPE_REAL32 = 9
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE = 2048
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST = 4096
# MAV_PARAM_TYPE -> struct format of the integer packed in the float's bytes
_INT_PARAM_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
MAV_AUTOPILOT_INVALID = 8
MAV_RESULT_IN_PROGRESS = 5
CONNECTED_TIMEOUT_S = 3.0
VEL_ACCEL_MAX_DT_S = 0.2  # velocity differences over longer gaps are not an acceleration
IMU_GRACE_S = 0.5  # vehicle time to wait for a first HIGHRES_IMU before going without
# A vehicle time stamp this large is an epoch time, not time since boot: do not mix it.
_MAX_BOOT_TIME_S = 1.0e8
# What no real multirotor reports: a message beyond these is dropped and counted as
# malformed (the fuzz test's "valid but absurd" frames), never handed to the controller.
PLAUSIBLE_POSITION_M = 1.0e6
PLAUSIBLE_SPEED_M_S = 500.0
PLAUSIBLE_RATE_RAD_S = 100.0
PLAUSIBLE_SPECIFIC_FORCE_M_S2 = 2000.0
PLAUSIBLE_AIR_SPEED_M_S = 200.0
# States kept for a loop that wakes up after several arrived in one burst.
RECENT_STATES = 32
# The vehicle's clock going back by more than this (s) means it rebooted; forward by more
# than TIME_JUMP_S is suspicious too. Either is believed after TIME_JUMP_CONFIRM position
# messages in a row on the new timeline (one late or spoofed message is not a reboot).
REBOOT_BACKSTEP_S = 1.0
TIME_JUMP_S = 10.0
TIME_JUMP_CONFIRM = 3

COMMAND_NAMES = {
    400: "arm/disarm",
    176: "set mode",
    511: "set message interval",
    512: "request message",
    22: "takeoff",
    21: "land",
}


@dataclass(slots=True)
class _Heard:
    """Who was heard while waiting for the vehicle, for the timeout message."""

    count: int = 0
    heartbeats: int = 0
    mav_type: int = -1
    autopilot: int = -1


class TelemetryHub:
    """Assemble the target vehicle's telemetry into typed values.

    Parameters
    ----------
    target_system, target_component
        The vehicle whose messages are used; everything else is only counted.
        ``target_system=None`` adopts the first autopilot heard (a HEARTBEAT from
        ``target_component`` that is neither a ground station nor MAV_AUTOPILOT_INVALID),
        as QGroundControl and MAVSDK do; every other autopilot heard is listed in
        :attr:`other_autopilots` so that the app can refuse to fly when it cannot tell
        which vehicle the user meant.
    autopilot
        Force a flavour; ``None`` detects it from the first heartbeat.
    url
        Shown in timeout messages.
    clock
        Monotonic clock (s); injectable for tests.
    """

    def __init__(
        self,
        target_system: int | None = 1,
        target_component: int = 1,
        autopilot: Autopilot | None = None,
        url: str = "",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.target_system_requested = target_system
        self.target_system: int = target_system if target_system is not None else -1
        self.target_component = target_component
        self.autopilot_override = autopilot
        self.autopilot: Autopilot = autopilot or Autopilot.GENERIC
        self.url = url
        self.clock = clock
        self.status = LinkStatus()
        self.heartbeat: Heartbeat | None = None
        self.statustexts: deque[StatusText] = deque(maxlen=64)
        self.params: dict[str, float] = {}
        self.param_types: dict[str, int] = {}  # MAV_PARAM_TYPE of each parameter seen
        self.rejected_messages = 0  # target messages dropped as malformed / non-finite
        self.autopilots_heard: dict[int, int] = {}  # system id -> heartbeats (autopilots only)
        self.message_counts: dict[str, int] = {}  # target messages by type, for stream checks
        self.info: VehicleInfo | None = None
        self.reboots = 0
        self.stale_pieces = 0  # position/attitude/IMU messages not newer than the one held: dropped
        self.time_jumps_unconfirmed = 0  # position messages off the vehicle's timeline: dropped
        self._jump_candidates: list[float] = []
        self._last_reject_log_mono = -math.inf
        self.own_system = 0  # our sysid: COMMAND_ACKs for other ground stations are ignored
        self._listeners: list[Listener] = []
        self._heard: dict[tuple[int, int], _Heard] = {}
        self._last_hb_mono = float("nan")
        self._rate_window_start = clock()
        self._rate_window_count = 0
        # latest pieces of the state: (vehicle time s, values), and which are new
        self._pos: tuple[float, tuple[float, float, float], tuple[float, float, float]] | None = None
        self._att: tuple[float, tuple[float, float, float, float], tuple[float, float, float]] | None = None
        self._imu: tuple[float, tuple[float, float, float]] | None = None
        self._have_quat_msg = False
        self._vel_accel: tuple[float, tuple[float, float]] | None = None
        #: where the state's horizontal acceleration comes from: ``"imu"`` (HIGHRES_IMU's
        #: specific force rotated by the attitude), ``"velocity"`` (the difference of the
        #: vehicle's own LOCAL_POSITION_NED velocities), ``"auto"`` (:meth:`horizontal_accel_source`)
        self.accel_source = "auto"
        self._first_pair_t_s: float | None = None
        self._fresh = {"pos": False, "att": False, "imu": False}
        self._state: VehicleState | None = None
        self._state_mono = float("nan")
        self._recent: deque[VehicleState] = deque(maxlen=RECENT_STATES)
        self._truth: WindTruth | None = None
        self._vstatus = VehicleStatus()
        # events replaced on every set: waiters hold the one current when they started
        self._state_event = asyncio.Event()
        #: called with each new state and its arrival, before any waiter wakes (the loop's period)
        self.state_hook: StateHook | None = None
        self._hb_event = asyncio.Event()
        self._ack_event = asyncio.Event()
        self._param_event = asyncio.Event()
        self._text_event = asyncio.Event()
        self._info_event = asyncio.Event()
        self._acks: dict[int, tuple[float, Any]] = {}
        #: measures the link from every target message (:mod:`hexdob_gcs.link.meter`)
        self.meter = LinkMeter()
        #: called (no argument) when the meter wants a TIMESYNC request sent; set by the backend
        self.send_timesync: Callable[[], None] | None = None
        self._meter_failed = False

    # -- listeners -----------------------------------------------------------------

    def add_listener(self, listener: Listener) -> Callable[[], None]:
        self._listeners.append(listener)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._listeners.remove(listener)

        return remove

    def emit(self, event: Any) -> None:
        for listener in list(self._listeners):
            try:
                listener(event)
            except Exception:  # a listener must never break the link
                log.exception("link listener %r failed", listener)

    @staticmethod
    def _pulse(event: asyncio.Event) -> asyncio.Event:
        event.set()
        return asyncio.Event()

    # -- intake --------------------------------------------------------------------

    def note_heard(self, src_system: int, src_component: int = -1) -> None:
        """Record a source a backend saw without handing its messages over (MAVSDK discovery)."""
        heard = self._heard.setdefault((src_system, src_component), _Heard())
        heard.count += 1
        heard.heartbeats += 1

    def handle(
        self, mtype: str, msg: Any, src_system: int, src_component: int, arrival_mono_s: float | None = None,
        seq: int | None = None,
    ) -> None:
        """Take one decoded message of any source (call on the event loop thread).

        ``arrival_mono_s`` is when the backend first saw it (MAVSDK: on its own thread),
        so ``Snapshot.t_mono_s`` measures from there; default: now. ``seq`` is its MAVLink
        sequence number when the backend has it (the link meter counts the gaps).
        """
        now = self.clock() if arrival_mono_s is None else arrival_mono_s
        key = (src_system, src_component)
        heard = self._heard.get(key)
        if heard is None:
            heard = self._heard[key] = _Heard()
        heard.count += 1
        if mtype == "HEARTBEAT":
            heard.heartbeats += 1
            try:
                heard.mav_type = int(msg.type)
                heard.autopilot = int(msg.autopilot)
            except (AttributeError, TypeError, ValueError):
                return
            if (src_component == self.target_component and heard.mav_type != MAV_TYPE_GCS
                    and heard.autopilot != MAV_AUTOPILOT_INVALID):
                self.autopilots_heard[src_system] = self.autopilots_heard.get(src_system, 0) + 1
                if self.target_system < 0:
                    self.target_system = src_system
                    log.info("vehicle found: system %d component %d on %s", src_system, src_component, self.url)
        if src_system != self.target_system or src_component != self.target_component:
            return
        self.status.messages_received += 1
        self.message_counts[mtype] = self.message_counts.get(mtype, 0) + 1
        self._rate_window_count += 1
        if now - self._rate_window_start >= 1.0:
            self.status.messages_per_s = self._rate_window_count / (now - self._rate_window_start)
            self._rate_window_start, self._rate_window_count = now, 0
        self._meter_feed(mtype, msg, now, seq)
        handler = _HANDLERS.get(mtype)
        if handler is not None:
            try:
                handler(self, msg, now)
            except (AttributeError, TypeError, ValueError) as exc:
                # A malformed or non-finite field must not stop the link nor reach the
                # controller: count it, say so (at most every few seconds), drop it.
                self.status.bad_packets += 1
                self.rejected_messages += 1
                if now - self._last_reject_log_mono > 5.0:
                    self._last_reject_log_mono = now
                    log.warning(
                        "ignored malformed %s from %d/%d: %s (%d so far)",
                        mtype, src_system, src_component, exc, self.rejected_messages,
                    )

    def _meter_feed(self, mtype: str, msg: Any, now: float, seq: int | None) -> None:
        """Hand the message to the link meter and send a TIMESYNC when it asks; a meter
        that fails is logged once and never stops the link."""
        try:
            meter = self.meter
            meter.feed(now, mtype, msg, seq)
            if self.send_timesync is not None and meter.timesync_due(now):
                self.send_timesync()
        except Exception:
            if not self._meter_failed:
                self._meter_failed = True
                log.exception("link meter failed on %s (the link goes on)", mtype)

    def link_quality(self) -> LinkQuality:
        """The link as the meter measured it, now."""
        return self.meter.quality(self.clock())

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        if int(msg.type) == MAV_TYPE_GCS:
            return  # another ground station sharing the ids; not the vehicle
        if self.autopilot_override is None:
            self.autopilot = autopilot_from_heartbeat(int(msg.autopilot))
        base_mode = int(msg.base_mode)
        custom_mode = int(msg.custom_mode)
        armed = bool(base_mode & 128)
        mode = decode_mode(self.autopilot, base_mode, custom_mode)
        hb = Heartbeat(
            t_mono_s=now,
            autopilot=self.autopilot,
            mav_type=int(msg.type),
            base_mode=base_mode,
            custom_mode=custom_mode,
            system_status=int(msg.system_status),
            armed=armed,
            mode=mode,
        )
        self.heartbeat = hb
        self._last_hb_mono = now
        self.status.connected = True
        self._vstatus = VehicleStatus(
            armed=armed,
            mode=mode,
            landed_state=self._vstatus.landed_state,
            battery_voltage_v=self._vstatus.battery_voltage_v,
            battery_remaining_pct=self._vstatus.battery_remaining_pct,
            autopilot=self.autopilot,
        )
        self._hb_event = self._pulse(self._hb_event)
        self.emit(hb)

    def _on_local_position(self, msg: Any, now: float) -> None:
        pos = (float(msg.x), float(msg.y), float(msg.z))
        vel = (float(msg.vx), float(msg.vy), float(msg.vz))
        _require_finite("position", pos, PLAUSIBLE_POSITION_M)
        _require_finite("velocity", vel, PLAUSIBLE_SPEED_M_S)
        t_s = float(msg.time_boot_ms) / 1000.0
        held = self._pos
        if held is not None and (t_s < held[0] - REBOOT_BACKSTEP_S or t_s > held[0] + TIME_JUMP_S):
            # The vehicle's clock jumped: a reboot (back) or a spoofed, garbled or very late
            # message. Believe it only when TIME_JUMP_CONFIRM messages in a row agree on the
            # new timeline; until then they are dropped and the flight goes on.
            if not self._confirm_jump(t_s):
                self.time_jumps_unconfirmed += 1
                return
            if t_s < held[0]:
                self._on_reboot(held[0], t_s, now)
        else:
            self._jump_candidates.clear()
            if self._stale(held, t_s):
                return
        if held is not None and 0.0 < t_s - held[0] <= VEL_ACCEL_MAX_DT_S:
            dt = t_s - held[0]
            self._vel_accel = (t_s, ((vel[0] - held[2][0]) / dt, (vel[1] - held[2][1]) / dt))
        self._pos = (t_s, pos, vel)
        self._fresh["pos"] = True
        self._maybe_publish(now)

    def _on_attitude_quaternion(self, msg: Any, now: float) -> None:
        self._have_quat_msg = True
        q = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
        qn = frames.quat_normalize_floats(q)  # ValueError for a zero/non-finite quaternion: counted as bad
        _require_finite("body rates", (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
                        PLAUSIBLE_RATE_RAD_S)
        if self._stale(self._att, float(msg.time_boot_ms) / 1000.0):
            return
        self._att = (
            float(msg.time_boot_ms) / 1000.0,
            (float(qn[0]), float(qn[1]), float(qn[2]), float(qn[3])),
            (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
        )
        self._fresh["att"] = True
        self._maybe_publish(now)

    def _on_attitude(self, msg: Any, now: float) -> None:
        _require_finite("attitude", (float(msg.roll), float(msg.pitch), float(msg.yaw)), 7.0)
        _require_finite("body rates", (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
                        PLAUSIBLE_RATE_RAD_S)
        if self._have_quat_msg:
            return  # the quaternion is the better source of the same thing (checked all the same)
        if self._stale(self._att, float(msg.time_boot_ms) / 1000.0):
            return
        q = frames.quat_from_euler(float(msg.roll), float(msg.pitch), float(msg.yaw))
        self._att = (
            float(msg.time_boot_ms) / 1000.0,
            (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
        )
        self._fresh["att"] = True
        self._maybe_publish(now)

    def _on_highres_imu(self, msg: Any, now: float) -> None:
        f = (float(msg.xacc), float(msg.yacc), float(msg.zacc))
        _require_finite("specific force", f, PLAUSIBLE_SPECIFIC_FORCE_M_S2)
        if self._stale(self._imu, float(msg.time_usec) / 1e6):
            return
        self._imu = (float(msg.time_usec) / 1e6, f)
        self._fresh["imu"] = True
        self._maybe_publish(now)

    def horizontal_accel_source(self) -> str:
        """``"velocity"`` or ``"imu"``: what the states' horizontal acceleration is made of.

        ``auto`` is ``velocity`` on PX4 (once its AUTOPILOT_VERSION says it is not the
        bundled SITL), ``imu`` elsewhere. Why PX4 (measured on its SITL against SIH's
        truth with ``python -m sitl.peers.px4_dhat``): the position loop flies PX4's EKF
        position, whose acceleration is its velocity's change, GPS corrections included;
        HIGHRES_IMU is one raw accelerometer sample (SIH's noise is largest on body y)
        rotated by the EKF's attitude, and it misses those corrections. Fed the IMU, the
        DOB put the difference (0.29 m/s² RMS at 0.03-0.5 Hz, 0.81 at 2-10 Hz, east) into
        the command as a disturbance of its own, and held worse than the cascade alone;
        fed the velocity's difference (a mean over the state period: a third of the
        noise) it holds better. Vertical stays the IMU's.
        """
        if self.accel_source != "auto":
            return self.accel_source
        info = self.info
        if self.autopilot is Autopilot.PX4 and info is not None and not info.bundled_sitl:
            return "velocity"
        return "imu"

    def _stale(self, held: tuple[Any, ...] | None, t_s: float) -> bool:
        """A piece not newer than the one held (reordered, duplicated, re-sent): dropped, so a
        state never mixes pieces of different times. A big step back is a reboot, not stale."""
        if held is None or t_s > held[0] or t_s < held[0] - REBOOT_BACKSTEP_S:
            return False
        self.stale_pieces += 1
        return True

    def _maybe_publish(self, now: float) -> None:
        if self._pos is None or self._att is None:
            return
        need_imu = self._imu is not None
        if not need_imu:
            # HIGHRES_IMU usually follows position and attitude: give it a moment before
            # falling back to states without acceleration (a vehicle that never sends it).
            t_now = max(self._pos[0], self._att[0])
            if self._first_pair_t_s is None:
                self._first_pair_t_s = t_now
            if t_now - self._first_pair_t_s < IMU_GRACE_S:
                return
        if not (self._fresh["pos"] and self._fresh["att"] and (self._fresh["imu"] or not need_imu)):
            return
        t_pos, pos, vel = self._pos
        t_att, q, rates = self._att
        t_s = max(t_pos, t_att)
        accel = (0.0, 0.0, 0.0)
        if self._imu is not None:
            t_imu, f = self._imu
            if t_imu < _MAX_BOOT_TIME_S:
                t_s = max(t_s, t_imu)
            accel = frames.inertial_accel_from_imu_floats(q, f)
        va = self._vel_accel
        if va is not None and va[0] == t_pos and self.horizontal_accel_source() == "velocity":
            accel = (va[1][0], va[1][1], accel[2])
        state = VehicleState(
            t_s=t_s,
            position_ned_m=pos,
            velocity_ned_m_s=vel,
            q_wxyz=q,
            rates_frd_rad_s=rates,
            accel_ned_m_s2=accel,
        )
        self._fresh = {"pos": False, "att": False, "imu": False}
        self._state = state
        self._state_mono = now
        self._recent.append(state)
        self.status.last_telemetry_mono_s = now
        hook = self.state_hook
        if hook is not None:
            try:
                hook(state, now)
            except Exception:  # the hook must never break the link
                log.exception("state hook %r failed", hook)
        self._state_event = self._pulse(self._state_event)
        self.emit(state)

    def _confirm_jump(self, t_s: float) -> bool:
        c = self._jump_candidates
        if c and not c[-1] < t_s <= c[-1] + REBOOT_BACKSTEP_S:
            c.clear()  # not a timeline: start again
        c.append(t_s)
        if len(c) >= TIME_JUMP_CONFIRM:
            c.clear()
            return True
        return False

    def _on_reboot(self, old_t_s: float, new_t_s: float, now: float) -> None:
        """The vehicle's clock went back: forget the old pieces, tell the listeners."""
        self.reboots += 1
        log.warning("vehicle clock went back from %.3f s to %.3f s: the vehicle rebooted", old_t_s, new_t_s)
        self._pos = self._att = self._imu = None
        self._vel_accel = None
        self._first_pair_t_s = None
        self._fresh = {"pos": False, "att": False, "imu": False}
        self._state = None
        self._state_mono = float("nan")
        self._recent.clear()
        self.info = None
        self.emit(VehicleRebooted(now, old_t_s, new_t_s))

    def _on_autopilot_version(self, msg: Any, now: float) -> None:
        vendor, product = int(msg.vendor_id), int(msg.product_id)
        self.info = VehicleInfo(
            system_id=self.target_system, vendor_id=vendor, product_id=product,
            flight_sw_version=int(msg.flight_sw_version), uid=int(msg.uid),
            capabilities=int(msg.capabilities), bundled_sitl=is_bundled_sitl(vendor, product),
            uid2=uid2_bytes(getattr(msg, "uid2", None)),
        )
        self._info_event = self._pulse(self._info_event)
        self.emit(self.info)

    def _on_debug_vect(self, msg: Any, now: float) -> None:
        name = msg.name
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        name = str(name).rstrip("\x00")
        if name == "WIND_VEL":
            self._on_wind_velocity_truth(msg)
            return
        if name != "WIND_TRUE":
            return
        accel = (float(msg.x), float(msg.y), float(msg.z))
        _require_finite("true wind", accel, PLAUSIBLE_SPECIFIC_FORCE_M_S2)
        truth = WindTruth(t_s=float(msg.time_usec) / 1e6, accel_ned_m_s2=accel)
        self._truth = truth
        self.emit(truth)

    def _on_wind_velocity_truth(self, msg: Any) -> None:
        """The bundled SITL's DEBUG_VECT "WIND_VEL" (true air velocity, m/s NED): an event."""
        vel = (float(msg.x), float(msg.y), float(msg.z))
        _require_finite("true air velocity", vel, PLAUSIBLE_AIR_SPEED_M_S)
        self.emit(WindVelocityTruth(t_s=float(msg.time_usec) / 1e6, velocity_ned_m_s=vel))

    def _on_wind(self, msg: Any, now: float) -> None:
        """ArduPilot's WIND (168): direction the wind comes FROM (deg; its sender gives
        ``atan2(-wind.y, -wind.x)``, so in (-180, 180]), speed (m/s; ArduPilot's is the 3-D
        length), vertical speed. Emitted as :class:`AutopilotWind`, the direction in [0, 360)."""
        from_deg, speed, vz = float(msg.direction), float(msg.speed), float(msg.speed_z)
        _require_finite("wind", (from_deg, speed, vz), PLAUSIBLE_AIR_SPEED_M_S * 10.0)
        h = math.sqrt(max(speed * speed - vz * vz, 0.0))  # the horizontal part of the 3-D length
        rad = math.radians(from_deg)
        vel = (-h * math.cos(rad), -h * math.sin(rad), vz)
        self.emit(AutopilotWind(t_mono_s=now, t_s=math.nan, velocity_ned_m_s=vel, speed_m_s=h,
                                from_deg=from_deg % 360.0, source="WIND"))

    def _on_wind_cov(self, msg: Any, now: float) -> None:
        """PX4's WIND_COV (231): the air velocity (m/s, NED) and its horizontal variability."""
        vel = (float(msg.wind_x), float(msg.wind_y), float(msg.wind_z))
        _require_finite("wind", vel, PLAUSIBLE_AIR_SPEED_M_S)
        var_h = float(msg.var_horiz)
        speed = math.hypot(vel[0], vel[1])
        from_deg = math.degrees(math.atan2(-vel[1], -vel[0])) % 360.0
        self.emit(AutopilotWind(t_mono_s=now, t_s=float(msg.time_usec) / 1e6, velocity_ned_m_s=vel,
                                speed_m_s=speed, from_deg=from_deg, source="WIND_COV",
                                var_horiz_m2_s2=var_h if math.isfinite(var_h) else math.nan))

    def _on_statustext(self, msg: Any, now: float) -> None:
        text = msg.text
        if isinstance(text, bytes):
            text = text.decode("utf-8", "replace")
        st = StatusText(t_mono_s=now, severity=int(msg.severity), text=str(text).rstrip("\x00"))
        self.statustexts.append(st)
        self._text_event = self._pulse(self._text_event)
        log.info("vehicle says: %s", st.text)
        self.emit(st)

    def _on_command_ack(self, msg: Any, now: float) -> None:
        target = int(getattr(msg, "target_system", 0) or 0)
        if target not in (0, self.own_system) and self.own_system:
            return
        self._acks[int(msg.command)] = (now, msg)
        self._ack_event = self._pulse(self._ack_event)

    def _on_extended_sys_state(self, msg: Any, now: float) -> None:
        landed = LandedState(int(msg.landed_state))  # ValueError for a value MAVLink has not: counted
        self._vstatus = dataclasses.replace(self._vstatus, landed_state=landed)

    def _on_sys_status(self, msg: Any, now: float) -> None:
        volt = float(msg.voltage_battery)
        pct = float(msg.battery_remaining)
        self._vstatus = dataclasses.replace(
            self._vstatus,
            battery_voltage_v=volt / 1000.0 if volt not in (0xFFFF, -1) else float("nan"),
            battery_remaining_pct=pct if pct >= 0 else float("nan"),
        )

    @property
    def params_bytewise(self) -> bool:
        """True when the vehicle sends integer parameters as their bytes (PX4), not cast.

        From AUTOPILOT_VERSION's capabilities when known; ArduPilot sets both the BYTEWISE
        and the C_CAST bits, and casts, so C_CAST wins. Without it: PX4 is bytewise.
        """
        if self.info is not None and self.info.capabilities & (
                MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST):
            return not self.info.capabilities & MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        return self.autopilot is Autopilot.PX4

    def _on_param_value(self, msg: Any, now: float) -> None:
        name = msg.param_id
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        name = str(name).rstrip("\x00")
        ptype = int(getattr(msg, "param_type", MAV_PARAM_TYPE_REAL32))
        value = decode_param(float(msg.param_value), ptype, self.params_bytewise)
        _require_finite(f"parameter {name}", (value,))
        self.param_types[name] = ptype
        self.params[name] = value
        self._param_event = self._pulse(self._param_event)

    # -- views ---------------------------------------------------------------------

    @property
    def snapshot(self) -> Snapshot:
        return Snapshot(state=self._state, status=self._vstatus, truth=self._truth, t_mono_s=self._state_mono)

    @property
    def link_status(self) -> LinkStatus:
        now = self.clock()
        st = self.status
        if math.isfinite(self._last_hb_mono):
            st.heartbeat_age_s = now - self._last_hb_mono
            st.connected = st.heartbeat_age_s < CONNECTED_TIMEOUT_S
        if now - self._rate_window_start >= 2.0:
            # nothing arrived for a while: the rate is falling, say so
            st.messages_per_s = self._rate_window_count / (now - self._rate_window_start)
        return st

    # -- waiting -------------------------------------------------------------------

    async def _wait(self, get_event: Callable[[], asyncio.Event], deadline: float) -> bool:
        """Wait for the current event (fetched now) until ``deadline``; False on timeout."""
        remaining = deadline - self.clock()
        if remaining <= 0:
            return False
        # asyncio.timeout, not wait_for: 3.11's wait_for can swallow a cancellation that
        # races with the event being set, leaving a task that cannot be stopped.
        try:
            async with asyncio.timeout(remaining):
                await get_event().wait()
        except TimeoutError:
            return False
        return True

    async def next_state(self, after_t_s: float, timeout_s: float) -> VehicleState:
        deadline = self.clock() + timeout_s
        while True:
            state = self._state
            if state is not None and state.t_s > after_t_s:
                return state
            if not await self._wait(lambda: self._state_event, deadline):
                age = self.clock() - self._state_mono if math.isfinite(self._state_mono) else float("inf")
                raise TelemetryTimeout(
                    f"no new vehicle state after t={after_t_s:.3f} s within {timeout_s:.3f} s "
                    f"(last state {age:.2f} s ago, link {self.url})"
                )

    def states_since(self, after_t_s: float) -> list[VehicleState]:
        """Every state newer than ``after_t_s`` still held (the last :data:`RECENT_STATES`),
        oldest first: several may arrive in one burst (a TCP chunk, a sped-up SITL)."""
        return [s for s in self._recent if s.t_s > after_t_s]

    async def wait_heartbeat(self, timeout_s: float) -> Heartbeat:
        deadline = self.clock() + timeout_s
        while self.heartbeat is None:
            if not await self._wait(lambda: self._hb_event, deadline):
                raise ConnectTimeout(self.describe_timeout(timeout_s))
        return self.heartbeat

    async def wait_heartbeat_where(self, pred: Callable[[Heartbeat], bool], timeout_s: float) -> bool:
        deadline = self.clock() + timeout_s
        while True:
            hb = self.heartbeat
            if hb is not None and pred(hb):
                return True
            if not await self._wait(lambda: self._hb_event, deadline):
                return False

    async def wait_info(self, timeout_s: float) -> VehicleInfo | None:
        """The vehicle's AUTOPILOT_VERSION, waiting up to ``timeout_s``; None if none came."""
        deadline = self.clock() + timeout_s
        while self.info is None:
            if not await self._wait(lambda: self._info_event, deadline):
                return None
        return self.info

    @property
    def other_autopilots(self) -> list[int]:
        """System ids of autopilots heard on the link besides the target."""
        return sorted(s for s in self.autopilots_heard if s != self.target_system)

    def describe_timeout(self, timeout_s: float) -> str:
        want = (f"system {self.target_system} component {self.target_component}" if self.target_system >= 0
                else f"any autopilot (component {self.target_component})")
        if not self._heard:
            heard = ("no message passed the signature check" if self.status.unsigned_rejected
                     or self.status.bad_signature else "nothing was received")
        else:
            parts = []
            for (sysid, compid), h in sorted(self._heard.items()):
                if compid < 0:
                    parts.append(f"a vehicle with system id {sysid}")
                    continue
                what = f"{h.count} messages from {sysid}/{compid}"
                if h.heartbeats:
                    what += f" ({h.heartbeats} heartbeats, type {h.mav_type}, autopilot {h.autopilot})"
                parts.append(what)
            heard = "heard " + "; ".join(parts)
            if not any(k[0] == self.target_system and k[1] in (self.target_component, -1) for k in self._heard):
                heard += (" (wrong system id? pass --system-id)" if self.target_system >= 0
                          else " (no autopilot heartbeat among them)")
            elif not self._heard[(self.target_system, self.target_component)].heartbeats:
                heard += " (but no heartbeat from the target)"
        st = self.status
        if st.unsigned_rejected or st.bad_signature:
            heard += (f"; signing refused {st.unsigned_rejected} unsigned and {st.bad_signature} wrongly signed "
                      "messages (does the vehicle have this key? 'hexdob-gcs signing setup' hands it over)")
        return f"no vehicle ({want}) on {self.url} within {timeout_s:g} s: {heard}"

    def ack_since(self, command: int, since_mono: float) -> Any | None:
        got = self._acks.get(command)
        if got is not None and got[0] >= since_mono:
            return got[1]
        return None

    async def wait_ack(self, command: int, since_mono: float, timeout_s: float) -> Any | None:
        deadline = self.clock() + timeout_s
        while True:
            ack = self.ack_since(command, since_mono)
            if ack is not None:
                return ack
            if not await self._wait(lambda: self._ack_event, deadline):
                return None

    def latest_text_since(self, since_mono: float) -> str:
        if self.statustexts and self.statustexts[-1].t_mono_s >= since_mono:
            return self.statustexts[-1].text
        return ""

    async def reason_since(self, since_mono: float, grace_s: float = 0.15) -> str:
        """The latest STATUSTEXT since ``since_mono``, waiting ``grace_s`` for a late one."""
        text = self.latest_text_since(since_mono)
        if text:
            return text
        await self._wait(lambda: self._text_event, self.clock() + grace_s)
        return self.latest_text_since(since_mono)

    async def wait_param(self, name: str, since_value_event: bool, timeout_s: float) -> float | None:
        deadline = self.clock() + timeout_s
        if since_value_event:
            self.params.pop(name, None)
        while name not in self.params:
            if not await self._wait(lambda: self._param_event, deadline):
                return None
        return self.params[name]

    async def command_outcome(
        self, command: int, name: str, since_mono: float, ack: Any | None, tries: int
    ) -> CommandResult:
        """Turn an ACK (or its absence) into a CommandResult; raise CommandDenied if refused."""
        if ack is None:
            reason = await self.reason_since(since_mono, grace_s=0.0)
            raise CommandDenied(
                name, -1, f"no COMMAND_ACK after {tries} tries" + (f"; vehicle said: {reason}" if reason else "")
            )
        result = int(ack.result)
        if result == 0:
            cr = CommandResult(command=command, result=0)
            self.emit(cr)
            return cr
        reason = await self.reason_since(since_mono)
        cr = CommandResult(command=command, result=result, text=reason)
        self.emit(cr)
        raise CommandDenied(name, result, reason)

    def mode_text(self) -> str:
        hb = self.heartbeat
        if hb is None:
            return "no heartbeat"
        return mode_name(self.autopilot, hb.custom_mode)


def decode_param(wire: float, param_type: int, bytewise: bool) -> float:
    """A PARAM_VALUE's value: integer types reinterpreted from their bytes when ``bytewise``."""
    if bytewise and param_type in _INT_PARAM_FORMATS:
        fmt = _INT_PARAM_FORMATS[param_type]
        raw = struct.pack("<f", wire)[: struct.calcsize(fmt)]
        return float(struct.unpack(fmt, raw)[0])
    return wire


def encode_param(value: float, param_type: int, bytewise: bool) -> float:
    """The wire float of a parameter value (inverse of :func:`decode_param`)."""
    if bytewise and param_type in _INT_PARAM_FORMATS:
        fmt = _INT_PARAM_FORMATS[param_type]
        raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
        return float(struct.unpack("<f", raw)[0])
    return float(value)


def uid2_bytes(field: Any) -> bytes:
    """AUTOPILOT_VERSION.uid2 as bytes: pymavlink gives a list of ints, MAVSDK's JSON a
    list too; ``b""`` when absent (a MAVLink 1 message) or all zero (not reported)."""
    if field is None:
        return b""
    try:
        raw = field.encode("latin-1") if isinstance(field, str) else bytes(int(b) & 0xFF for b in field)
    except (TypeError, ValueError):
        return b""
    return raw if any(raw) else b""


def _require_finite(what: str, values: tuple[float, ...], limit: float = math.inf) -> None:
    """Finite, and within ``limit`` in magnitude: anything else is not a real vehicle's."""
    if -limit <= min(values) and max(values) <= limit and math.isfinite(sum(values)):
        return  # the usual case, in three builtin calls (NaN fails the sum)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"non-finite {what}: {values}")
    if any(abs(v) > limit for v in values):
        raise ValueError(f"implausible {what} (beyond ±{limit:g}): {values}")


_HANDLERS: dict[str, Callable[[TelemetryHub, Any, float], None]] = {
    "HEARTBEAT": TelemetryHub._on_heartbeat,
    "LOCAL_POSITION_NED": TelemetryHub._on_local_position,
    "ATTITUDE_QUATERNION": TelemetryHub._on_attitude_quaternion,
    "ATTITUDE": TelemetryHub._on_attitude,
    "HIGHRES_IMU": TelemetryHub._on_highres_imu,
    "DEBUG_VECT": TelemetryHub._on_debug_vect,
    "WIND": TelemetryHub._on_wind,
    "WIND_COV": TelemetryHub._on_wind_cov,
    "STATUSTEXT": TelemetryHub._on_statustext,
    "COMMAND_ACK": TelemetryHub._on_command_ack,
    "EXTENDED_SYS_STATE": TelemetryHub._on_extended_sys_state,
    "SYS_STATUS": TelemetryHub._on_sys_status,
    "PARAM_VALUE": TelemetryHub._on_param_value,
    "AUTOPILOT_VERSION": TelemetryHub._on_autopilot_version,
}

__all__ = ["COMMAND_NAMES", "FlightMode", "TelemetryHub"]
