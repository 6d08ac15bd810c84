"""The one datagram endpoint (hexdob_gcs.link.transport) on loopback: where it binds, whom
it sends to, what it counts."""

from __future__ import annotations

import asyncio
import errno
from typing import Any

import pytest

from hexdob_gcs.link.transport import DatagramEndpoint, bind_address, open_udp
from hexdob_gcs.link.urls import parse_url

pytestmark = pytest.mark.timeout(20)


def test_bind_address_follows_the_url() -> None:
    assert bind_address(parse_url("udpin:0.0.0.0:14550")) == ("0.0.0.0", 14550)
    assert bind_address(parse_url("udpout:127.0.0.1:14540")) == ("127.0.0.1", 0)
    assert bind_address(parse_url("udpout://localhost:14540")) == ("127.0.0.1", 0)
    assert bind_address(parse_url("udpout:10.1.2.3:14540")) == ("0.0.0.0", 0)


async def test_udpout_sends_to_its_peer_and_udpin_waits_for_one() -> None:
    got: asyncio.Queue[tuple[bytes, Any]] = asyncio.Queue()
    server = await open_udp(parse_url("udpin:127.0.0.1:0"), lambda d, a: got.put_nowait((d, a)), name="srv")
    assert server.local_address is not None and server.peer is None
    assert server.send(b"nobody") == "no_peer" and server.tx_dropped_no_peer == 1
    port = server.local_address[1]
    replies: asyncio.Queue[bytes] = asyncio.Queue()
    client = await open_udp(parse_url(f"udpout:127.0.0.1:{port}"), lambda d, a: replies.put_nowait(d))
    try:
        assert client.local_address is not None and client.local_address[0] == "127.0.0.1"
        assert client.send(b"hello") is None and client.tx_datagrams == 1
        data, addr = await asyncio.wait_for(got.get(), 5.0)
        assert data == b"hello" and server.last_addr == addr
        server.peer = addr  # the user's peer rule: here, whoever spoke
        assert server.send(b"back") is None
        assert await asyncio.wait_for(replies.get(), 5.0) == b"back"
    finally:
        client.close()
        server.close()
    assert server.local_address is None
    assert server.send(b"closed") == "no_peer"


async def test_a_taken_port_is_reported_not_shared() -> None:
    first = await open_udp(parse_url("udpin:127.0.0.1:0"), lambda d, a: None)
    try:
        assert first.local_address is not None
        with pytest.raises(OSError) as info:
            await DatagramEndpoint(lambda d, a: None).open(first.local_address)
        assert info.value.errno == errno.EADDRINUSE
    finally:
        first.close()
