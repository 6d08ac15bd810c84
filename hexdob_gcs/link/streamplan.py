"""State streams that fit the link (issue 19): choose which streams the vehicle sends and
at what rate from what the link can carry, before anything queues.

A telemetry radio carries a few kB/s (a 57600-baud SiK radio 5.76 kB/s on its serial side,
less on the air once its framing is paid, shared by both directions); the app's default
streams at 50-100 Hz need 12-25 kB/s. Asked for more than it carries, a radio queues
(every state arrives late: 0.4-0.8 s through a SiK-class buffer, measured in
docs/radio.md) and then drops. :func:`plan_streams` picks the highest state rate whose
bytes fit a share (:data:`UTILISATION`) of the link, in both directions, with the app's
own targets (one per state: the loop runs at the state rate) and the slow streams. What
goes, in this order (the stated degradation order):

1. ``DEBUG_VECT`` (the bundled SITL's true wind: the console's plot, not the control);
2. ``ATTITUDE`` (Euler angles: ``ATTITUDE_QUATERNION`` carries the same);
3. the rate of the three streams a state is made of (``HIGHRES_IMU``, the largest frame,
   then ``ATTITUDE_QUATERNION`` and ``LOCAL_POSITION_NED``: a state needs all three, so
   they go down together).

A link that cannot carry :data:`MIN_STATE_HZ` states is refused before take-off
(:class:`LinkTooSlow`, with the numbers). Frame sizes are MAVLink 2 as sent (header 10 +
payload with trailing zeros cut + CRC 2; measured on the bundled SITL), plus 13 bytes per
frame on a signed link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

#: MAVLink 2 frame bytes as sent (header, payload, CRC; no signature).
FRAME_BYTES: dict[str, int] = {
    "LOCAL_POSITION_NED": 40, "ATTITUDE_QUATERNION": 44, "HIGHRES_IMU": 74,
    "ATTITUDE": 40, "DEBUG_VECT": 41, "SET_ATTITUDE_TARGET": 51,
}
SIGNATURE_BYTES = 13
#: The three streams a state is made of.
STATE_STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HIGHRES_IMU")
#: What goes first when the link is short, in order.
OPTIONAL_STREAMS = ("DEBUG_VECT", "ATTITUDE")
#: A telemetry radio's own framing per MAVLink frame (bytes): SiK's packet header and
#: trailer (docs/radio.md; charged per frame, the pessimistic end).
RADIO_OVERHEAD_BYTES = 20.0
#: Share of the link the plan may fill (the rest: bursts, retries, commands, parameters).
UTILISATION = 0.7
#: The slowest state stream the DOB flies on (Hz); below it the link is refused.
MIN_STATE_HZ = 10.0
#: Bytes per second of the slow streams both ways (HEARTBEAT, SYS_STATUS,
#: EXTENDED_SYS_STATE, GLOBAL_POSITION_INT at 1-10 Hz, TIMESYNC, the app's heartbeat).
SLOW_DOWN_BPS = 600.0
SLOW_UP_BPS = 60.0


class LinkTooSlow(ValueError):
    """The link cannot carry a usable state stream."""


@dataclass(frozen=True, slots=True)
class LinkCapacity:
    """What a link carries (bytes/s; ``math.inf`` when unlimited).

    ``shared_Bps``: one channel both directions take turns on (a half-duplex radio's air);
    ``overhead_bytes``: the radio's own framing per MAVLink frame.
    """

    down_Bps: float = math.inf
    up_Bps: float = math.inf
    shared_Bps: float = math.inf
    overhead_bytes: float = 0.0
    source: str = "unlimited"

    @classmethod
    def serial(cls, baud: int, *, half_duplex: bool = True, overhead_bytes: float = 0.0) -> LinkCapacity:
        """A serial link at ``baud`` (8N1: 10 bits a byte); a telemetry radio behind it is
        taken as half duplex at the same rate on the air (SiK's default air speed 64 kbit/s
        carries about what its 57600-baud serial side does)."""
        bps = baud / 10.0
        return cls(bps, bps, bps if half_duplex else math.inf, overhead_bytes,
                   f"serial {baud} baud" + (", half duplex" if half_duplex else ""))

    @property
    def limited(self) -> bool:
        return any(math.isfinite(x) for x in (self.down_Bps, self.up_Bps, self.shared_Bps))


@dataclass(frozen=True, slots=True)
class StreamPlan:
    """The streams to ask for: ``rates_hz`` per message name (0: not asked for), the state
    rate, and the bytes/s it takes each way."""

    state_hz: float
    rates_hz: dict[str, float] = field(default_factory=dict)
    down_Bps: float = 0.0
    up_Bps: float = 0.0
    dropped: tuple[str, ...] = ()
    note: str = ""

    def as_dict(self) -> dict[str, object]:
        return {"state_hz": self.state_hz, "rates_hz": dict(self.rates_hz), "down_Bps": self.down_Bps,
                "up_Bps": self.up_Bps, "dropped": list(self.dropped), "note": self.note}


def _frame(name: str, cap: LinkCapacity, signed: bool) -> float:
    return FRAME_BYTES[name] + cap.overhead_bytes + (SIGNATURE_BYTES if signed else 0)


def _fits(rate: float, streams: tuple[str, ...], cap: LinkCapacity, signed: bool) -> tuple[bool, float, float]:
    down = SLOW_DOWN_BPS + rate * sum(_frame(s, cap, signed) for s in streams)
    up = SLOW_UP_BPS + rate * _frame("SET_ATTITUDE_TARGET", cap, signed)
    u = UTILISATION
    ok = down <= u * cap.down_Bps and up <= u * cap.up_Bps and down + up <= u * cap.shared_Bps
    return ok, down, up


def _max_rate(streams: tuple[str, ...], cap: LinkCapacity, signed: bool, wanted_hz: float) -> float:
    """The highest whole rate (Hz, ≤ ``wanted_hz``) at which ``streams`` fit; 0 if none."""
    hz = math.floor(wanted_hz)
    while hz >= 1 and not _fits(hz, streams, cap, signed)[0]:
        hz -= 1
    return float(hz) if hz >= 1 else 0.0


def plan_streams(cap: LinkCapacity, wanted_hz: float, *, optional: tuple[str, ...] = OPTIONAL_STREAMS,
                 signed: bool = False) -> StreamPlan:
    """The streams and rate for ``cap`` (see the module docstring).

    Parameters
    ----------
    cap : LinkCapacity
        What the link carries.
    wanted_hz : float
        The state rate asked for without a limit (the loop rate, Hz).
    optional : tuple of str
        The optional streams this vehicle would send (``DEBUG_VECT`` only on the bundled SITL).
    signed : bool
        The link signs its frames (13 bytes more each).

    Raises
    ------
    LinkTooSlow
        Not even :data:`MIN_STATE_HZ` states fit, with the numbers.
    """
    if not (math.isfinite(wanted_hz) and wanted_hz > 0):
        raise ValueError(f"wanted_hz = {wanted_hz!r}: must be a positive rate")
    keep = [s for s in OPTIONAL_STREAMS if s in optional]
    dropped: list[str] = []
    while True:
        streams = (*STATE_STREAMS, *keep)
        if _fits(wanted_hz, streams, cap, signed)[0] or not keep:
            break
        dropped.append(keep.pop(0))  # the stated order: the SITL's truth, then Euler angles
    hz = wanted_hz if _fits(wanted_hz, streams, cap, signed)[0] else _max_rate(streams, cap, signed, wanted_hz)
    _, down, up = _fits(max(hz, MIN_STATE_HZ), streams, cap, signed)
    if hz < MIN_STATE_HZ:
        need = _fits(MIN_STATE_HZ, STATE_STREAMS, cap, signed)
        raise LinkTooSlow(
            f"the link ({cap.source}) cannot carry a state stream the DOB can fly on: {MIN_STATE_HZ:g} Hz of "
            f"{', '.join(STATE_STREAMS)} and the targets need {need[1]:.0f} B/s down and {need[2]:.0f} B/s up, "
            f"{need[1] + need[2]:.0f} B/s together; {UTILISATION:.0%} of the link is "
            f"{_fmt(UTILISATION * cap.down_Bps)} down, {_fmt(UTILISATION * cap.up_Bps)} up, "
            f"{_fmt(UTILISATION * cap.shared_Bps)} shared. Use a faster radio (a higher baud and air speed)")
    rates = {s: hz for s in streams} | {s: 0.0 for s in dropped}
    note = "" if not (dropped or hz < wanted_hz) else (
        f"the link ({cap.source}) carries {hz:g} Hz states, not {wanted_hz:g} Hz"
        + (f"; not asked for: {', '.join(dropped)}" if dropped else "")
        + f" ({down:.0f} B/s down, {up:.0f} B/s up)")
    return StreamPlan(hz, rates, down, up, tuple(dropped), note)


def _fmt(bps: float) -> str:
    return "unlimited" if not math.isfinite(bps) else f"{bps:.0f} B/s"
