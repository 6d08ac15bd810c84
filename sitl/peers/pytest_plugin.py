"""Pytest fixtures for tests that run the real autopilots (import them into a conftest).

::

    # tests/<folder>/conftest.py
    from sitl.peers.pytest_plugin import (  # noqa: F401
        ardupilot_binary, ardupilot_factory, ardupilot_sitl, px4_factory, px4_folder, px4_sitl)

    async def test_something(ardupilot_factory):
        ap = await ardupilot_factory(wind="steady-5", params={"GUID_OPTIONS": 8})
        gcs = await PeerGcs.connect(ap.gcs_url)              # SERIAL1, system 255
        ...

- ``ardupilot_binary`` / ``px4_folder`` (session): the binary, or a skip that says why
  (the :class:`~sitl.peers.PeerNotFound` text: which variable, which default path);
- ``ardupilot_factory`` / ``px4_factory``: start launchers with any options (ArduPilot at
  speedup 10 unless told); every one started is stopped at teardown, also on failure;
- ``ardupilot_sitl`` / ``px4_sitl``: one ready vehicle with the defaults (calm).

:class:`PeerGcs` is a small asyncio GCS for tests (the app's link is what is under test
elsewhere): parameters, commands with their ACK, stream rates, simulated time.
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from sitl.peers.ardupilot import ArduPilotSitl, require_ardupilot
from sitl.peers.common import PeerNotFound
from sitl.peers.mavconn import MavConn
from sitl.peers.px4 import Px4Sitl, require_px4, require_px4_build

__all__ = [
    "PeerGcs",
    "ardupilot_binary",
    "ardupilot_factory",
    "ardupilot_or_skip",
    "ardupilot_sitl",
    "px4_factory",
    "px4_folder",
    "px4_or_skip",
    "px4_sitl",
]


def ardupilot_or_skip() -> Path:
    """The ArduPilot binary, or ``pytest.skip`` with the reason (which env var, which default)."""
    try:
        return require_ardupilot()
    except PeerNotFound as exc:
        pytest.skip(f"ArduPilot SITL not available: {exc}")


def px4_or_skip() -> Path:
    """The PX4 SITL folder, or ``pytest.skip`` with the reason."""
    try:
        return require_px4()
    except PeerNotFound as exc:
        pytest.skip(f"PX4 SITL not available: {exc}")


@pytest.fixture(scope="session")
def ardupilot_binary() -> Path:
    return ardupilot_or_skip()


@pytest.fixture(scope="session")
def px4_folder() -> Path:
    return px4_or_skip()


@pytest.fixture
async def ardupilot_factory(ardupilot_binary: Path) -> AsyncIterator[Callable[..., Awaitable[ArduPilotSitl]]]:
    """``await make(**ArduPilotSitl options)`` → a started launcher (speedup 10 by default)."""
    started: list[ArduPilotSitl] = []

    async def make(**kw: Any) -> ArduPilotSitl:
        kw.setdefault("speedup", 10.0)
        kw.setdefault("binary", ardupilot_binary)
        ap = ArduPilotSitl(**kw)
        started.append(ap)
        await ap.start()
        return ap

    try:
        yield make
    finally:
        for ap in started:
            await ap.stop()


@pytest.fixture
async def ardupilot_sitl(ardupilot_factory: Callable[..., Awaitable[ArduPilotSitl]]) -> ArduPilotSitl:
    """A ready ArduCopter hexa at speedup 10 in calm air."""
    return await ardupilot_factory()


@pytest.fixture
async def px4_factory(px4_folder: Path) -> AsyncIterator[Callable[..., Awaitable[Px4Sitl]]]:
    """``await make(**Px4Sitl options)`` → a started, ready PX4 SITL (``build="1.17"`` or
    ``"1.18"``: that build, skipped saying why when it is absent; else ``px4_folder``)."""
    started: list[Px4Sitl] = []

    async def make(**kw: Any) -> Px4Sitl:
        if kw.get("build") is not None:  # that build, or a skip saying why
            try:
                require_px4_build(kw["build"])
            except PeerNotFound as exc:
                pytest.skip(f"PX4 SITL build {kw['build']} not available: {exc}")
        else:
            kw.setdefault("folder", px4_folder)
        px = Px4Sitl(**kw)
        started.append(px)
        await px.start()
        return px

    try:
        yield make
    finally:
        for px in started:
            await px.stop()


@pytest.fixture
async def px4_sitl(px4_factory: Callable[..., Awaitable[Px4Sitl]]) -> Px4Sitl:
    """A ready PX4 SIH quadrotor on the first free instance ≥ 1 (so system id ≥ 2)."""
    return await px4_factory()


class PeerGcs:
    """An asyncio GCS over one MAVLink link (system 255, as ``MAV_GCS_SYSID`` expects).

    ``time_boot_s`` follows the vehicle's simulated time (``ATTITUDE`` / ``SYSTEM_TIME``
    ``time_boot_ms``); :attr:`param_log` holds every PARAM_VALUE seen with that time.
    """

    def __init__(self, conn: MavConn, target_system: int) -> None:
        self.conn = conn
        self.mav = conn.mav
        self.target_system = target_system
        self.time_boot_s = 0.0
        self.param_log: list[tuple[float, str, float]] = []
        self.statustexts: list[str] = []
        conn.add_listener(self._on)

    @classmethod
    async def connect(cls, url: str, target_system: int = 1, *, src_system: int = 255,
                      src_component: int = 190) -> PeerGcs:
        conn = await MavConn.open_url(url, src_system=src_system, src_component=src_component)
        gcs = cls(conn, target_system)
        if url.startswith("udpout"):  # a UDP server learns our address from our first packet
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, active
        return gcs

    def _on(self, m: Any) -> None:
        if m.get_srcSystem() != self.target_system:
            return
        kind = m.get_type()
        if kind in ("ATTITUDE", "SYSTEM_TIME", "LOCAL_POSITION_NED"):
            self.time_boot_s = max(self.time_boot_s, m.time_boot_ms * 1e-3)
        elif kind == "PARAM_VALUE":
            self.param_log.append((self.time_boot_s, str(m.param_id), float(m.param_value)))
        elif kind == "STATUSTEXT":
            self.statustexts.append(str(m.text))

    def close(self) -> None:
        self.conn.close()

    async def heartbeat(self, timeout_s: float = 10.0) -> Any:
        """The next HEARTBEAT of the target's autopilot component."""
        return await self.conn.wait_type("HEARTBEAT", timeout_s, lambda m: m.get_srcSystem() == self.target_system
                                         and m.get_srcComponent() == 1)

    async def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        """COMMAND_LONG and its COMMAND_ACK result (MAV_RESULT)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target_system, 1, command, 0, *p)
        ack = await self.conn.wait_type("COMMAND_ACK", timeout_s, lambda m: m.command == command)
        return int(ack.result)

    async def request_interval(self, msg_id: int, rate_hz: float) -> int:
        """SET_MESSAGE_INTERVAL (simulated Hz); the ACK result."""
        return await self.command(511, msg_id, 1e6 / rate_hz)

    async def get_param(self, name: str, timeout_s: float = 3.0) -> float:
        """PARAM_REQUEST_READ → the value (TimeoutError when nothing answers)."""
        self.mav.param_request_read_send(self.target_system, 1, name.encode("ascii"), -1)
        m = await self.conn.wait_type("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)
        return float(m.param_value)

    async def wait_time(self, time_boot_s: float, timeout_s: float) -> None:
        """Until the vehicle's simulated clock reaches ``time_boot_s`` (needs a timed stream).

        ``TimeoutError`` after ``timeout_s`` of wall time.
        """
        deadline = time.monotonic() + timeout_s
        while self.time_boot_s < time_boot_s:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"simulated time {self.time_boot_s:.2f} s did not reach {time_boot_s:.2f} s "
                                   f"in {timeout_s:g} s")
            await self.conn.wait(lambda m: True, left)
