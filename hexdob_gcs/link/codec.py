"""Sans-IO MAVLink codec: bytes in -> messages out, messages in -> bytes out.

A thin wrapper on pymavlink's generated ``MAVLink`` object (ArduPilot dialect, a superset
of ``common``, MAVLink 2). It owns no socket and reads no clock: the transports feed it
whatever bytes arrived (datagrams, TCP chunks, serial reads) and send what it packs.

It also keeps the link statistics pymavlink does not keep per source: sequence gaps
per ``(sysid, compid)`` counted as lost packets, packets failing their CRC (or otherwise
unparseable after a valid start byte) as bad packets, and bytes skipped while hunting
for a start byte as garbage (``garbage_bytes``, in ``garbage_runs`` runs).

It is the project's one MAVLink codec: the app's pymavlink and MAVSDK links, the
bundled SITL (:mod:`sitl.mavlink_face`) and the peer launchers (:mod:`sitl.peers.mavconn`)
all parse and pack through it.

With a signing key (:mod:`hexdob_gcs.link.signing`) every packed message is signed and
only correctly signed messages come out of :meth:`MavCodec.feed`; the others are counted
as ``unsigned_rejected`` (no signature) or ``bad_signature`` (wrong key, or a replayed
timestamp), never handed on.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

from hexdob_gcs.link.signing import enable_signing

MAVLink = mavlink2.MAVLink
MAVLinkMessage = mavlink2.MAVLink_message

# SET_ATTITUDE_TARGET packed directly (the control loop's one message per period):
# MAVLink 2 header without the start byte, the payload as pymavlink's dialect lays it out.
_V2_HEADER = struct.Struct("<BBBBBBHB")  # len, incompat, compat, seq, sys, comp, msgid lo16, hi8
_SET_ATTITUDE_TARGET = mavlink2.MAVLink_set_attitude_target_message
_SAT_ID = mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_SAT_CRC_EXTRA = bytes((_SET_ATTITUDE_TARGET.crc_extra,))
_SAT_PAYLOAD = _SET_ATTITUDE_TARGET.unpacker

# A backward step of the sequence this small is read as reordering/duplication, not as
# ~250 lost packets (UDP may reorder; a peer restarting resets to 0 and is one gap).
_REORDER_WINDOW = 8


@dataclass(slots=True)
class SourceStats:
    """Per-(sysid, compid) counters."""

    received: int = 0
    lost: int = 0
    last_seq: int = -1


@dataclass(slots=True)
class CodecStats:
    """Counters over every source."""

    received: int = 0
    lost: int = 0
    bad_packets: int = 0
    garbage_bytes: int = 0
    garbage_runs: int = 0  # runs of bytes skipped hunting for a start byte (one BAD_DATA each)
    unsigned_rejected: int = 0
    bad_signature: int = 0
    sent: int = 0
    per_source: dict[tuple[int, int], SourceStats] = field(default_factory=dict)


class MavCodec:
    """Parse and pack MAVLink 2 with our own identity.

    Parameters
    ----------
    source_system, source_component
        Identity stamped on every packed message (e.g. 245/190 for a ground station).
    """

    def __init__(self, source_system: int = 245, source_component: int = 190, *,
                 signing_key: bytes | None = None, link_id: int = 0) -> None:
        self.mav: Any = MAVLink(None, source_system, source_component)
        # Robust parsing returns MAVLink_bad_data for junk and CRC failures instead of
        # raising, so one corrupt datagram never loses the good packets after it.
        self.mav.robust_parsing = True
        self.stats = CodecStats()
        if signing_key is not None:
            enable_signing(self.mav, signing_key, link_id)

    @property
    def signing(self) -> bool:
        """True when this codec signs and checks signatures."""
        return self.mav.signing.secret_key is not None

    @property
    def source_system(self) -> int:
        return int(self.mav.srcSystem)

    @property
    def source_component(self) -> int:
        return int(self.mav.srcComponent)

    def feed(self, data: bytes, *, datagram: bool = False) -> list[Any]:
        """Parse ``data`` and return the complete, valid messages in it.

        A stream (TCP, serial) may split a frame across chunks: the parser keeps the tail.
        A ``datagram`` is self-contained: whatever is left of it (a torn frame, from anyone)
        is dropped afterwards, so it cannot swallow the start of the next datagram.
        """
        out: list[Any] = []
        try:
            parsed = self.mav.parse_buffer(data)
        finally:
            if datagram:
                self._reset_parser()
        if not parsed:
            return out
        for msg in parsed:
            if msg.get_type() == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                if "signature" in reason.lower():
                    self._count_signing_reject()
                    continue
                if "prefix" in reason.lower():
                    self.stats.garbage_bytes += len(getattr(msg, "data", b"") or b"") or 1
                    self.stats.garbage_runs += 1
                else:
                    self.stats.bad_packets += 1
                continue
            self._count(msg)
            out.append(msg)
        return out

    def _reset_parser(self) -> None:
        mav = self.mav
        if len(mav.buf) - mav.buf_index > 0:
            self.stats.garbage_bytes += len(mav.buf) - mav.buf_index
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2

    def _count_signing_reject(self) -> None:
        bad = int(self.mav.signing.badsig_count)
        if bad > self.stats.bad_signature:
            self.stats.bad_signature = bad
        else:
            self.stats.unsigned_rejected += 1

    def _count(self, msg: Any) -> None:
        key = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        src = self.stats.per_source.get(key)
        if src is None:
            src = self.stats.per_source[key] = SourceStats()
        seq = int(msg.get_seq())
        if src.last_seq >= 0:
            gap = (seq - src.last_seq - 1) % 256
            if gap >= 256 - _REORDER_WINDOW:
                gap = 0  # duplicate or slightly reordered
            src.lost += gap
            self.stats.lost += gap
        src.last_seq = seq
        src.received += 1
        self.stats.received += 1

    def lost_from(self, system: int, component: int) -> int:
        """Packets lost (sequence gaps) from one source so far."""
        src = self.stats.per_source.get((system, component))
        return src.lost if src else 0

    def pack(self, msg: Any) -> bytes:
        """Serialise ``msg`` with our identity and the next sequence number."""
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.sent += 1
        return buf

    def pack_set_attitude_target(self, time_boot_ms: int, target_system: int, target_component: int,
                                 type_mask: int, q: Sequence[float], thrust: float) -> bytes:
        """SET_ATTITUDE_TARGET (body rates zero) packed with our identity and the next
        sequence number: the same bytes as pymavlink's ``set_attitude_target_encode`` and
        :meth:`pack`, in one struct call and one CRC instead of a message object per period
        (a test holds them equal). Signed codecs take pymavlink's path (it signs)."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(mav.set_attitude_target_encode(
                time_boot_ms, target_system, target_component, type_mask, list(q), 0.0, 0.0, 0.0, thrust))
        payload = _SAT_PAYLOAD.pack(time_boot_ms, q[0], q[1], q[2], q[3], 0.0, 0.0, 0.0, thrust,
                                    target_system, target_component, type_mask)
        payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 drops trailing zeros
        seq = mav.seq
        header = _V2_HEADER.pack(len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent,
                                 _SAT_ID & 0xFFFF, _SAT_ID >> 16)
        body = header + payload
        crc = x25crc(body + _SAT_CRC_EXTRA).crc
        mav.seq = (seq + 1) % 256
        self.stats.sent += 1
        return b"\xfd" + body + struct.pack("<H", crc)

    def pack_as(self, msg: Any, system: int, component: int, seq: int) -> bytes:
        """Serialise ``msg`` as if sent by another system (to log MAVSDK's traffic)."""
        saved = (self.mav.srcSystem, self.mav.srcComponent, self.mav.seq)
        self.mav.srcSystem, self.mav.srcComponent, self.mav.seq = system, component, seq % 256
        try:
            buf: bytes = msg.pack(self.mav)
        finally:
            self.mav.srcSystem, self.mav.srcComponent, self.mav.seq = saved
        return buf
