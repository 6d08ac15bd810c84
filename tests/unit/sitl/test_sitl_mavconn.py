"""The peer launchers' connection over loopback, without an autopilot: UDP both ways
(listener learns the sender), TCP, and the URL check (the app's parser, its own words)."""

from __future__ import annotations

import asyncio

import pytest

from sitl.peers.mavconn import MavConn, MavConnClosed

pytestmark = pytest.mark.timeout(20)


async def test_udp_listener_answers_whoever_spoke_last() -> None:
    server = await MavConn.udp_listen("127.0.0.1", 0, src_system=1, src_component=1)
    assert server.local_address is not None
    port = server.local_address[1]
    client = await MavConn.open_url(f"udpout:127.0.0.1:{port}", src_system=255, src_component=190)
    try:
        server.mav.heartbeat_send(2, 3, 0, 0, 4)  # nobody has spoken yet: dropped, no error
        client.mav.heartbeat_send(6, 8, 0, 0, 4)
        hb = await server.wait_type("HEARTBEAT", 5.0)
        assert (hb.get_srcSystem(), hb.type) == (255, 6)
        server.mav.heartbeat_send(2, 3, 0, 0, 4)
        back = await client.wait_type("HEARTBEAT", 5.0)
        assert (back.get_srcSystem(), back.type) == (1, 2)
        assert client.latest["HEARTBEAT"] is back and client.n_rx == 1
    finally:
        client.close()
        server.close()
    assert not server.is_open
    with pytest.raises(MavConnClosed):
        server.mav.heartbeat_send(2, 3, 0, 0, 4)


async def test_tcp_stream_keeps_a_frame_split_across_reads() -> None:
    got: asyncio.Queue[bytes] = asyncio.Queue()
    writers: list[asyncio.StreamWriter] = []

    async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writers.append(writer)
        got.put_nowait(await reader.read(1024))

    srv = await asyncio.start_server(on_client, "127.0.0.1", 0)
    port = srv.sockets[0].getsockname()[1]
    conn = await MavConn.open_url(f"tcp://127.0.0.1:{port}", src_system=255, src_component=190)
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 4)
        assert (await asyncio.wait_for(got.get(), 5.0))[0] == 0xFD  # MAVLink 2 on the wire
        frame = MavConn(1, 1).codec.pack(conn.mav.heartbeat_encode(2, 3, 0, 0, 4))
        writers[0].write(frame[:5])
        await writers[0].drain()
        await asyncio.sleep(0.05)
        writers[0].write(frame[5:])
        hb = await conn.wait_type("HEARTBEAT", 5.0)
        assert hb.get_srcSystem() == 1
    finally:
        conn.close()
        for w in writers:
            w.close()
        srv.close()
        await srv.wait_closed()


@pytest.mark.parametrize("url", ["serial:/dev/null", "tcpin:127.0.0.1:5760", "udpout:127.0.0.1:x"])
async def test_urls_the_launchers_cannot_use_are_refused(url: str) -> None:
    with pytest.raises(ValueError, match="bad MAVLink URL"):
        await MavConn.open_url(url, src_system=255, src_component=190)
