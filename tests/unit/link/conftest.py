"""A tiny real MAVLink vehicle over loopback UDP, for testing the link's transport.

It is a genuine peer (its own pymavlink codec and socket), not a mock of the link: it
sends what an autopilot sends and answers what an autopilot answers, with knobs for
the cases the tests need (deny a mode with a STATUSTEXT, skip sequence numbers, send
junk, speak as another system).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2


class PeerVehicle(asyncio.DatagramProtocol):
    """Binds 127.0.0.1:0 and sends to ``gcs_addr`` (like the SITL's udpout API link)."""

    def __init__(self, system: int = 1, component: int = 1, autopilot: int = 12) -> None:
        self.mav: Any = mavlink2.MAVLink(None, system, component)
        self.mav.robust_parsing = True
        self.autopilot = autopilot
        self.gcs_addr: tuple[str, int] | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self.received: list[Any] = []
        self.got_message = asyncio.Event()
        self.armed = False
        self.custom_mode = 0
        self.deny_modes: dict[int, str] = {}  # custom_mode -> STATUSTEXT reason
        self.ack_commands = True
        self.params: dict[str, float] = {"GUID_OPTIONS": 0.0}
        self.refuse_streams: set[int] = set()
        self.answer_version = True
        self.vendor_id, self.product_id, self.sw_version = 0x1234, 0x0001, (4 << 24) | (8 << 16)
        self.t_s = 0.0

    # -- asyncio protocol ---------------------------------------------------------
    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if self.gcs_addr is None:
            self.gcs_addr = addr  # a udpin vehicle: learn the ground station from its packet
        for msg in self.mav.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            self.got_message.set()
            self._answer(msg)

    # -- sending ------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        assert self.transport is not None and self.gcs_addr is not None
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.last_sent = bytes(buf)
        self.transport.sendto(buf, self.gcs_addr)

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None and self.gcs_addr is not None
        self.transport.sendto(data, self.gcs_addr)

    def heartbeat(self) -> None:
        base = 1 | (128 if self.armed else 0)
        self.send(self.mav.heartbeat_encode(13, self.autopilot, base, self.custom_mode, 4 if self.armed else 3))

    def telemetry(self, t_s: float, roll_rad: float = 0.0, accel_frd: tuple[float, float, float] = (0.0, 0.0, -9.80665)) -> None:
        """One complete state at vehicle time ``t_s`` plus the wind truth."""
        ms = int(round(t_s * 1000))
        cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
        self.send(self.mav.local_position_ned_encode(ms, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))
        self.send(self.mav.attitude_quaternion_encode(ms, cr, sr, 0.0, 0.0, 0.01, 0.02, 0.03))
        self.send(self.mav.highres_imu_encode(int(round(t_s * 1e6)), *accel_frd, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x7))
        self.send(self.mav.debug_vect_encode(b"WIND_TRUE", int(round(t_s * 1e6)), 0.5, -0.25, 0.0))

    def _answer(self, msg: Any) -> None:
        t = msg.get_type()
        if t == "COMMAND_LONG" and self.ack_commands:
            result = 0
            if msg.command == 400:
                self.armed = msg.param1 > 0.5
            elif msg.command == 176:
                if self.autopilot == 3:
                    mode = int(msg.param2)
                else:
                    mode = (int(msg.param3) << 24) | (int(msg.param2) << 16)
                if mode in self.deny_modes:
                    result = 2
                    self.send(self.mav.statustext_encode(4, self.deny_modes[mode].encode()))
                else:
                    self.custom_mode = mode
            if msg.command == 511 and int(msg.param1) in self.refuse_streams:
                result = 2  # as ArduPilot for a message id it does not have
                self.send(self.mav.statustext_encode(6, f"No ap_message for mavlink id ({int(msg.param1)})".encode()))
            self.send(self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
            if msg.command == 512 and int(msg.param1) == 148 and self.answer_version:
                self.send(self.mav.autopilot_version_encode(
                    8192, self.sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, self.vendor_id, self.product_id, 77))
            if result == 0:
                self.heartbeat()
        elif t == "PARAM_REQUEST_READ":
            name = msg.param_id
            if name in self.params:
                self.send(self.mav.param_value_encode(name.encode(), self.params[name], 6, len(self.params), 0))
        elif t == "PARAM_SET":
            self.params[msg.param_id] = float(msg.param_value)
            self.send(self.mav.param_value_encode(msg.param_id.encode(), float(msg.param_value), 6, len(self.params), 0))

    async def wait_for(self, mtype: str, timeout_s: float = 2.0, pred: Any = None) -> Any:
        async def _wait() -> Any:
            i = 0
            while True:
                while i < len(self.received):
                    m = self.received[i]
                    i += 1
                    if m.get_type() == mtype and (pred is None or pred(m)):
                        return m
                self.got_message.clear()
                await self.got_message.wait()

        return await asyncio.wait_for(_wait(), timeout_s)


@pytest.fixture
async def peer_factory() -> AsyncIterator[Any]:
    """Start PeerVehicle endpoints on ephemeral loopback ports; closed at teardown."""
    made: list[PeerVehicle] = []

    async def make(**kw: Any) -> PeerVehicle:
        loop = asyncio.get_running_loop()
        _, proto = await loop.create_datagram_endpoint(lambda: PeerVehicle(**kw), local_addr=("127.0.0.1", 0))
        made.append(proto)
        return proto

    yield make
    for p in made:
        if p.transport is not None:
            p.transport.close()
