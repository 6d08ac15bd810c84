"""Which vehicle a model belongs to, and the parameters that shape its attitude loop.

Pure values (no I/O) for the model store (:mod:`hexdob_gcs.identify.store`):

- :class:`VehicleIdentity`: AUTOPILOT_VERSION's uid / uid2 where the vehicle reports
  one, else the autopilot, the system id and the frame parameters (:data:`FRAME_PARAMS`),
  flagged ``weak``; its ``key`` names the store's file;
- :class:`ParamFingerprint` (:func:`fingerprint_of`): a short digest of the parameters
  :data:`FINGERPRINT_PATTERNS` lists, and the values it was made from, so a mismatch
  names what changed (:func:`fingerprint_changes`);
- :class:`LinkInfo`: the link a model was flown over.

:mod:`hexdob_gcs.flight.models` reads them from a connected vehicle.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from fnmatch import fnmatchcase

from hexdob_gcs.types import Autopilot

#: The parameters that shape the attitude loop the model describes, as ``fnmatch``
#: patterns (case-sensitive), with why. :func:`fingerprint_of` keeps the names that
#: match one of them and none of :data:`FINGERPRINT_EXCLUDED`.
FINGERPRINT_PATTERNS: tuple[tuple[str, str], ...] = (
    ("ATC_*", "ArduPilot attitude controller: angle and rate PIDs, their filters, feed-forward, "
              "acceleration limits, input time constant, tilt limit"),
    ("INS_*FILT*", "ArduPilot gyro and accelerometer low-pass filters"),
    ("MOT_*", "ArduPilot motor output: thrust curve, spin and PWM range, battery scaling"),
    ("MC_*", "PX4 multicopter attitude and rate controllers"),
    ("IMU_*", "PX4 IMU filters and rates (gyro/D-term cut-offs, notch, loop rate)"),
    ("SIM_ATT_DELAY", "the bundled SITL's attitude-target delay (sitl/param_table.py)"),
)
#: Names that match a pattern but do not belong in the fingerprint, with why.
FINGERPRINT_EXCLUDED: dict[str, str] = {
    "MOT_THST_HOVER": "learned in flight (MOT_HOVER_LEARN): changes every flight, not the loop",
    "MOT_HOVER_LEARN": "whether the hover thrust is learned, not the loop",
}
#: The frame parameters that tell vehicles without a uid apart, per autopilot.
FRAME_PARAMS: dict[str, tuple[str, ...]] = {
    Autopilot.ARDUPILOT.value: ("FRAME_CLASS", "FRAME_TYPE"),
    Autopilot.PX4.value: ("SYS_AUTOSTART", "CA_AIRFRAME"),
}
#: Length of the fingerprint's hex digest (characters; 48 bits).
DIGEST_CHARS = 12
#: The autopilots (:class:`~hexdob_gcs.types.Autopilot` values) and their names for a person.
AUTOPILOT_NAMES = {"px4": "PX4", "ardupilot": "ArduPilot", "generic": "MAVLink autopilot"}
_FLOAT32_MAX = 3.4028234663852886e38


def float32_text(value: float) -> str:
    """The shortest decimal text of ``value`` rounded to float32, as parameters travel.

    MAVLink carries every parameter as a float32, so ``0.135`` read back is
    ``0.13500000536...``; this gives ``"0.135"`` for both, ``"40"`` for 40.0 and ``"2"``
    for an integer parameter: the form the fingerprint hashes and the store shows.
    """
    v = float(value)
    if not math.isfinite(v) or abs(v) > _FLOAT32_MAX:
        return repr(v)
    f32 = struct.unpack("<f", struct.pack("<f", v))[0]
    short = repr(f32)  # 9 significant digits always round-trip a float32
    for digits in range(1, 10):
        text = f"{f32:.{digits}g}"
        if struct.unpack("<f", struct.pack("<f", float(text)))[0] == f32:
            short = text
            break
    x = float(short)
    return str(int(x)) if x.is_integer() and abs(x) < 1e15 else repr(x)


def sanitise_key(key: str) -> str:
    """``key`` as a file name: letters, digits, ``.``, ``_`` and ``-`` only, at most 120."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", key).strip("._")[:120]
    return safe or "vehicle"


# ---------------------------------------------------------------------------------------
# Vehicle identity
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleIdentity:
    """Which vehicle a model belongs to.

    Strong when the vehicle reports a unique id in AUTOPILOT_VERSION (``uid``, else the
    18-byte ``uid2`` as hex); otherwise *weak*: the autopilot, the MAVLink system id and
    the frame parameters (:data:`FRAME_PARAMS`) as ``(name, value)`` pairs, which two
    alike vehicles share. ``note`` (firmware, "bundled SITL") is shown, never keyed on.
    Build one with :meth:`from_vehicle`.
    """

    autopilot: str
    system_id: int
    uid: int = 0
    uid2: str = ""
    frame: tuple[tuple[str, float], ...] = ()
    note: str = ""

    @classmethod
    def from_vehicle(cls, autopilot: Autopilot | str, system_id: int, *, uid: int = 0,
                     uid2: bytes | str = b"", frame: Mapping[str, float | None] | None = None,
                     note: str = "") -> VehicleIdentity:
        """The identity of what a vehicle reports.

        ``uid2`` as bytes (or hex; all zero = none); ``frame`` maps the frame parameters
        to their values, ``None`` where the vehicle did not answer (left out).
        """
        ap = autopilot.value if isinstance(autopilot, Autopilot) else str(autopilot).lower()
        raw = bytes.fromhex(uid2) if isinstance(uid2, str) else bytes(uid2)
        pairs = tuple(sorted((str(n), float(float32_text(v))) for n, v in (frame or {}).items()
                             if v is not None))
        return cls(ap, int(system_id), int(uid), raw.hex() if any(raw) else "", pairs, note)

    @property
    def weak(self) -> bool:
        """True when the vehicle reported no unique id: alike vehicles share this identity."""
        return self.uid == 0 and not self.uid2

    @property
    def key(self) -> str:
        """The stable store key (the file's name): ``px4-uid-0123456789abcdef``, or
        ``ardupilot-sys1-frame_class-2-frame_type-1`` for a weak identity."""
        if self.uid:
            raw = f"{self.autopilot}-uid-{self.uid:016x}"
        elif self.uid2:
            raw = f"{self.autopilot}-uid2-{self.uid2}"
        else:
            raw = f"{self.autopilot}-sys{self.system_id}" + "".join(
                f"-{n.lower()}-{float32_text(v)}" for n, v in self.frame)
        return sanitise_key(raw)

    @property
    def label(self) -> str:
        """For a person: ``PX4 uid 0x0123456789abcdef (bundled SITL), system 1``."""
        name = AUTOPILOT_NAMES.get(self.autopilot, self.autopilot)
        note = f" ({self.note})" if self.note else ""
        frame = ", ".join(f"{n} {float32_text(v)}" for n, v in self.frame)
        if self.uid:
            return f"{name} uid {self.uid:#018x}{note}, system {self.system_id}"
        if self.uid2:
            return f"{name} uid2 {self.uid2}{note}, system {self.system_id}"
        what = f", {frame}" if frame else ", no frame parameters"
        return f"{name} system {self.system_id}{what}{note} (no uid: weak identity)"


# ---------------------------------------------------------------------------------------
# Parameter fingerprint and link
# ---------------------------------------------------------------------------------------


def shapes_attitude(name: str) -> bool:
    """True for a parameter name in :data:`FINGERPRINT_PATTERNS` and not excluded."""
    return name not in FINGERPRINT_EXCLUDED and any(fnmatchcase(name, p) for p, _ in FINGERPRINT_PATTERNS)


@dataclass(frozen=True)
class ParamFingerprint:
    """A short hex ``digest`` of the attitude-loop parameters and the ``params`` it was
    made from (``(name, value)`` pairs, sorted, values as float32 text gives them).
    ``digest == ""`` is an unknown fingerprint (no such parameter could be read)."""

    digest: str = ""
    params: tuple[tuple[str, float], ...] = ()

    @property
    def known(self) -> bool:
        return bool(self.digest)

    @property
    def values(self) -> dict[str, float]:
        return dict(self.params)

    def __str__(self) -> str:
        return self.digest or "unknown"


def fingerprint_of(params: Mapping[str, float | None]) -> ParamFingerprint:
    """The fingerprint of a vehicle's parameters (name → value, ``None`` = not read).

    Keeps the names :func:`shapes_attitude` accepts, rounds each value to float32 (the
    wire's precision, :func:`float32_text`) and hashes the sorted ``NAME=value`` lines
    (SHA-256, first :data:`DIGEST_CHARS` hex digits). No such parameter: unknown (``""``).
    """
    kept = {n: float32_text(v) for n, v in params.items() if v is not None and shapes_attitude(n)}
    if not kept:
        return ParamFingerprint()
    lines = "\n".join(f"{n}={kept[n]}" for n in sorted(kept))
    digest = hashlib.sha256(lines.encode("ascii", "replace")).hexdigest()[:DIGEST_CHARS]
    return ParamFingerprint(digest, tuple((n, float(kept[n])) for n in sorted(kept)))


def fingerprint_changes(stored: ParamFingerprint, now: ParamFingerprint) -> list[str]:
    """What changed between two fingerprints, one phrase per parameter
    (``ATC_RAT_RLL_P 0.135 -> 0.2``, ``MOT_SPIN_MIN not reported now``)."""
    old, new = stored.values, now.values
    out = []
    for name in sorted(set(old) | set(new)):
        if name not in new:
            out.append(f"{name} {float32_text(old[name])} -> not reported now")
        elif name not in old:
            out.append(f"{name} new: {float32_text(new[name])}")
        elif float32_text(old[name]) != float32_text(new[name]):
            out.append(f"{name} {float32_text(old[name])} -> {float32_text(new[name])}")
    return out


@dataclass(frozen=True)
class LinkInfo:
    """The link a model was flown over: URL ``scheme`` (``udpin``, ``tcp``, ``serial``),
    ``backend`` (``pymavlink``, ``mavsdk``), the control ``loop_rate_hz`` (Hz), and the
    link's measured ``round_trip_s`` and ``jitter_s`` (s; NaN: not measured, a model
    fitted before the link was measured: taken as flown over loopback, 0)."""

    scheme: str = ""
    backend: str = ""
    loop_rate_hz: float = float("nan")
    # measured, not part of what the link is (NaN, "not measured", compares unequal to itself)
    round_trip_s: float = field(default=float("nan"), compare=False)
    jitter_s: float = field(default=float("nan"), compare=False)
