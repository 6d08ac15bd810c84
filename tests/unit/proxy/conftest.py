"""Real MAVLink frames packed by pymavlink (1 and 2, signed, unknown ids), for the proxy's tests."""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.proxy.frames import crc16_mcrf4xx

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
