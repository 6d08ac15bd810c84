"""Vehicle links: one async interface, pymavlink and MAVSDK backends.

Identity: both backends speak as system 245, component 190 (MAVSDK's own ground-station
default, MAV_COMP_ID_MISSIONPLANNER) unless told otherwise. ArduPilot accepts RC override
and counts GCS-failsafe heartbeats only from MAV_GCS_SYSID (255 by default): pass
``source_system=255`` when that matters.

Backends differ in what they can see: pymavlink counts sequence gaps (packets lost) and
CRC failures and taps raw packets; MAVSDK hides sequence numbers (``packets_lost`` stays
0) and its packet tap re-encodes the decoded messages. Both assemble states the same
way (:mod:`hexdob_gcs.link.hub`).

Example::

    from hexdob_gcs.link import open_link
    async with open_link("udpin:127.0.0.1:14540") as link:
        await link.wait_vehicle(timeout_s=10)
        state = await link.next_state(after_t_s=-1.0, timeout_s=1.0)
"""

from __future__ import annotations

from typing import Any

from hexdob_gcs.link.base import (
    CommandDenied,
    ConnectTimeout,
    LinkError,
    TelemetryTimeout,
    UnsupportedUrl,
    VehicleLink,
)
from hexdob_gcs.link.urls import LinkUrl, parse_url
from hexdob_gcs.types import Autopilot

DEFAULT_SOURCE_SYSTEM = 245
DEFAULT_SOURCE_COMPONENT = 190
BACKENDS = ("pymavlink", "mavsdk")


def open_link(
    url: str,
    backend: str = "pymavlink",
    *,
    autopilot: Autopilot | str | None = None,
    source_system: int = DEFAULT_SOURCE_SYSTEM,
    source_component: int = DEFAULT_SOURCE_COMPONENT,
    target_system: int | None = None,
    target_component: int = 1,
    **options: Any,
) -> VehicleLink:
    """Create (not yet open) a vehicle link; use it as ``async with``.

    Parameters
    ----------
    url
        pymavlink (``udpin:H:P``, ``udpout:H:P``, ``tcp:H:P``, ``/dev/ttyX[,baud]``) or
        MAVSDK (``udpin://H:P``, ``udpout://H:P``, ``tcp://H:P``, ``serial:///dev/ttyX:baud``)
        form; either backend takes either form.
    backend
        ``"pymavlink"`` or ``"mavsdk"``.
    autopilot
        Force the flavour (``Autopilot.PX4``/``"px4"``, ``Autopilot.ARDUPILOT``/``"ardupilot"``);
        ``None`` detects it from the vehicle's heartbeat.
    target_system
        The vehicle's MAVLink system id; ``None`` (default) flies the first autopilot
        heard on the link, as QGroundControl and MAVSDK do (PX4 numbers a multi-vehicle
        setup's instance i as system i + 1).
    options
        Backend options: ``heartbeat_rate_hz`` (1.0), ``stream_rate_hz`` (ArduPilot stream
        requests, 100.0), ``set_guid_options`` (ArduPilot: set GUID_OPTIONS bit 3 when
        entering OFFBOARD so thrust is normalized; True), ``stream_check_s`` (how often
        ArduPilot's streams are checked against their rate, 5.0), ``signing_key`` (32 bytes,
        :func:`hexdob_gcs.link.signing.load_signing_key`: sign everything sent, accept only
        signed messages; pymavlink only), ``signing_link_id`` (1); MAVSDK only: ``route_logs``
        (send MAVSDK's log lines to the Python logger ``mavsdk`` instead of stdout; True).

    Raises
    ------
    UnsupportedUrl
        Unknown scheme or malformed address (at once, before any I/O).
    ValueError
        Unknown backend or autopilot name.
    """
    parse_url(url)  # fail early, with the accepted forms
    ap: Autopilot | None
    if isinstance(autopilot, str):
        try:
            ap = Autopilot(autopilot.lower())
        except ValueError:
            raise ValueError(
                f"autopilot {autopilot!r} is not one of {', '.join(a.value for a in Autopilot)}"
            ) from None
    else:
        ap = autopilot
    common: dict[str, Any] = {
        "autopilot": ap,
        "source_system": source_system,
        "source_component": source_component,
        "target_system": target_system,
        "target_component": target_component,
        **options,
    }
    # the backends are imported here: a user of the codec alone (the SITL) loads neither,
    # and mavsdk is an optional dependency
    if backend == "pymavlink":
        from hexdob_gcs.link.pymavlink_link import PymavlinkLink

        return PymavlinkLink(url, **common)
    if backend == "mavsdk":
        from hexdob_gcs.link.mavsdk_link import MavsdkLink

        return MavsdkLink(url, **common)
    raise ValueError(f"backend {backend!r} is not one of {', '.join(BACKENDS)}")


__all__ = [
    "BACKENDS",
    "CommandDenied",
    "ConnectTimeout",
    "LinkError",
    "LinkUrl",
    "TelemetryTimeout",
    "UnsupportedUrl",
    "VehicleLink",
    "open_link",
    "parse_url",
]
