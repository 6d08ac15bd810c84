"""Flight-log readers for ``identify``: attitude command and response on the vehicle clock.

Every reader returns an :class:`AttitudeLog`: roll/pitch command and roll/pitch response
(rad) with the **vehicle's** time stamps (s), never the ground station's receive time
(link jitter would be fitted as delay). Formats are recognised by their first bytes,
not by the file name:

``.tlog`` (MAVLink, this app, MAVProxy, QGroundControl, MAVSDK-based loggers)
    Response: ATTITUDE (or ATTITUDE_QUATERNION) from the vehicle, ``time_boot_ms``.
    Command, in order of preference:

    - SET_ATTITUDE_TARGET sent by a ground system when the log holds this app's own
      controller records (``DEBUG_VECT "DHAT"``): the whole chain the DOB sees, from
      the app's send to the response. When its ``time_boot_ms`` echoes the vehicle's
      stamps (this app stamps each target with the vehicle time of the state it answers,
      see :func:`_echoes_vehicle_time`), that is the target's time: the whole chain the DOB
      sees, exact against a lockstep SITL whatever the host's timing. Otherwise it is the
      sender's own clock, and
      each target is mapped to the vehicle clock through the log's 8-byte host time
      stamps (the same host clock for both directions): the vehicle time of the vehicle
      message received just before it plus the host time since, capped at the next
      one's (see :func:`_map_to_vehicle`). If
      the vehicle also echoes ATTITUDE_TARGET, the part of the delay between the send
      and the vehicle's own setpoint time stamp is reported (:attr:`send_to_setpoint_s`).
    - else ATTITUDE_TARGET from the vehicle (its echo of the setpoint, vehicle-stamped);
    - else SET_ATTITUDE_TARGET addressed to the vehicle from any ground system, mapped
      as above.

    The vehicle is the system sending ATTITUDE with an autopilot HEARTBEAT (the one with
    most ATTITUDE messages if several); ``system_id`` picks one.
``.ulg`` (PX4, through pyulog)
    ``vehicle_attitude_setpoint.q_d`` against ``vehicle_attitude.q``, both on the
    ``timestamp`` field (µs since boot).
``.bin`` (ArduPilot dataflash, through pymavlink's DFReader)
    ``GUIA.Roll/Pitch`` (the attitude targets the vehicle received from a ground station,
    when the log has them) else ``ATT.DesRoll/DesPitch``, against ``ATT.Roll/Pitch``
    (degrees), ``TimeUS``.

Bad input raises :class:`LogError` naming the file and the problem.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hexdob_gcs.frames import roll_pitch_from_quats as roll_pitch_from_quat  # rows of [w, x, y, z]
from hexdob_gcs.tlog import (
    TlogFrames,
    debug_vect_name,
    decode_packet,
    looks_like_tlog,
    new_parser,
    packet_message_id,
    packet_source_system,
)

FloatArray = NDArray[np.float64]

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
#: SET_ATTITUDE_TARGET / ATTITUDE_TARGET type_mask bit: attitude ignored.
ATTITUDE_IGNORE = 128


class LogError(Exception):
    """A log that cannot be used: the message names the file, the problem and the fix."""

    def __init__(self, path: str | Path, message: str) -> None:
        self.path = str(path)
        super().__init__(f"{path}: {message}")


@dataclass(frozen=True)
class AttitudeLog:
    """Roll/pitch command and response of one log, on the vehicle clock (s, rad)."""

    path: str
    fmt: str
    command_source: str
    response_source: str
    t_cmd_s: FloatArray
    roll_cmd_rad: FloatArray
    pitch_cmd_rad: FloatArray
    t_att_s: FloatArray
    roll_rad: FloatArray
    pitch_rad: FloatArray
    vehicle_system: int | None = None
    send_to_setpoint_s: float | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)
    #: the identify steps flown (their ``EXCITE`` markers): ``(t0_s, t1_s)`` on the
    #: vehicle clock, completed steps only; empty for a log without them
    excite_spans: tuple[tuple[float, float], ...] = ()
    #: the manoeuvres of those steps (``EXC_AXIS`` markers): ``(axis, t0_s, t1_s)``
    manoeuvres: tuple[tuple[str, float, float], ...] = ()

    def axis(self, name: str) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(t_cmd_s, cmd_rad, t_att_s, att_rad)`` of ``"roll"`` or ``"pitch"``."""
        if name == "roll":
            return self.t_cmd_s, self.roll_cmd_rad, self.t_att_s, self.roll_rad
        if name == "pitch":
            return self.t_cmd_s, self.pitch_cmd_rad, self.t_att_s, self.pitch_rad
        raise ValueError(f"axis must be roll or pitch, got {name!r}")


#: The identify step's markers (:meth:`hexdob_gcs.tlog.TlogWriter.write_marker`): EXCITE
#: 1 start / 0 end / −1 aborted, EXC_AXIS 1 roll / 2 pitch at a manoeuvre's start, 0 at its end.
AXIS_OF_CODE = {1: "roll", 2: "pitch"}


def excitation_from_markers(marks: Sequence[tuple[float, str, float]]
                            ) -> tuple[tuple[tuple[float, float], ...], tuple[tuple[str, float, float], ...], int]:
    """The identify steps and their manoeuvres from ``(t_s, name, value)`` markers in time order.

    Returns ``(spans, manoeuvres, aborted)``: the completed steps' ``(t0_s, t1_s)``, the
    manoeuvres inside them ``(axis, t0_s, t1_s)``, and how many aborted steps were left
    out (in-flight identification fits no aborted step either). The in-flight fit
    (:mod:`hexdob_gcs.flight.autoid`) and ``identify`` on the flight's log read the same
    markers through this one function.
    """
    spans: list[tuple[float, float]] = []
    mans: list[tuple[str, float, float]] = []
    aborted = 0
    start: float | None = None
    step_mans: list[tuple[str, float, float]] = []
    open_man: tuple[str, float] | None = None
    for t, name, v in marks:
        code = int(round(v))
        if name == "EXCITE":
            if code == 1:
                start, step_mans, open_man = t, [], None
            elif start is not None:
                if open_man is not None:
                    step_mans.append((open_man[0], open_man[1], t))
                if code == 0:
                    spans.append((start, t))
                    mans += step_mans
                else:
                    aborted += 1
                start, open_man = None, None
        elif name == "EXC_AXIS" and start is not None:
            if open_man is not None:
                step_mans.append((open_man[0], open_man[1], t))
                open_man = None
            if code in AXIS_OF_CODE:
                open_man = (AXIS_OF_CODE[code], t)
    return tuple(spans), tuple(mans), aborted


def sniff_format(path: str | Path) -> str:
    """``"tlog"``, ``"ulog"`` or ``"dataflash"`` from the first bytes; :class:`LogError` else."""
    p = Path(path)
    if not p.is_file():
        raise LogError(p, "no such log file")
    with open(p, "rb") as f:
        head = f.read(16)
    if len(head) == 0:
        raise LogError(p, "the file is empty")
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    if looks_like_tlog(head):
        return "tlog"
    raise LogError(p, "not a flight log this tool reads (expected a MAVLink .tlog, a PX4 .ulg "
                   "or an ArduPilot dataflash .bin; the first bytes match none of them)")


def read_log(path: str | Path, system_id: int | None = None) -> AttitudeLog:
    """Read any supported log (see the module docstring)."""
    fmt = sniff_format(path)
    if fmt == "ulog":
        return read_ulog(path)
    if fmt == "dataflash":
        return read_dataflash(path)
    return read_tlog(path, system_id)


# ---------------------------------------------------------------------------------------
# .tlog
# ---------------------------------------------------------------------------------------


def _scan_tlog(path: Path) -> tuple[list[tuple[float, Any]], int]:
    """Decoded ``(host_time_s, msg)`` in file order and the number of trailing bytes that
    did not form a whole record (a truncated file).

    Only the messages identification reads are decoded (parsing every record is most of
    the cost), picked by the id in their header; after a sender's first ``DHAT`` its other
    DEBUG_VECT are skipped (one says it is this app).
    """
    frames = TlogFrames(path.read_bytes())
    parser = new_parser()
    out: list[tuple[float, Any]] = []
    dhat_seen: set[int] = set()
    for t_us, raw in frames:
        mid = packet_message_id(raw)
        if mid not in _WANTED_IDS:
            continue
        if mid == _DEBUG_VECT_ID and packet_source_system(raw) in dhat_seen:
            continue
        for m in decode_packet(parser, raw):
            if mid == _DEBUG_VECT_ID and debug_vect_name(m) == "DHAT":
                dhat_seen.add(m.get_srcSystem())
            out.append((t_us * 1e-6, m))
    return out, frames.tail_bytes


# HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
# SET_ATTITUDE_TARGET, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED, DEBUG_VECT
_WANTED_IDS = frozenset((0, 30, 31, 32, 33, 82, 83, 85, 250, 251))
_DEBUG_VECT_ID = 250
_MARKERS = ("EXCITE", "EXC_AXIS")
_VEHICLE_TIMED = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ATTITUDE_TARGET",
                  "GLOBAL_POSITION_INT", "POSITION_TARGET_LOCAL_NED")


def _choose_vehicle(path: Path, records: list[tuple[float, Any]], system_id: int | None) -> int:
    att: Counter[int] = Counter()
    autopilot: set[int] = set()
    for _, m in records:
        kind = m.get_type()
        if kind in ("ATTITUDE", "ATTITUDE_QUATERNION"):
            att[m.get_srcSystem()] += 1
        elif kind == "HEARTBEAT" and m.autopilot != MAV_AUTOPILOT_INVALID and m.type != MAV_TYPE_GCS:
            autopilot.add(m.get_srcSystem())
    if system_id is not None:
        if att[system_id] == 0:
            seen = ", ".join(f"system {s}: {c}" for s, c in att.most_common()) or "none"
            raise LogError(path, f"--system-id {system_id}: that system sent no ATTITUDE or "
                           f"ATTITUDE_QUATERNION (attitude messages by system: {seen})")
        return system_id
    if not att:
        raise LogError(path, "no ATTITUDE or ATTITUDE_QUATERNION messages: the vehicle's "
                       "attitude was not logged (stream ATTITUDE at 50 Hz or more)")
    cands = [(c, s) for s, c in att.items() if s in autopilot] or [(c, s) for s, c in att.items()]
    return max(cands)[1]


def _mapper(records: list[tuple[float, Any]], vehicle: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """File index, host time and vehicle time of every vehicle-stamped message.

    A message's ``time_boot_ms`` is the time of the sample it carries, and some samples
    are older than others already sent (PX4: GLOBAL_POSITION_INT and ATTITUDE_TARGET lag
    ATTITUDE by a few ms to tens of ms), so the vehicle time is the latest stamp seen so
    far in the file: the best bound on the vehicle's clock when the message arrived.
    """
    idx, host, veh = [], [], []
    for i, (h, m) in enumerate(records):
        if m.get_srcSystem() == vehicle and m.get_type() in _VEHICLE_TIMED:
            idx.append(i)
            host.append(h)
            veh.append(m.time_boot_ms * 1e-3)
    return np.asarray(idx, float), np.asarray(host, float), np.maximum.accumulate(np.asarray(veh, float))


def _map_to_vehicle(send_idx: FloatArray, send_host: FloatArray, vidx: FloatArray,
                    vhost: FloatArray, vtime: FloatArray) -> FloatArray:
    """Vehicle time of each send: the vehicle time of the last vehicle message before it
    in the file plus the host time elapsed since that message, capped at the vehicle time
    of the next vehicle message.

    That is exact when the vehicle's clock runs at the host's rate (real hardware: the
    result is the vehicle time the send is seen at, less the downlink latency), and off by
    only the app's own latency against a lockstep SITL, whose clock stands still until the
    target arrives. (Against a SITL running K times faster than real time it is early by
    at most one telemetry interval.)
    """
    j = np.searchsorted(vidx, send_idx, side="left")  # first vehicle message after the send
    lo = np.clip(j - 1, 0, vidx.size - 1)
    hi = np.clip(j, 0, vidx.size - 1)
    t_lo, t_hi = vtime[lo], vtime[hi]
    elapsed = np.clip(send_host - vhost[lo], 0.0, None)
    t = t_lo + np.minimum(elapsed, np.maximum(t_hi - t_lo, 0.0))
    t = np.where(j == 0, vtime[0], t)  # before the first vehicle message: hold it
    return np.asarray(np.where(j >= vidx.size, t_lo + elapsed, t), dtype=float)


#: Fraction of a sender's targets whose ``time_boot_ms`` must match a vehicle stamp already
#: seen (within :data:`ECHO_TOL_S`) for the log to count as stamped on the vehicle clock.
ECHO_FRACTION = 0.95
ECHO_TOL_S = 1.5e-3
#: An echoed stamp answers a state at most this old (s) behind the latest vehicle stamp
#: logged before the send (the app answers the newest state it has).
ECHO_MAX_AGE_S = 0.1


def _echoes_vehicle_time(send_idx: FloatArray, stamp_s: FloatArray, records: list[tuple[float, Any]],
                         vehicle: int) -> bool:
    """True when the sender stamps its targets with the vehicle time of the state each
    answers (this app does; the bundled SITL's lockstep echo needs it): nearly every stamp
    equals, to the millisecond, a vehicle stamp of a message logged before it, and is
    neither ahead of the vehicle's latest stamp nor older than :data:`ECHO_MAX_AGE_S`.

    A sender on its own clock (MAVSDK, QGroundControl, a script) fails the test: a clock
    more than :data:`ECHO_MAX_AGE_S` behind is too old, one ahead is ahead, and one running
    at the vehicle's rate a little behind meets a vehicle stamp within the tolerance only
    when its phase happens to match the vehicle's, for a fraction of its sends well below
    :data:`ECHO_FRACTION` on a real vehicle's irregular stamps.
    """
    if send_idx.size < 2:
        return False
    idx, veh = [], []
    for i, (_, m) in enumerate(records):
        if m.get_srcSystem() != vehicle:
            continue
        t = getattr(m, "time_boot_ms", None)
        if t is None:
            tu = getattr(m, "time_usec", None)
            t = tu * 1e-3 if isinstance(tu, int) and tu < 2**40 else None  # µs since boot, not Unix time
        if isinstance(t, (int, float)):
            idx.append(i)
            veh.append(float(t) * 1e-3)
    if not veh:
        return False
    vidx = np.asarray(idx, float)
    vt = np.asarray(veh, float)
    j = np.searchsorted(vidx, send_idx, side="left") - 1  # last vehicle message before each send
    ok = j >= 0
    latest = np.maximum.accumulate(vt)[np.clip(j, 0, None)]
    ok &= (stamp_s <= latest + ECHO_TOL_S) & (stamp_s >= latest - ECHO_MAX_AGE_S)
    sv = np.sort(vt)
    k = np.clip(np.searchsorted(sv, stamp_s), 1, sv.size - 1) if sv.size > 1 else np.zeros(stamp_s.size, int)
    near = np.minimum(np.abs(sv[k] - stamp_s), np.abs(sv[np.clip(k - 1, 0, None)] - stamp_s))
    ok &= near <= ECHO_TOL_S
    return bool(np.mean(ok) >= ECHO_FRACTION)


def _late_answers(stamp_s: FloatArray) -> NDArray[np.bool_]:
    """Targets whose echoed stamp is up to :data:`ECHO_MAX_AGE_S` older than one sent
    before them. A bigger step back is a reboot, left for the stream check to report."""
    late = np.zeros(stamp_s.size, dtype=bool)
    hi = -math.inf
    for k, t in enumerate(stamp_s.tolist()):
        if t < hi and hi - t <= ECHO_MAX_AGE_S:
            late[k] = True
        else:
            hi = t
    return late


def _lag_xcorr(t_a: FloatArray, a: FloatArray, t_b: FloatArray, b: FloatArray,
               max_lag_s: float = 0.5) -> float | None:
    """Delay of b behind a (s) from the cross-correlation of their increments on a 1 ms grid."""
    lo, hi = max(t_a[0], t_b[0]), min(t_a[-1], t_b[-1])
    if hi - lo < 2.0:
        return None
    dt = 1e-3
    grid = np.arange(lo, hi, dt)
    ka = np.clip(np.searchsorted(t_a, grid, side="right") - 1, 0, t_a.size - 1)
    kb = np.clip(np.searchsorted(t_b, grid, side="right") - 1, 0, t_b.size - 1)
    da = np.diff(a[ka])
    db = np.diff(b[kb])
    if not (np.any(da) and np.any(db)):
        return None
    n = int(max_lag_s / dt)
    from scipy import signal

    c = signal.correlate(db, da, mode="full", method="fft")
    mid = da.size - 1
    seg = c[mid:mid + n + 1]
    k = int(np.argmax(seg))
    if 0 < k < seg.size - 1:
        c0, c1, c2 = seg[k - 1], seg[k], seg[k + 1]
        den = c0 - 2 * c1 + c2
        off = 0.5 * (c0 - c2) / den if den != 0 else 0.0
        return float((k + off) * dt)
    return float(k * dt)


@dataclass
class _TlogStreams:
    """What :func:`read_tlog` collects from the records, by stream (vehicle time, s)."""

    att_t: list[float] = field(default_factory=list)
    att_rp: list[tuple[float, float]] = field(default_factory=list)
    quat_t: list[float] = field(default_factory=list)
    quat_q: list[list[float]] = field(default_factory=list)
    echo_t: list[float] = field(default_factory=list)  # the vehicle's ATTITUDE_TARGET
    echo_q: list[list[float]] = field(default_factory=list)
    #: per ground system: (file index, host time s, q, time_boot_ms as s) of each SET_ATTITUDE_TARGET
    sent: dict[int, list[tuple[int, float, list[float], float]]] = field(
        default_factory=lambda: defaultdict(list))
    app_systems: set[int] = field(default_factory=set)  # senders of this app's DHAT records
    markers: list[tuple[int, float, str, float]] = field(default_factory=list)  # (sender, t_s, name, value)


def _collect(records: list[tuple[float, Any]], vehicle: int) -> _TlogStreams:
    st = _TlogStreams()
    for i, (h, m) in enumerate(records):
        kind = m.get_type()
        src = m.get_srcSystem()
        if src == vehicle:
            if kind == "ATTITUDE":
                st.att_t.append(m.time_boot_ms * 1e-3)
                st.att_rp.append((m.roll, m.pitch))
            elif kind == "ATTITUDE_QUATERNION":
                st.quat_t.append(m.time_boot_ms * 1e-3)
                st.quat_q.append([m.q1, m.q2, m.q3, m.q4])
            elif kind == "ATTITUDE_TARGET" and not (m.type_mask & ATTITUDE_IGNORE):
                st.echo_t.append(m.time_boot_ms * 1e-3)
                st.echo_q.append(list(m.q))
        elif kind == "SET_ATTITUDE_TARGET" and m.target_system in (0, vehicle) \
                and not (m.type_mask & ATTITUDE_IGNORE):
            st.sent[src].append((i, h, list(m.q), m.time_boot_ms * 1e-3))
        elif kind == "DEBUG_VECT" and debug_vect_name(m) == "DHAT":
            st.app_systems.add(src)
        elif kind == "NAMED_VALUE_FLOAT" and debug_vect_name(m) in _MARKERS:
            st.markers.append((src, m.time_boot_ms * 1e-3, debug_vect_name(m), float(m.value)))
    return st


def _response(p: Path, st: _TlogStreams, vehicle: int) -> tuple[FloatArray, FloatArray, FloatArray, str]:
    """``(t_s, roll_rad, pitch_rad, source)`` of the vehicle's attitude: ATTITUDE, else
    ATTITUDE_QUATERNION."""
    if st.att_t:
        rp = np.asarray(st.att_rp)
        return (np.asarray(st.att_t), rp[:, 0], rp[:, 1],
                f"ATTITUDE from system {vehicle} (time_boot_ms)")
    if st.quat_t:
        roll, pitch = roll_pitch_from_quat(np.asarray(st.quat_q))
        return (np.asarray(st.quat_t), roll, pitch,
                f"ATTITUDE_QUATERNION from system {vehicle} (time_boot_ms)")
    # _choose_vehicle guarantees one of them
    raise LogError(p, f"no attitude messages from system {vehicle}")


def _sender(st: _TlogStreams) -> int | None:
    """The ground system whose targets are the command: this app's if it logged its
    controller, else the one that sent most; None when nobody sent any."""
    if not st.sent:
        return None
    own = [s for s in st.sent if s in st.app_systems]
    return max(own or list(st.sent), key=lambda s: len(st.sent[s]))


@dataclass
class _Command:
    t_s: FloatArray
    roll_rad: FloatArray
    pitch_rad: FloatArray
    source: str
    send_to_setpoint_s: float | None = None


def _echoed_command(s_stamp: FloatArray, rc: FloatArray, pc: FloatArray, sender: int,
                    notes: list[str]) -> _Command:
    """The targets at the vehicle time of the state each answers (their own stamps)."""
    # a target answering an older state than one already sent (the loop's first
    # periods, a re-sent state) came after it: the vehicle flew the newer one first
    late = _late_answers(s_stamp)
    if np.any(late):
        notes.append(f"{int(late.sum())} target(s) answering an older state than one sent "
                     "before them: dropped")
        keep = ~late
        s_stamp, rc, pc = s_stamp[keep], rc[keep], pc[keep]
    notes.append("the targets carry the vehicle time of the state they answer: the fitted "
                 "delay is the whole chain the DOB sees (downlink, the app, uplink, the "
                 "vehicle's loop), and does not depend on the host's timing")
    return _Command(s_stamp, rc, pc, f"SET_ATTITUDE_TARGET from system {sender}, each at the vehicle time of "
                    "the state it answers (its time_boot_ms echoes the vehicle's stamps)")


def _sent_command(p: Path, records: list[tuple[float, Any]], vehicle: int, sender: int, st: _TlogStreams,
                  notes: list[str]) -> _Command:
    """The SET_ATTITUDE_TARGET of ``sender`` on the vehicle clock (module docstring)."""
    rows = st.sent[sender]
    if len(rows) < 2:
        raise LogError(p, f"only {len(rows)} SET_ATTITUDE_TARGET from system {sender}")
    s_idx = np.asarray([r[0] for r in rows], float)
    s_host = np.asarray([r[1] for r in rows], float)
    s_stamp = np.asarray([r[3] for r in rows], float)
    rc, pc = roll_pitch_from_quat(np.asarray([r[2] for r in rows]))
    if _echoes_vehicle_time(s_idx, s_stamp, records, vehicle):
        cmd = _echoed_command(s_stamp, rc, pc, sender, notes)
    else:
        vidx, vhost, vtime = _mapper(records, vehicle)
        cmd = _Command(_map_to_vehicle(s_idx, s_host, vidx, vhost, vtime), rc, pc,
                       f"SET_ATTITUDE_TARGET from system {sender}, mapped to the vehicle clock through "
                       "the log's host time stamps")
    if st.echo_t:
        te = np.asarray(st.echo_t)
        re_, _ = roll_pitch_from_quat(np.asarray(st.echo_q))
        order = np.argsort(cmd.t_s, kind="stable")
        cmd.send_to_setpoint_s = _lag_xcorr(cmd.t_s[order], cmd.roll_rad[order], te, re_)
        if cmd.send_to_setpoint_s is not None:
            notes.append(f"the vehicle's ATTITUDE_TARGET follows the app's send by "
                         f"{cmd.send_to_setpoint_s * 1e3:.1f} ms (part of the fitted delay)")
    return cmd


def _command(p: Path, records: list[tuple[float, Any]], vehicle: int, st: _TlogStreams,
             notes: list[str]) -> _Command:
    """The attitude command, in the order of preference of the module docstring."""
    sender = _sender(st)
    if sender is not None and (sender in st.app_systems or not st.echo_t):
        return _sent_command(p, records, vehicle, sender, st, notes)
    if st.echo_t:
        rc, pc = roll_pitch_from_quat(np.asarray(st.echo_q))
        if st.sent:
            notes.append("SET_ATTITUDE_TARGET from other systems present; the vehicle's echo is used")
        return _Command(np.asarray(st.echo_t), rc, pc,
                        f"ATTITUDE_TARGET from system {vehicle} (the autopilot's echo, time_boot_ms)")
    kinds = Counter(m.get_type() for _, m in records)
    raise LogError(p, "no attitude commands: neither ATTITUDE_TARGET from the vehicle nor "
                   f"SET_ATTITUDE_TARGET to system {vehicle} is in the log (it holds "
                   f"{', '.join(f'{k} {v}' for k, v in kinds.most_common(8))})")


def read_tlog(path: str | Path, system_id: int | None = None) -> AttitudeLog:
    """Attitude command and response from a MAVLink ``.tlog`` (see the module docstring)."""
    p = Path(path)
    records, tail = _scan_tlog(p)
    notes: list[str] = []
    if not records:
        raise LogError(p, "no MAVLink messages could be decoded: the file is truncated or not a tlog")
    if tail:
        notes.append(f"the last {tail} bytes are not a whole record (file truncated); ignored")
    vehicle = _choose_vehicle(p, records, system_id)
    st = _collect(records, vehicle)
    t_att, roll, pitch, response = _response(p, st, vehicle)
    cmd = _command(p, records, vehicle, st, notes)
    # the app's markers (its tlog writer's own system id, not always the link's)
    marks = [(t, name, v) for src, t, name, v in st.markers if src != vehicle]
    spans, mans, aborted = excitation_from_markers(marks)
    if aborted:
        notes.append(f"{aborted} aborted identify step(s) in the log: not used")
    return AttitudeLog(str(p), "tlog", cmd.source, response, cmd.t_s, cmd.roll_rad, cmd.pitch_rad, t_att,
                       np.asarray(roll, float), np.asarray(pitch, float), vehicle, cmd.send_to_setpoint_s,
                       tuple(notes), spans, mans)


# ---------------------------------------------------------------------------------------
# .ulg
# ---------------------------------------------------------------------------------------


def read_ulog(path: str | Path) -> AttitudeLog:
    """PX4 ULog: ``vehicle_attitude_setpoint.q_d`` against ``vehicle_attitude.q``."""
    p = Path(path)
    try:
        from pyulog import ULog
    except ImportError:  # pragma: no cover - a declared dependency
        raise LogError(p, "reading .ulg needs pyulog (pip install pyulog)") from None
    try:
        ulog = ULog(str(p), ["vehicle_attitude", "vehicle_attitude_setpoint"])
    except Exception as exc:  # pyulog raises bare exceptions on corrupt files
        raise LogError(p, f"not a readable ULog ({type(exc).__name__}: {exc})") from None

    def topic(name: str) -> Any:
        try:
            return ulog.get_dataset(name, 0)
        except (KeyError, IndexError, ValueError):
            have = sorted({d.name for d in ulog.data_list})
            raise LogError(p, f"no {name} topic in the log (topics read: {', '.join(have) or 'none'}); "
                           "log it (SDLOG_PROFILE default includes it)") from None

    att = topic("vehicle_attitude")
    sp = topic("vehicle_attitude_setpoint")
    try:
        q = np.column_stack([att.data[f"q[{i}]"] for i in range(4)])
        qd = np.column_stack([sp.data[f"q_d[{i}]"] for i in range(4)])
    except KeyError as exc:
        raise LogError(p, f"ULog topic lacks the field {exc}") from None
    notes = []
    if ulog.file_corruption:
        notes.append("pyulog reports file corruption; the readable part is used")
    if ulog.dropouts:
        notes.append(f"{len(ulog.dropouts)} logger dropout(s)")
    roll, pitch = roll_pitch_from_quat(q)
    rc, pc = roll_pitch_from_quat(qd)
    return AttitudeLog(str(p), "ulog", "vehicle_attitude_setpoint.q_d (timestamp, us)",
                       "vehicle_attitude.q (timestamp, us)",
                       np.asarray(sp.data["timestamp"], float) * 1e-6, rc, pc,
                       np.asarray(att.data["timestamp"], float) * 1e-6, roll, pitch, None, None,
                       tuple(notes))


# ---------------------------------------------------------------------------------------
# ArduPilot dataflash .bin
# ---------------------------------------------------------------------------------------


#: fewer GUIA (guided attitude targets) than this and the log's ATT.DesRoll/DesPitch is the command
MIN_GUIDED_TARGETS = 50


def read_dataflash(path: str | Path) -> AttitudeLog:
    """ArduPilot dataflash: the command against ``ATT.Roll/Pitch`` (deg), all on ``TimeUS``.

    The command is ``GUIA.Roll/Pitch`` when the log holds the attitude targets a ground
    station sent (ArduCopter logs each one it takes in GUIDED / GUIDED_NOGPS: the target
    as the vehicle received it, the chain the DOB sees but the uplink), else
    ``ATT.DesRoll/DesPitch`` (the attitude controller's own target, after its input
    shaping: a model of the attitude controller alone, faster than what the DOB sees).
    """
    p = Path(path)
    from pymavlink import DFReader

    try:
        log = DFReader.DFReader_binary(str(p), zero_time_base=True)
    except Exception as exc:  # DFReader raises assorted errors on corrupt files
        raise LogError(p, f"not a readable dataflash log ({type(exc).__name__}: {exc})") from None
    att: list[tuple[float, float, float, float, float]] = []
    gui: list[tuple[float, float, float]] = []
    try:
        while True:
            m = log.recv_match(type=["ATT", "GUIA"])
            if m is None:
                break
            if m.get_type() == "ATT":
                att.append((m.TimeUS * 1e-6, m.DesRoll, m.Roll, m.DesPitch, m.Pitch))
            else:
                gui.append((m.TimeUS * 1e-6, m.Roll, m.Pitch))
    except Exception as exc:
        if not att:
            raise LogError(p, f"dataflash log unreadable ({type(exc).__name__}: {exc})") from None
    if len(att) < 2:
        raise LogError(p, "no ATT messages (attitude) in the dataflash log; enable LOG_BITMASK's "
                       "ATTITUDE_FAST or ATTITUDE_MED")
    a = np.asarray(att)
    d = math.pi / 180.0
    notes: list[str] = []
    if len(a) >= 2 and np.median(np.diff(a[:, 0])) > 0.02:
        notes.append(f"ATT is logged at {1 / np.median(np.diff(a[:, 0])):.0f} Hz: set LOG_BITMASK's "
                     "ATTITUDE_FAST for the attitude at the loop rate (a finer delay)")
    if len(gui) >= MIN_GUIDED_TARGETS:
        g = np.asarray(gui)
        return AttitudeLog(str(p), "dataflash", "GUIA.Roll/Pitch (the attitude targets received, TimeUS)",
                           "ATT.Roll/Pitch (TimeUS)", g[:, 0], g[:, 1] * d, g[:, 2] * d, a[:, 0],
                           a[:, 2] * d, a[:, 4] * d, notes=tuple(notes))
    return AttitudeLog(str(p), "dataflash", "ATT.DesRoll/DesPitch (TimeUS)", "ATT.Roll/Pitch (TimeUS)",
                       a[:, 0], a[:, 1] * d, a[:, 3] * d, a[:, 0].copy(), a[:, 2] * d, a[:, 4] * d,
                       notes=tuple(notes))
