"""Sans-IO MAVLink frame splitter: a byte stream or datagram in, frames and garbage out.

The proxy applies its faults per MAVLink frame, not per datagram, so it first cuts what
arrived into *units*: complete frames (MAVLink 1, ``0xFE``; MAVLink 2, ``0xFD``, with the
13-byte signature when the incompat flag says it is signed) and the runs of bytes between
them (garbage). Nothing is thrown away: the concatenation of the units' bytes is exactly
the input, so a proxy with no faults forwards every byte untouched, in order.

Frame boundaries come from the header's payload length. For a message id the dialect
knows (pymavlink's ``ardupilotmega``, a superset of ``common``), the CRC (with its
CRC_EXTRA) is checked too; a candidate that fails it is not a frame (a start byte inside
garbage, or a frame corrupted before it reached us): its start byte becomes garbage and
the scan resumes at the next byte, the way MAVLink parsers resynchronise. A message id
the dialect does not know cannot be checked; it is trusted on its length and forwarded
as an :attr:`Kind.UNKNOWN` frame.

Two modes:

* **datagram** (UDP): every datagram is cut on its own; a frame truncated by the end of
  the datagram is garbage (frames never span datagrams).
* **stream** (TCP, serial): an incomplete frame at the end of a chunk is kept until the
  next chunk completes it.

Also here: the CRC (CRC-16/MCRF4XX, computed with :func:`binascii.crc_hqx` on
bit-reversed bytes, so at C speed), bit flips that the receiver's CRC is guaranteed to
catch (:func:`flip_bits`), and the vehicle clock read from a frame's ``time_boot_ms``
(:func:`time_boot_ms`). No I/O, no clock, no randomness: callers pass the bit positions.
"""

from __future__ import annotations

import binascii
import enum
import re
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_LEN_V1 = 6  # magic, len, seq, sysid, compid, msgid
HEADER_LEN_V2 = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
CRC_LEN = 2
SIGNATURE_LEN = 13
INCOMPAT_SIGNED = 0x01
MAX_FRAME_LEN = HEADER_LEN_V2 + 255 + CRC_LEN + SIGNATURE_LEN  # 280

_MAGIC_RE = re.compile(rb"[\xfd\xfe]")
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _rev16(x: int) -> int:
    return (_REV8[x & 0xFF] << 8) | _REV8[x >> 8]


def crc16_mcrf4xx(data: bytes, init: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX (X.25 polynomial, reflected) of ``data``.

    The reflected CRC equals the bit-reversed plain CRC-CCITT of the bit-reversed bytes,
    which :func:`binascii.crc_hqx` computes in C.
    """
    return _rev16(binascii.crc_hqx(data.translate(_REV8), _rev16(init)))


def _dialect_tables() -> tuple[dict[int, int], dict[int, int]]:
    """``msgid -> CRC_EXTRA`` and ``msgid -> byte offset of time_boot_ms`` (uint32)."""
    from pymavlink.dialects.v20 import ardupilotmega as dialect

    extras: dict[int, int] = {}
    time_offsets: dict[int, int] = {}
    token = re.compile(r"(\d*)([a-zA-Z?])")
    for msgid, cls in dialect.mavlink_map.items():
        extras[int(msgid)] = int(cls.crc_extra)
        fmt = cls.unpacker.format.lstrip("<>=!@")
        tokens = token.findall(fmt)
        names = list(cls.ordered_fieldnames)
        if "time_boot_ms" not in names or len(tokens) != len(names):
            continue
        k = names.index("time_boot_ms")
        if tokens[k] != ("", "I"):
            continue
        time_offsets[int(msgid)] = struct.calcsize("<" + "".join(a + b for a, b in tokens[:k]))
    return extras, time_offsets


_CRC_EXTRAS: dict[int, int] | None = None
_TIME_OFFSETS: dict[int, int] | None = None


def dialect_crc_extras() -> dict[int, int]:
    """CRC_EXTRA of every message id of pymavlink's ardupilotmega dialect (cached)."""
    global _CRC_EXTRAS, _TIME_OFFSETS
    if _CRC_EXTRAS is None:
        _CRC_EXTRAS, _TIME_OFFSETS = _dialect_tables()
    return _CRC_EXTRAS


def _time_offsets() -> dict[int, int]:
    dialect_crc_extras()
    assert _TIME_OFFSETS is not None
    return _TIME_OFFSETS


class Kind(enum.IntEnum):
    """What a unit is."""

    FRAME = 0  # a complete frame whose CRC checked out (the dialect knows its id)
    UNKNOWN = 1  # a complete frame of an id the dialect does not know (CRC not checkable)
    GARBAGE = 2  # bytes that are not (part of) a complete frame


@dataclass(frozen=True, slots=True)
class Unit:
    """One frame or one run of garbage, with what the header says (frames only).

    ``crc_start`` is the offset of the CRC in ``data``: the payload is
    ``data[header_len:crc_start]``; the signature (if any) follows the CRC.
    """

    kind: Kind
    data: bytes
    version: int = 0  # 1 or 2; 0 for garbage
    msgid: int = -1
    sysid: int = 0
    compid: int = 0
    seq: int = 0
    signed: bool = False
    header_len: int = 0
    crc_start: int = 0

    @property
    def is_frame(self) -> bool:
        return self.kind is not Kind.GARBAGE


@dataclass(slots=True)
class SplitterStats:
    """Counters of what the splitter saw."""

    frames: int = 0  # FRAME + UNKNOWN
    unknown_frames: int = 0
    v1_frames: int = 0
    v2_frames: int = 0
    signed_frames: int = 0
    garbage_bytes: int = 0
    bad_crc: int = 0  # complete candidates of a known id whose CRC failed (resynchronised)


_NEED_MORE = object()


class FrameSplitter:
    """Cut bytes into :class:`Unit` s (see the module docstring).

    Parameters
    ----------
    stream : bool
        Stream mode (keep an incomplete tail for the next :meth:`feed`); datagram mode
        otherwise (every :meth:`feed` is a whole datagram).
    crc_extras : mapping, optional
        ``msgid -> CRC_EXTRA`` of the known messages (default: pymavlink's ardupilotmega).
    """

    def __init__(self, stream: bool = False, crc_extras: Mapping[int, int] | None = None) -> None:
        self.stream = stream
        self.crc_extras: Mapping[int, int] = dialect_crc_extras() if crc_extras is None else crc_extras
        self.stats = SplitterStats()
        self._tail = b""

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame (stream mode)."""
        return len(self._tail)

    def feed(self, data: bytes) -> list[Unit]:
        """Split ``data`` (a datagram, or the next chunk of a stream)."""
        if self.stream:
            buf = self._tail + data if self._tail else bytes(data)
            units, used = self._scan(buf, final=False)
            self._tail = buf[used:]
            return units
        units, _ = self._scan(bytes(data), final=True)
        return units

    def flush(self) -> list[Unit]:
        """Stream mode: give up on the held tail and return it as garbage (or frames)."""
        buf, self._tail = self._tail, b""
        return self._scan(buf, final=True)[0] if buf else []

    # -- scanning -------------------------------------------------------------------

    def _scan(self, buf: bytes, final: bool) -> tuple[list[Unit], int]:
        out: list[Unit] = []
        n = len(buf)
        i = 0
        garbage_from = 0
        stats = self.stats
        while i < n:
            b = buf[i]
            if b in (MAGIC_V2, MAGIC_V1):
                res = self._frame_at(buf, i, final)
                if res is _NEED_MORE:
                    break
                if isinstance(res, Unit):
                    if garbage_from < i:
                        g = buf[garbage_from:i]
                        stats.garbage_bytes += len(g)
                        out.append(Unit(Kind.GARBAGE, g))
                    out.append(res)
                    i += len(res.data)
                    garbage_from = i
                    continue
            m = _MAGIC_RE.search(buf, i + 1)
            i = m.start() if m is not None else n
        # i is n, or the start of an incomplete frame (stream mode)
        if garbage_from < i:
            g = buf[garbage_from:i]
            stats.garbage_bytes += len(g)
            out.append(Unit(Kind.GARBAGE, g))
        return out, i

    def _frame_at(self, buf: bytes, i: int, final: bool) -> object:
        """A Unit for the frame starting at ``buf[i]``, ``_NEED_MORE``, or None (not a frame)."""
        avail = len(buf) - i
        v2 = buf[i] == MAGIC_V2
        hlen = HEADER_LEN_V2 if v2 else HEADER_LEN_V1
        if avail < hlen:
            return None if final else _NEED_MORE
        plen = buf[i + 1]
        signed = False
        if v2:
            iflags = buf[i + 2]
            if iflags & ~INCOMPAT_SIGNED:
                return None  # an incompat flag we cannot know the layout of: not a frame
            signed = bool(iflags & INCOMPAT_SIGNED)
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            seq, sysid, compid = buf[i + 4], buf[i + 5], buf[i + 6]
        else:
            msgid = buf[i + 5]
            seq, sysid, compid = buf[i + 2], buf[i + 3], buf[i + 4]
        crc_start = hlen + plen
        total = crc_start + CRC_LEN + (SIGNATURE_LEN if signed else 0)
        if avail < total:
            return None if final else _NEED_MORE
        extra = self.crc_extras.get(msgid)
        kind = Kind.UNKNOWN
        if extra is not None:
            got = buf[i + crc_start] | (buf[i + crc_start + 1] << 8)
            want = crc16_mcrf4xx(buf[i + 1 : i + crc_start] + bytes((extra,)))
            if got != want:
                self.stats.bad_crc += 1
                return None
            kind = Kind.FRAME
        st = self.stats
        st.frames += 1
        if kind is Kind.UNKNOWN:
            st.unknown_frames += 1
        if v2:
            st.v2_frames += 1
            if signed:
                st.signed_frames += 1
        else:
            st.v1_frames += 1
        return Unit(kind, buf[i : i + total], 2 if v2 else 1, msgid, sysid, compid, seq, signed, hlen, crc_start)


def split_all(data: bytes, stream: bool = False) -> list[Unit]:
    """Split one buffer completely (a convenience for tests and tools)."""
    sp = FrameSplitter(stream=stream)
    return sp.feed(data) + sp.flush()


# -- corruption -----------------------------------------------------------------------


def corruptible_bits(unit: Unit) -> int:
    """Number of bits in the payload + CRC region of a frame (0 for garbage)."""
    if not unit.is_frame:
        return 0
    return (unit.crc_start + CRC_LEN - unit.header_len) * 8


def _undetected(unit: Unit, err: bytearray) -> bool:
    """Whether the error pattern ``err`` (over payload + CRC) would pass the CRC check.

    The CRC is linear: the receiver misses the error exactly when the CRC (zero initial
    value) of the payload error followed by the unchanged CRC_EXTRA byte (a zero error)
    equals the error in the CRC field. That needs no knowledge of CRC_EXTRA, so it holds
    for message ids the dialect does not know too. Header bytes are never flipped.
    """
    plen = unit.crc_start - unit.header_len
    e_crc = err[plen] | (err[plen + 1] << 8)
    return crc16_mcrf4xx(bytes(err[:plen]) + b"\x00", init=0) == e_crc


def flip_bits(unit: Unit, bit_positions: Iterable[int], extra_positions: Iterable[int] = ()) -> tuple[bytes, int]:
    """Flip bits in the payload + CRC region of a frame so that its CRC must fail.

    Parameters
    ----------
    unit : Unit
        A frame (``is_frame``).
    bit_positions : iterable of int
        Bit indices in ``[0, corruptible_bits(unit))``; a repeated index flips back.
    extra_positions : iterable of int
        More indices, used one by one only while the pattern would go undetected by the
        16-bit CRC (impossible for up to 3 flips; about 1 in 65536 for many).

    Returns
    -------
    (bytes, int)
        The corrupted frame and the number of bits that differ from the original.
    """
    nbytes = unit.crc_start + CRC_LEN - unit.header_len
    err = bytearray(nbytes)
    for pos in bit_positions:
        err[pos >> 3] ^= 1 << (pos & 7)
    extras = iter(extra_positions)
    while not any(err) or _undetected(unit, err):
        more = next(extras, None)
        if more is None:
            break
        err[more >> 3] ^= 1 << (more & 7)
    out = bytearray(unit.data)
    h = unit.header_len
    for k, e in enumerate(err):
        if e:
            out[h + k] ^= e
    return bytes(out), sum(bin(e).count("1") for e in err)


# -- vehicle clock --------------------------------------------------------------------


def time_boot_ms(unit: Unit) -> int | None:
    """The ``time_boot_ms`` field of a CRC-valid frame that has one (ms), else None.

    MAVLink 2 trims trailing zero bytes of the payload, so a short payload reads as zeros.
    """
    if unit.kind is not Kind.FRAME:
        return None
    off = _time_offsets().get(unit.msgid)
    if off is None:
        return None
    start = unit.header_len + off
    raw = unit.data[start : min(start + 4, unit.crc_start)]
    if len(raw) < 4:
        raw = raw + b"\x00" * (4 - len(raw))
    return int(struct.unpack("<I", raw)[0])
