"""Which vehicle is connected, and its attitude-loop parameters: the model store's keys.

:func:`vehicle_identity` and :func:`param_fingerprint` read them from a connected
:class:`~hexdob_gcs.link.base.VehicleLink` (AUTOPILOT_VERSION and ``get_param``, all the
parameters asked at once, as :func:`hexdob_gcs.flight.failsafe.read_failsafe_params`
does), bounded in time and never raising: a vehicle that does not answer gives a weak
identity (autopilot, system id and whatever frame parameters it answered) and an unknown
fingerprint (digest ``""``). The store itself is :mod:`hexdob_gcs.identify.store`.

Which parameters are read (each must match :data:`~hexdob_gcs.identify.vehicle.FINGERPRINT_PATTERNS`;
a name the vehicle does not have is simply not in the fingerprint):

- ArduPilot Copter: the roll and pitch angle and rate controllers (``ATC_ANG_*_P``,
  ``ATC_RAT_{RLL,PIT}_{P,I,D,FF,FLTT,FLTD,FLTE}``), the acceleration limits and input
  time constant, the tilt limit, the gyro and accelerometer filters, the motor output
  range and thrust curve;
- PX4: ``MC_{ROLL,PITCH}_P``, ``MC_{ROLL,PITCH}RATE_{P,I,D,FF,K,MAX}`` and the IMU
  cut-offs and rate;
- the bundled SITL besides: ``SIM_ATT_DELAY``, the delay of its attitude-target path.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from typing import Any

from hexdob_gcs.identify.vehicle import (
    FRAME_PARAMS,
    LinkInfo,
    ParamFingerprint,
    VehicleIdentity,
    fingerprint_of,
)
from hexdob_gcs.link.base import LinkError, UnsupportedUrl
from hexdob_gcs.link.urls import parse_url
from hexdob_gcs.types import Autopilot, VehicleInfo

#: How long each read waits in all by default (s): every parameter is asked at once.
DEFAULT_TIMEOUT_S = 3.0

_ARDUPILOT_RATE = tuple(f"ATC_RAT_{ax}_{k}" for ax in ("RLL", "PIT")
                        for k in ("P", "I", "D", "FF", "FLTT", "FLTD", "FLTE"))
_PX4_RATE = tuple(f"MC_{ax}RATE_{k}" for ax in ("ROLL", "PITCH") for k in ("P", "I", "D", "FF", "K", "MAX"))

#: The attitude-loop parameters read for the fingerprint, per autopilot.
FINGERPRINT_READS: dict[Autopilot, tuple[str, ...]] = {
    Autopilot.ARDUPILOT: ("ATC_ANG_RLL_P", "ATC_ANG_PIT_P", *_ARDUPILOT_RATE, "ATC_ACCEL_R_MAX",
                          "ATC_ACCEL_P_MAX", "ATC_RATE_FF_ENAB", "ATC_INPUT_TC", "ATC_ANGLE_MAX",
                          "INS_GYRO_FILTER", "INS_ACCEL_FILTER", "MOT_SPIN_MIN", "MOT_SPIN_MAX",
                          "MOT_SPIN_ARM", "MOT_THST_EXPO", "MOT_PWM_MIN", "MOT_PWM_MAX",
                          "MOT_BAT_VOLT_MAX", "MOT_BAT_VOLT_MIN"),
    Autopilot.PX4: ("MC_ROLL_P", "MC_PITCH_P", *_PX4_RATE, "IMU_GYRO_CUTOFF", "IMU_DGYRO_CUTOFF",
                    "IMU_ACCEL_CUTOFF", "IMU_GYRO_RATEMAX"),
    Autopilot.GENERIC: (),
}
#: Read besides on the bundled SITL (its AUTOPILOT_VERSION says it is).
BUNDLED_SITL_READS = ("SIM_ATT_DELAY",)


async def read_params(link: Any, names: Sequence[str], timeout_s: float = DEFAULT_TIMEOUT_S
                      ) -> dict[str, float | None]:
    """Read ``names`` over ``link`` all at once; ``None`` for each one not answered in
    ``timeout_s`` (s, in all) or on a link that cannot read parameters. Never raises."""

    async def read(name: str) -> float | None:
        try:
            # the backend bounds its own wait; this bounds a backend that does not
            async with asyncio.timeout(timeout_s + 0.25):
                v = await link.get_param(name, timeout_s=timeout_s)
        except Exception:  # a link error (or a backend without parameters) is a read that failed
            return None
        return float(v) if v is not None else None

    names = list(dict.fromkeys(names))
    values = await asyncio.gather(*(read(n) for n in names))
    return dict(zip(names, values, strict=True))


async def _vehicle_info(link: Any, timeout_s: float) -> VehicleInfo | None:
    """The vehicle's AUTOPILOT_VERSION, waited for up to ``timeout_s``; None if none came."""
    info = getattr(link, "vehicle_info", None)
    if info is not None:
        return info
    try:
        return await link.wait_vehicle_info(timeout_s)
    except (LinkError, TimeoutError, OSError):
        return None


def _autopilot(link: Any) -> Autopilot:
    ap = getattr(link, "autopilot", Autopilot.GENERIC)
    return ap if isinstance(ap, Autopilot) else Autopilot.GENERIC


def _note(info: VehicleInfo | None) -> str:
    if info is None:
        return "no AUTOPILOT_VERSION"
    sw = info.version_text if info.flight_sw_version else ""
    return " ".join(x for x in ("bundled SITL" if info.bundled_sitl else "", sw) if x)


async def vehicle_identity(link: Any, timeout_s: float = DEFAULT_TIMEOUT_S) -> VehicleIdentity:
    """The identity of the vehicle on ``link`` (connected: its heartbeat was heard).

    AUTOPILOT_VERSION's ``uid`` (else ``uid2``) when it reports one; otherwise a weak
    identity from the autopilot, the system id and the frame parameters
    (:data:`~hexdob_gcs.identify.vehicle.FRAME_PARAMS`) it answers. Waits at most about
    ``2 * timeout_s`` (s); never raises for a vehicle that does not answer.
    """
    info = await _vehicle_info(link, timeout_s)
    ap = _autopilot(link)
    sid = int(getattr(link, "target_system", -1))
    if sid < 0 and info is not None:
        sid = info.system_id
    sid = max(sid, 0)
    note = _note(info)
    if info is not None and (info.uid or any(info.uid2)):
        return VehicleIdentity.from_vehicle(ap, sid, uid=info.uid, uid2=info.uid2, note=note)
    frame = await read_params(link, FRAME_PARAMS.get(ap.value, ()), timeout_s)
    return VehicleIdentity.from_vehicle(ap, sid, frame=frame, note=note)


async def param_fingerprint(link: Any, timeout_s: float = DEFAULT_TIMEOUT_S) -> ParamFingerprint:
    """The fingerprint of the attitude-loop parameters of the vehicle on ``link``
    (:data:`FINGERPRINT_READS`); unknown (digest ``""``) when it answers none of them.
    Waits at most about ``timeout_s`` (s); never raises."""
    names = list(FINGERPRINT_READS.get(_autopilot(link), ()))
    info = getattr(link, "vehicle_info", None)
    if isinstance(info, VehicleInfo) and info.bundled_sitl:
        names += BUNDLED_SITL_READS
    return fingerprint_of(await read_params(link, names, timeout_s))


def link_info(url: str, backend: str, loop_rate_hz: float) -> LinkInfo:
    """The :class:`~hexdob_gcs.identify.vehicle.LinkInfo` of a connection URL (its
    transport's scheme: ``udpin``, ``udpout``, ``tcp``, ``tcpin``, ``serial``), the
    backend and the control loop rate (Hz)."""
    try:
        scheme = parse_url(url).transport.value
    except UnsupportedUrl:
        scheme = url.split(":", 1)[0] if ":" in url else ""
    return LinkInfo(scheme, backend, float(loop_rate_hz))
