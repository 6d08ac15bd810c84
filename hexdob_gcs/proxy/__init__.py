"""A fault-injecting MAVLink proxy: seeded loss, delay, duplication, reordering, corruption
and blackouts per frame and per direction, between a ground station/app and a vehicle.

* :mod:`~hexdob_gcs.proxy.framing`: sans-IO frame splitter (MAVLink 1/2, signed, garbage).
* :mod:`~hexdob_gcs.proxy.core`: sans-IO fault channel and scheduler, seeded, clock-free.
* :mod:`~hexdob_gcs.proxy.profile`: TOML profiles (``configs/link-faults/``), validated.
* :mod:`~hexdob_gcs.proxy.transport`: :class:`FaultProxy`, the asyncio proxy.
* :mod:`~hexdob_gcs.cli.proxy`: ``hexdob-gcs proxy``.

Example::

    from hexdob_gcs.proxy import FaultProxy

    async with FaultProxy("udpin:127.0.0.1:0", "udpin:127.0.0.1:14540", "loss30", seed=1) as proxy:
        ...  # the app connects with proxy.app_url
        proxy.blackout(2.0)
        print(proxy.stats()["downlink"]["dropped"])
"""

from __future__ import annotations

from hexdob_gcs.proxy.core import FaultChannel, ProxyCore, Release
from hexdob_gcs.proxy.framing import FrameSplitter, Kind, Unit
from hexdob_gcs.proxy.profile import DirectionFaults, FaultProfile, builtin_profiles, load_profile
from hexdob_gcs.proxy.transport import (
    FaultProxy,
    ProxyError,
    ProxyOpenError,
    ProxyTimeout,
    ProxyUrlError,
)

__all__ = [
    "DirectionFaults",
    "FaultChannel",
    "FaultProfile",
    "FaultProxy",
    "FrameSplitter",
    "Kind",
    "ProxyCore",
    "ProxyError",
    "ProxyOpenError",
    "ProxyTimeout",
    "ProxyUrlError",
    "Release",
    "Unit",
    "builtin_profiles",
    "load_profile",
]
