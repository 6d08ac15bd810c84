"""MAVLink ``.tlog`` flight logs: writer and reader.

Format (the one QGroundControl, MAVProxy, MAVExplorer and ``mavlogdump.py`` read): a
sequence of records, each an 8-byte **big-endian** unsigned timestamp in microseconds
since the Unix epoch (wall clock at the ground station, when the packet was seen) followed
by one raw MAVLink packet (v1 or v2, exactly as on the wire). Both directions go in the
same file: packets from the vehicle (system 1) and the packets the app sent (its own
system id, 245 by default).

On top of the wire traffic the app logs what its controller computed, stamped with the
**vehicle time** of the state it was computed from (so a lockstep or sped-up SITL log
lines up with the vehicle's own messages):

=================  =================  ==============================================
message            name               content
=================  =================  ==============================================
DEBUG_VECT         ``DHAT``           d̂, disturbance estimate, NED x, y (m/s²), z = 0
DEBUG_VECT         ``U_R``            u_r, raw position-loop command, NED x, y (m/s²)
DEBUG_VECT         ``U``              u, command after DOB and saturation (m/s²)
DEBUG_VECT         ``SP_POS``         position setpoint NED (m)
DEBUG_VECT         ``POS``            position the controller used, NED (m)
NAMED_VALUE_FLOAT  ``DOB_ON``         1 when the DOB correction is applied
NAMED_VALUE_FLOAT  ``TILT_DEG``       commanded tilt (deg)
NAMED_VALUE_FLOAT  ``THRUST``         commanded normalized thrust (0..1)
NAMED_VALUE_FLOAT  ``WDOG``           watchdog level: 0 ok, 1 hold level, 2 stopped
NAMED_VALUE_FLOAT  ``EXCITE``         identify step (markers, not per period): 1 at its
                                      start, 0 at its end, −1 when it was aborted
NAMED_VALUE_FLOAT  ``EXC_AXIS``       one manoeuvre of it: 1 (roll) or 2 (pitch) at its
                                      start, 0 at its end
STATUSTEXT         (text)             the same markers in words, from the app's id
NAMED_VALUE_FLOAT  ``LNK_RTT``        link meter, once a second: TIMESYNC round trip
                                      (ms); ``LNK_DOWN``, ``LNK_UP`` one-way delays
                                      (ms), ``LNK_JIT`` jitter (ms), ``LNK_LOSS``
                                      frames lost (%), ``LNK_RX``, ``LNK_TX``
                                      throughput (kbit/s), ``LNK_REV`` its revision;
                                      a figure not measured is not written
STATUSTEXT         ``link: ...``      the link meter's estimate, when it moved
=================  =================  ==============================================

``DEBUG_VECT.time_usec`` and ``NAMED_VALUE_FLOAT.time_boot_ms`` carry the vehicle time.

Durability: records are written whole, the file is flushed at least every
``flush_interval_s`` (0.25 s), on :meth:`TlogWriter.close`, at interpreter exit
(``atexit``) and by the context manager on any exception including ``KeyboardInterrupt``.
A process killed hard loses at most the last flush interval; the reader tolerates a
truncated last record.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import struct
import time
import weakref
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Self

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.types import AttitudeTarget, ControlDiagnostics, LinkQuality, Setpoint, VehicleState

_TS = struct.Struct(">Q")
MAVLINK_V1_MAGIC = 0xFE
MAVLINK_V2_MAGIC = 0xFD

_open_writers: weakref.WeakSet[TlogWriter] = weakref.WeakSet()


def _flush_all_at_exit() -> None:
    for w in list(_open_writers):
        # best effort at interpreter exit: one broken file must not stop the others
        with contextlib.suppress(Exception):
            w.close()


atexit.register(_flush_all_at_exit)


def packet_length(buf: bytes | bytearray | memoryview, offset: int = 0) -> int | None:
    """Length in bytes of the MAVLink packet starting at ``buf[offset]``.

    Returns ``None`` when the byte there is not a MAVLink magic or the header is cut.
    """
    if offset >= len(buf):
        return None
    magic = buf[offset]
    if magic == MAVLINK_V2_MAGIC:
        if offset + 3 > len(buf):
            return None
        payload_len = buf[offset + 1]
        incompat = buf[offset + 2]
        return 10 + payload_len + 2 + (13 if incompat & 0x01 else 0)
    if magic == MAVLINK_V1_MAGIC:
        if offset + 2 > len(buf):
            return None
        return 6 + buf[offset + 1] + 2
    return None


def _name(text: str) -> bytes:
    b = text.encode("ascii")[:10]
    return b


class TlogWriter:
    """Append MAVLink packets with timestamps to a ``.tlog`` file.

    Parameters
    ----------
    path
        File to create (truncated) or, with ``append=True``, extend.
    source_system, source_component
        Ids used for the diagnostics records the writer packs itself (the app's identity).
    flush_interval_s
        Longest time (wall clock, s) a written record may stay in the buffer.
    wall_clock
        Function returning Unix time (s); injectable for tests.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        source_system: int = 245,
        source_component: int = 190,
        append: bool = False,
        flush_interval_s: float = 0.25,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO | None = open(self.path, "ab" if append else "wb")  # noqa: SIM115
        self._mav = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._clock = wall_clock
        self._flush_interval_s = flush_interval_s
        self._last_flush = wall_clock()
        self.records_written = 0
        self.bytes_written = 0
        _open_writers.add(self)

    # -- context manager ---------------------------------------------------------------
    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._f is None

    # -- raw records -------------------------------------------------------------------
    def write_packet(self, packet: bytes | bytearray | memoryview, t_unix_s: float | None = None) -> None:
        """Write one raw MAVLink packet (either direction) with its wall-clock timestamp.

        Anything that does not start with a MAVLink magic byte is ignored (a datagram of
        garbage must not corrupt the log's framing). A datagram holding several packets
        is split into one record each.
        """
        if self._f is None:
            return
        data = bytes(packet)
        t = self._clock() if t_unix_s is None else t_unix_s
        stamp = _TS.pack(max(0, int(t * 1e6)))
        off = 0
        while off < len(data):
            n = packet_length(data, off)
            if n is None or off + n > len(data):
                break
            self._f.write(stamp + data[off : off + n])
            self.records_written += 1
            self.bytes_written += 8 + n
            off += n
        self._maybe_flush()

    def write_message(self, msg: Any, t_unix_s: float | None = None) -> None:
        """Pack a pymavlink message with the writer's own ids and write it."""
        if self._f is None:
            return
        self.write_packet(msg.pack(self._mav), t_unix_s)

    # -- diagnostics --------------------------------------------------------------------
    def write_diagnostics(
        self,
        t_vehicle_s: float,
        diag: ControlDiagnostics,
        *,
        setpoint: Setpoint | None = None,
        state: VehicleState | None = None,
        watchdog_level: int = 0,
    ) -> None:
        """Log one control period's d̂, u_r, u (DEBUG_VECT) and scalars (NAMED_VALUE_FLOAT).

        ``t_vehicle_s`` is the vehicle time (s since its boot) of the state the period
        used; it goes into ``time_usec`` / ``time_boot_ms``.
        """
        if self._f is None:
            return
        t_us = max(0, int(round(t_vehicle_s * 1e6)))
        t_ms = (t_us // 1000) & 0xFFFFFFFF
        now = self._clock()
        mav = self._mav

        def vec(name: str, x: float, y: float, z: float) -> None:
            self.write_packet(
                mav.debug_vect_encode(_name(name), t_us, _f32(x), _f32(y), _f32(z)).pack(mav), now
            )

        def val(name: str, v: float) -> None:
            self.write_packet(mav.named_value_float_encode(t_ms, _name(name), _f32(v)).pack(mav), now)

        vec("DHAT", diag.d_hat_m_s2[0], diag.d_hat_m_s2[1], 0.0)
        vec("U_R", diag.u_r_m_s2[0], diag.u_r_m_s2[1], 0.0)
        vec("U", diag.u_m_s2[0], diag.u_m_s2[1], 0.0)
        if setpoint is not None:
            vec("SP_POS", *setpoint.position_ned_m)
        if state is not None:
            vec("POS", *state.position_ned_m)
        val("DOB_ON", 1.0 if diag.dob_enabled else 0.0)
        val("TILT_DEG", diag.tilt_deg)
        val("THRUST", diag.thrust_norm)
        val("WDOG", float(watchdog_level))

    def write_marker(self, t_vehicle_s: float, name: str, value: float) -> None:
        """Log an event marker (``EXCITE``, ``EXC_AXIS``, …) as NAMED_VALUE_FLOAT at vehicle time.

        Markers are written once per event (not per period); :func:`markers` reads them back.
        """
        if self._f is None:
            return
        t_ms = max(0, int(round(t_vehicle_s * 1e3))) & 0xFFFFFFFF
        mav = self._mav
        self.write_packet(mav.named_value_float_encode(t_ms, _name(name), _f32(value)).pack(mav))

    def write_link_quality(self, t_vehicle_s: float, q: LinkQuality, *, moved: bool = False) -> None:
        """Log the link meter's figures (``LNK_*`` NAMED_VALUE_FLOAT, ms, %, kbit/s) at vehicle
        time; with ``moved`` (its revision changed) also a ``link: ...`` STATUSTEXT, which
        MAVProxy and QGroundControl show as a message."""
        if self._f is None:
            return
        values = {"LNK_RTT": q.rtt_s * 1e3, "LNK_DOWN": q.downlink_s * 1e3, "LNK_UP": q.uplink_s * 1e3,
                  "LNK_JIT": q.jitter_s * 1e3, "LNK_LOSS": q.loss_link * 100.0, "LNK_RX": q.rx_bytes_per_s * 8e-3,
                  "LNK_TX": q.tx_bytes_per_s * 8e-3, "LNK_REV": float(q.revision)}
        for name, v in values.items():
            if math.isfinite(v):
                self.write_marker(t_vehicle_s, name, v)
        if moved:
            def ms(v: float) -> str:
                return f"{v * 1e3:.0f}" if math.isfinite(v) else "-"

            self.write_statustext(f"link: rtt {ms(q.rtt_s)} down {ms(q.downlink_s)} up {ms(q.uplink_s)} ms "
                                  f"{q.source}")

    def write_statustext(self, text: str, severity: int = 6) -> None:
        """Log a STATUSTEXT from the app's own id (≤ 50 characters; longer text is cut)."""
        if self._f is None:
            return
        mav = self._mav
        data = text.encode("ascii", errors="replace")[:50]
        self.write_packet(mav.statustext_encode(int(severity), data).pack(mav))

    def write_state(self, state: VehicleState, t_unix_s: float | None = None, *, source_system: int = 1) -> None:
        """Re-encode a telemetry state (LOCAL_POSITION_NED + ATTITUDE_QUATERNION).

        For backends that cannot hand over raw packets (MAVSDK): the log then still holds
        the vehicle's kinematics, marked with the vehicle's system id.
        """
        if self._f is None:
            return
        mav = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=1)
        t_ms = int(state.t_s * 1000) & 0xFFFFFFFF
        p, v = state.position_ned_m, state.velocity_ned_m_s
        self.write_packet(mav.local_position_ned_encode(t_ms, *map(_f32, (*p, *v))).pack(mav), t_unix_s)
        w, x, y, z = state.q_wxyz
        r = state.rates_frd_rad_s
        self.write_packet(
            mav.attitude_quaternion_encode(t_ms, *map(_f32, (w, x, y, z, *r))).pack(mav), t_unix_s
        )

    def write_target(self, t_vehicle_s: float, target: AttitudeTarget, t_unix_s: float | None = None) -> None:
        """Re-encode a sent attitude target as SET_ATTITUDE_TARGET (type_mask 7)."""
        if self._f is None:
            return
        t_ms = int(t_vehicle_s * 1000) & 0xFFFFFFFF
        msg = self._mav.set_attitude_target_encode(
            t_ms, 1, 1, 7, [_f32(c) for c in target.q_wxyz], 0.0, 0.0, 0.0, _f32(target.thrust_norm)
        )
        self.write_packet(msg.pack(self._mav), t_unix_s)

    def write_truth(self, t_vehicle_s: float, accel_ned_m_s2: tuple[float, float, float],
                    t_unix_s: float | None = None, *, source_system: int = 1) -> None:
        """Re-encode the SITL's true disturbance as its DEBUG_VECT ``WIND_TRUE`` (m/s², NED)."""
        if self._f is None:
            return
        mav = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=1)
        msg = mav.debug_vect_encode(b"WIND_TRUE", max(0, int(t_vehicle_s * 1e6)), *map(_f32, accel_ned_m_s2))
        self.write_packet(msg.pack(mav), t_unix_s)

    # -- durability ----------------------------------------------------------------------
    def _maybe_flush(self) -> None:
        now = self._clock()
        if now - self._last_flush >= self._flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Push buffered records to the OS (survives a crash of this process)."""
        if self._f is not None:
            self._f.flush()
            self._last_flush = self._clock()

    def close(self) -> None:
        """Flush and close; idempotent."""
        f, self._f = self._f, None
        if f is not None:
            try:
                f.flush()
            finally:
                f.close()
        _open_writers.discard(self)


def _f32(v: float) -> float:
    """A float MAVLink can carry: non-finite values become NaN, huge ones clamp."""
    x = float(v)
    if not math.isfinite(x):
        return float("nan")
    return max(-3.0e38, min(3.0e38, x))


# ---------------------------------------------------------------------------------------
# Reader
# ---------------------------------------------------------------------------------------


class TlogFrames:
    """The records of a ``.tlog``'s bytes, in file order: ``(t_us, packet)`` pairs.

    ``t_us`` is the record's 8-byte big-endian time stamp (µs since the Unix epoch) and
    ``packet`` the raw MAVLink packet after it. Where the framing is lost (a byte that
    starts no MAVLink packet) the scan moves on one byte at a time; a record cut off by
    the end of the data ends the iteration. After a complete iteration :attr:`tail_bytes`
    is the number of bytes at the end that formed no whole record (0 for a file that
    ended cleanly).

    This is the one reader of the framing: :func:`iter_tlog` decodes what it yields, and
    the identification's reader (:mod:`hexdob_gcs.identify.logs`) picks the packets it
    needs by their header first (:func:`packet_message_id`).
    """

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.tail_bytes = 0

    def __iter__(self) -> Iterator[tuple[int, bytes]]:
        data = self.data
        off = 0
        n_data = len(data)
        while off + 8 < n_data:
            (t_us,) = _TS.unpack_from(data, off)
            n = packet_length(data, off + 8)
            if n is None:
                # Lost framing: scan forward for the next plausible record.
                off += 1
                continue
            if off + 8 + n > n_data:
                break
            raw = data[off + 8 : off + 8 + n]
            off += 8 + n
            yield t_us, raw
        self.tail_bytes = n_data - off


def looks_like_tlog(head: bytes) -> bool:
    """True when ``head`` (a file's first bytes, at least 9) starts like a ``.tlog``: a
    plausible µs time stamp followed by a MAVLink v1 or v2 magic byte."""
    if len(head) < 9 or head[8] not in (MAVLINK_V1_MAGIC, MAVLINK_V2_MAGIC):
        return False
    (t_us,) = _TS.unpack_from(head, 0)
    return bool(0 < t_us < 2**62)


def packet_message_id(raw: bytes) -> int:
    """The message id in a raw MAVLink packet's header (v2: 24 bits, v1: one byte)."""
    return (raw[7] | (raw[8] << 8) | (raw[9] << 16)) if raw[0] == MAVLINK_V2_MAGIC else raw[5]


def packet_source_system(raw: bytes) -> int:
    """The sender's system id in a raw MAVLink packet's header."""
    return raw[5] if raw[0] == MAVLINK_V2_MAGIC else raw[3]


def new_parser() -> Any:
    """A pymavlink parser (common + ArduPilot dialect, v2) that survives bad input."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return parser


def decode_packet(parser: Any, raw: bytes) -> list[Any]:
    """The messages of one raw packet (CRC failures, unknown ids and BAD_DATA dropped)."""
    try:
        msgs = parser.parse_buffer(raw) or []
    except Exception:  # a bad record must not stop reading the log
        return []
    return [m for m in msgs if m.get_type() != "BAD_DATA"]


@dataclass(frozen=True, slots=True)
class TlogRecord:
    """One decoded record: wall-clock time (Unix s), the pymavlink message, its raw bytes."""

    t_unix_s: float
    msg: Any
    raw: bytes


def iter_tlog(path: str | Path, types: Iterable[str] | None = None) -> Iterator[TlogRecord]:
    """Yield the records of a ``.tlog`` in file order.

    Records that fail to decode (CRC, unknown id) are skipped; a truncated last record
    ends the iteration. ``types`` filters by message name (``"DEBUG_VECT"``, ...).
    """
    wanted = {t.upper() for t in types} if types is not None else None
    parser = new_parser()
    for t_us, raw in TlogFrames(Path(path).read_bytes()):
        for msg in decode_packet(parser, raw):
            if wanted is not None and msg.get_type() not in wanted:
                continue
            yield TlogRecord(t_us / 1e6, msg, raw)


def debug_vect_name(msg: Any) -> str:
    """The ``name`` of a DEBUG_VECT / NAMED_VALUE_FLOAT as ``str`` (pymavlink gives either)."""
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", errors="replace")
    return str(name).rstrip("\x00")


@dataclass
class DiagRow:
    """One control period reassembled from the log (vehicle time ``t_s``)."""

    t_s: float
    values: dict[str, float]


DIAG_COLUMNS: tuple[str, ...] = (
    "t_s",
    "pos_n_m",
    "pos_e_m",
    "pos_d_m",
    "sp_n_m",
    "sp_e_m",
    "sp_d_m",
    "dhat_n_m_s2",
    "dhat_e_m_s2",
    "u_r_n_m_s2",
    "u_r_e_m_s2",
    "u_n_m_s2",
    "u_e_m_s2",
    "wind_true_n_m_s2",
    "wind_true_e_m_s2",
    "tilt_deg",
    "thrust_norm",
    "dob_on",
    "watchdog",
)

_VEC_COLS = {
    "DHAT": ("dhat_n_m_s2", "dhat_e_m_s2", None),
    "U_R": ("u_r_n_m_s2", "u_r_e_m_s2", None),
    "U": ("u_n_m_s2", "u_e_m_s2", None),
    "SP_POS": ("sp_n_m", "sp_e_m", "sp_d_m"),
    "POS": ("pos_n_m", "pos_e_m", "pos_d_m"),
    "WIND_TRUE": ("wind_true_n_m_s2", "wind_true_e_m_s2", None),
}
_VAL_COLS = {"DOB_ON": "dob_on", "TILT_DEG": "tilt_deg", "THRUST": "thrust_norm", "WDOG": "watchdog"}


def diagnostics_rows(path: str | Path) -> list[DiagRow]:
    """Reassemble the per-period diagnostics (one row per ``DHAT`` record).

    Each ``DHAT`` starts a new row at its vehicle time; the other diagnostics of the same
    period follow it in the file and fill that row. The SITL's ``WIND_TRUE`` (if any)
    is joined as the latest one seen at or before the row's time.
    """
    rows: list[DiagRow] = []
    wind: tuple[float, float] | None = None
    for rec in iter_tlog(path, ("DEBUG_VECT", "NAMED_VALUE_FLOAT")):
        msg = rec.msg
        name = debug_vect_name(msg)
        if msg.get_type() == "DEBUG_VECT":
            if name == "WIND_TRUE":
                wind = (float(msg.x), float(msg.y))
                continue
            cols = _VEC_COLS.get(name)
            if cols is None:
                continue
            if name == "DHAT":
                row = DiagRow(msg.time_usec / 1e6, {})
                if wind is not None:
                    row.values["wind_true_n_m_s2"], row.values["wind_true_e_m_s2"] = wind
                rows.append(row)
            if not rows:
                continue
            for col, v in zip(cols, (msg.x, msg.y, msg.z), strict=True):
                if col is not None:
                    rows[-1].values[col] = float(v)
        else:
            col = _VAL_COLS.get(name)
            if col is not None and rows:
                rows[-1].values[col] = float(msg.value)
    return rows


#: The markers the identify step writes (:meth:`TlogWriter.write_marker`).
EXCITE_MARKERS = ("EXCITE", "EXC_AXIS")


@dataclass(frozen=True, slots=True)
class Marker:
    """An event marker read back from a log: vehicle time (s), name, value, sender."""

    t_s: float
    name: str
    value: float
    source_system: int


def markers(path: str | Path, names: Iterable[str] = EXCITE_MARKERS) -> list[Marker]:
    """The NAMED_VALUE_FLOAT markers called ``names`` in a ``.tlog``, in file order."""
    wanted = set(names)
    out = []
    for rec in iter_tlog(path, ("NAMED_VALUE_FLOAT",)):
        name = debug_vect_name(rec.msg)
        if name in wanted:
            out.append(Marker(rec.msg.time_boot_ms / 1e3, name, float(rec.msg.value), rec.msg.get_srcSystem()))
    return out
