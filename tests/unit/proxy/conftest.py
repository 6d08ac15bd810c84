"""Real MAVLink frames packed by pymavlink (1 and 2, signed, unknown ids), for the proxy's tests."""

from __future__ import annotations

import asyncio
import struct
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.proxy.framing import crc16_mcrf4xx

UNKNOWN_MSGID = 60123  # not in the ardupilotmega dialect


class Packer:
    """pymavlink encoders with a running sequence number (one sender = one source)."""

    def __init__(self, system: int = 1, component: int = 1, version: int = 2, key: bytes | None = None) -> None:
        dialect: Any = mavlink2 if version == 2 else mavlink1
        self.mav: Any = dialect.MAVLink(None, system, component)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = 1

    def pack(self, msg: Any) -> bytes:
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def attitude(self, ms: int) -> bytes:
        return self.pack(self.mav.attitude_encode(ms, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03))

    def heartbeat(self) -> bytes:
        return self.pack(self.mav.heartbeat_encode(13, 12, 1, 0, 3))

    def local_position(self, ms: int) -> bytes:
        return self.pack(self.mav.local_position_ned_encode(ms, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))

    def imu(self, us: int) -> bytes:
        return self.pack(self.mav.highres_imu_encode(us, 0.1, 0.2, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7))


def unknown_frame(payload: bytes = b"\x01\x02\x03\x04\x05", seq: int = 0) -> bytes:
    """A well-formed MAVLink 2 frame of a message id no dialect here knows (any CRC_EXTRA)."""
    hdr = struct.pack("<BBBBBBB", len(payload), 0, 0, seq, 7, 9, UNKNOWN_MSGID & 0xFF) + struct.pack(
        "<H", UNKNOWN_MSGID >> 8)
    crc = crc16_mcrf4xx(hdr + payload + b"\x42")
    return b"\xfd" + hdr + payload + struct.pack("<H", crc)


@pytest.fixture
def packer() -> Callable[..., Packer]:
    """``packer(system=1, component=1, version=2, key=None)``."""
    return Packer


@pytest.fixture
def unknown() -> Callable[..., bytes]:
    return unknown_frame


@pytest.fixture
def telemetry() -> Callable[..., list[bytes]]:
    """``telemetry(n, dt_ms=4)``: n vehicle frames (ATTITUDE, LOCAL_POSITION_NED, HIGHRES_IMU, …)."""

    def make(n: int, dt_ms: int = 4, system: int = 1) -> list[bytes]:
        p = Packer(system, 1)
        out = []
        for i in range(n):
            ms = 1000 + i * dt_ms
            kind = i % 4
            if kind == 0:
                out.append(p.attitude(ms))
            elif kind == 1:
                out.append(p.local_position(ms))
            elif kind == 2:
                out.append(p.imu(ms * 1000))
            else:
                out.append(p.heartbeat())
        return out

    return make


@pytest.fixture
def pymavlink_rx() -> Callable[[], Any]:
    """A fresh pymavlink receiver (robust parsing: BAD_DATA instead of exceptions)."""

    def make() -> Any:
        rx = mavlink2.MAVLink(None, 255, 0)
        rx.robust_parsing = True
        return rx

    return make


class MavPeer(asyncio.DatagramProtocol):
    """A real MAVLink endpoint on a loopback UDP socket (pymavlink's parser and packer).

    It plays the app or the vehicle: sends what it is told to ``remote`` (or, if unset,
    to whoever spoke to it last), and records every datagram and parsed message.
    """

    def __init__(self, system: int = 255, component: int = 190) -> None:
        self.mav: Any = mavlink2.MAVLink(None, system, component)
        self.mav.robust_parsing = True
        self.transport: asyncio.DatagramTransport | None = None
        self.remote: tuple[str, int] | None = None
        self.last_addr: Any = None
        self.raw: list[bytes] = []
        self.msgs: list[Any] = []
        self.bad = 0
        self.changed = asyncio.Event()

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.last_addr = addr
        self.raw.append(data)
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                self.bad += 1
            else:
                self.msgs.append(m)
        self.changed.set()

    @property
    def address(self) -> tuple[str, int]:
        assert self.transport is not None
        a = self.transport.get_extra_info("sockname")
        return (str(a[0]), int(a[1]))

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None
        self.transport.sendto(data, self.remote or self.last_addr)

    def send(self, msg: Any) -> bytes:
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.send_raw(buf)
        return buf

    async def wait_until(self, cond: Callable[[], bool], timeout_s: float = 5.0, what: str = "") -> None:
        async def _wait() -> None:
            while not cond():
                self.changed.clear()
                await self.changed.wait()

        try:
            await asyncio.wait_for(_wait(), timeout_s)
        except TimeoutError:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or cond}") from None


@pytest.fixture
async def mav_peer() -> AsyncIterator[Callable[..., Any]]:
    """``await mav_peer(system=255, component=190, port=0)``: a bound MavPeer, closed at teardown."""
    made: list[MavPeer] = []

    async def make(system: int = 255, component: int = 190, port: int = 0) -> MavPeer:
        loop = asyncio.get_running_loop()
        _, proto = await loop.create_datagram_endpoint(lambda: MavPeer(system, component),
                                                       local_addr=("127.0.0.1", port))
        made.append(proto)
        return proto

    yield make
    for p in made:
        if p.transport is not None:
            p.transport.close()
