"""Malformed bytes and hostile field values over UDP never crash the SITL (in-process, seeded)."""

from __future__ import annotations

import asyncio
import math
import random
from typing import Any

import pytest

from hexdob_gcs.link.codec import MavCodec
from sitl.server import SitlServer

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

WEIRD = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e30, -1e30, 1.0, 0.5, -1.0, 400.0, 21196.0]


async def test_sitl_survives_random_bytes_and_hostile_messages(caplog: pytest.LogCaptureFixture) -> None:
    rnd = random.Random(1234)
    loop = asyncio.get_running_loop()
    inbox: asyncio.Queue[bytes] = asyncio.Queue()

    class Rx(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: object) -> None:
            inbox.put_nowait(data)

    async with SitlServer(api="udpin:127.0.0.1:0", gcs=None, speed=5.0) as srv:
        assert srv.api is not None and srv.api.udp.local is not None
        transport, _ = await loop.create_datagram_endpoint(Rx, remote_addr=srv.api.udp.local)
        codec = MavCodec(255, 0)
        b = codec.mav
        rx = srv.api.udp.stats
        parsed = asyncio.Event()  # set when the server's codec has taken a datagram
        server_feed = srv.api.udp.codec.feed

        def feed(data: bytes, *, datagram: bool = False) -> list[Any]:
            try:
                return server_feed(data, datagram=datagram)
            finally:
                parsed.set()

        srv.api.udp.codec.feed = feed  # type: ignore[method-assign]
        try:
            for i in range(600):
                kind = i % 6
                if kind == 0:
                    data = bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 300)))
                elif kind == 1:  # a valid frame with flipped bits
                    raw = bytearray(codec.pack(b.heartbeat_encode(6, 8, 0, 0, 0)))
                    raw[rnd.randrange(len(raw))] ^= 1 << rnd.randrange(8)
                    data = bytes(raw)
                elif kind == 2:
                    q = [rnd.choice(WEIRD) for _ in range(4)]
                    data = codec.pack(b.set_attitude_target_encode(
                        0, 1, 1, rnd.randrange(256), q, 0, 0, 0, rnd.choice(WEIRD)))
                elif kind == 3:
                    p = [rnd.choice(WEIRD) for _ in range(7)]
                    cmd = rnd.choice([400, 176, 511, 512, 510, 22, 21, 185, 520, 410, 246, 31000])
                    data = codec.pack(b.command_long_encode(1, 1, cmd, 0, *p))
                elif kind == 4:
                    v = [rnd.choice(WEIRD) for _ in range(11)]
                    data = codec.pack(b.set_position_target_local_ned_encode(
                        0, 1, 1, rnd.choice([1, 8, 0]), rnd.randrange(4096), *v))
                else:
                    name = rnd.choice([b"COM_OF_LOSS_T", b"GUID_OPTIONS", b"SIM_SPEED", b"SIM_IDLE_T",
                                       b"MPC_XY_P", b"NOPE", b"\xff\xfe"])
                    data = codec.pack(b.param_set_encode(1, 1, name, rnd.choice(WEIRD), rnd.randrange(11)))
                # one datagram in flight at a time: a burst would overflow the socket's buffer
                # on a loaded machine, and what the kernel drops never reaches the parser
                parsed.clear()
                transport.sendto(data)
                await asyncio.wait_for(parsed.wait(), 5.0)
            # still alive and answering: an ACK for a fresh request arrives
            transport.sendto(codec.pack(b.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)))
            acked = False
            while not acked:
                data = await asyncio.wait_for(inbox.get(), 5.0)
                acked = any(m.get_type() == "COMMAND_ACK" and m.command == 512 for m in codec.feed(data, datagram=True))
            stats = srv.stats()
            assert rx.rx_datagrams == 601  # every datagram sent was parsed
            assert stats["api_rx_bad"] > 150  # 229 with this seed
            assert stats["setpoints_rejected"] > 0
            assert all(math.isfinite(v) for v in srv.plant.truth.position_ned_m)
            assert srv._tasks and not any(t.done() for t in srv._tasks)
            # handled, not merely caught: no handler raised
            assert not [r for r in caplog.records if r.levelname == "ERROR"], caplog.text[-2000:]
        finally:
            transport.close()
