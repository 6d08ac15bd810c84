"""TCP (client and server) and serial error paths of the pymavlink backend, on loopback."""

from __future__ import annotations

import asyncio
import socket
from typing import Any

import pytest

from hexdob_gcs.link import LinkError, open_link
from hexdob_gcs.link.codec import MavCodec


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_tcp_client_talks_to_a_tcp_vehicle() -> None:
    vehicle = MavCodec(1, 1)
    got_gcs_heartbeat = asyncio.Event()

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.write(vehicle.pack(vehicle.mav.heartbeat_encode(13, 12, 1, 0, 3)))
        await writer.drain()
        rx = MavCodec(1, 1)
        while not got_gcs_heartbeat.is_set():
            data = await reader.read(1024)
            if not data:
                return
            if any(m.get_type() == "HEARTBEAT" and m.type == 6 for m in rx.feed(data)):
                got_gcs_heartbeat.set()
        writer.close()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        async with open_link(f"tcp://127.0.0.1:{port}") as link:
            await link.wait_vehicle(timeout_s=2.0)
            await asyncio.wait_for(got_gcs_heartbeat.wait(), 2.0)
            assert link.heartbeat is not None and link.heartbeat.mav_type == 13
    finally:
        server.close()
        await server.wait_closed()


async def test_tcpin_serves_the_first_client() -> None:
    port = _free_tcp_port()
    async with open_link(f"tcpin:127.0.0.1:{port}") as link:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        vehicle = MavCodec(1, 1)
        writer.write(vehicle.pack(vehicle.mav.heartbeat_encode(13, 3, 1, 5, 3)))
        await writer.drain()
        await link.wait_vehicle(timeout_s=2.0)
        assert link.snapshot.status.mode.value == "HOLD"  # ArduPilot LOITER
        writer.close()


async def test_tcp_connect_refused_is_a_clear_link_error() -> None:
    port = _free_tcp_port()
    link = open_link(f"tcp:127.0.0.1:{port}")
    with pytest.raises(LinkError, match=f"cannot connect to tcp:127.0.0.1:{port}"):
        await link.open()


async def test_missing_serial_device_is_a_clear_link_error() -> None:
    link = open_link("/dev/ttyHEXDOB_NOPE,115200")
    with pytest.raises(LinkError, match="cannot open serial port /dev/ttyHEXDOB_NOPE at 115200 baud"):
        await link.open()


async def test_udp_port_in_use_is_a_clear_link_error(peer_factory: Any) -> None:
    async with open_link("udpin:127.0.0.1:0") as first:
        port = first.local_address[1]  # type: ignore[attr-defined]
        with pytest.raises(LinkError, match=f"cannot open udpin:127.0.0.1:{port}"):
            await open_link(f"udpin:127.0.0.1:{port}").open()
