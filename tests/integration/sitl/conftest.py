"""Helpers for the SITL integration tests: a real pymavlink client over loopback UDP.

Every wait is on a message with a timeout; no sleeps are used for synchronisation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink import mavutil

PX4_OFFBOARD = 6 << 16
PX4_HOLD = (3 << 24) | (4 << 16)
PX4_LAND = (6 << 24) | (4 << 16)


class MavClient:
    """A pymavlink connection plus the waits the tests need (all bounded)."""

    def __init__(self, url: str, source_system: int = 255, source_component: int = 0) -> None:
        self.conn: Any = mavutil.mavlink_connection(url, source_system=source_system,
                                                    source_component=source_component, dialect="ardupilotmega")
        self.mav = self.conn.mav
        self.statustexts: list[str] = []
        self.last_heartbeat: Any = None
        self.last: dict[str, Any] = {}
        self.step_ms: int | None = None  # sim time of the last lockstep reply (ms)

    def close(self) -> None:
        self.conn.close()

    def recv(self, timeout_s: float) -> Any:
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is None:
            return None
        kind = m.get_type()
        self.last[kind] = m
        if kind == "STATUSTEXT":
            self.statustexts.append(m.text)
        elif kind == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
            self.last_heartbeat = m
        return m

    def wait(self, kind: str | tuple[str, ...], cond: Callable[[Any], bool] = lambda m: True,
             timeout_s: float = 5.0) -> Any:
        kinds = (kind,) if isinstance(kind, str) else kind
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            m = self.recv(min(left, 0.5))
            if m is not None and m.get_type() in kinds and cond(m):
                return m
        raise AssertionError(f"no {kinds} matching the condition within {timeout_s} s; "
                             f"statustexts {self.statustexts[-5:]}")

    def heartbeat(self, timeout_s: float = 5.0) -> Any:
        return self.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1,
                         timeout_s)

    def command(self, command: int, *params: float, timeout_s: float = 2.0) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, command, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout_s)

    def attitude_sp(self, thrust: float, q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
                    type_mask: int = 7) -> None:
        self.mav.set_attitude_target_send(0, 1, 1, type_mask, list(q), 0.0, 0.0, 0.0, thrust)

    def barrier(self) -> None:
        """Wait until everything the SITL sent before now has arrived.

        A COMMAND_ACK is sent after every message the SITL queued before it (one socket,
        FIFO on loopback), so once it is read nothing older is still in flight.
        """
        self.command(512, 242)

    def step(self, thrust: float, timeout_s: float = 2.0, **kw: Any) -> Any:
        """Lockstep: send one setpoint, return the LOCAL_POSITION_NED of the new time.

        The first step after an idle period is followed by a barrier, so telemetry the
        free-running SITL sent before the setpoint is not taken for the step's reply.
        """
        self.attitude_sp(thrust, **kw)
        if self.step_ms is None:
            self.barrier()
            m = self.last["LOCAL_POSITION_NED"]
        else:
            prev = self.step_ms
            m = self.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > prev, timeout_s)
        self.step_ms = m.time_boot_ms
        return m


def quat_roll(roll_rad: float) -> tuple[float, float, float, float]:
    return (math.cos(roll_rad / 2), math.sin(roll_rad / 2), 0.0, 0.0)


@pytest.fixture
def mav_client() -> Iterator[Callable[..., MavClient]]:
    made: list[MavClient] = []

    def make(url: str, **kw: Any) -> MavClient:
        c = MavClient(url, **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


@pytest.fixture
def px4_modes() -> dict[str, int]:
    return {"OFFBOARD": PX4_OFFBOARD, "HOLD": PX4_HOLD, "LAND": PX4_LAND}
