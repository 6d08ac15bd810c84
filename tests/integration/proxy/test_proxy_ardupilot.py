"""The proxy's TCP client side against ArduPilot's real Copter SITL (SERIAL0 on TCP)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from hexdob_gcs.proxy import FaultProxy

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

ATTITUDE = 30
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
AP = (1, 1)


async def test_arducopter_over_tcp_through_the_proxy_clean_then_lossy(
        arducopter: int, client_of: Callable[..., Any]) -> None:
    # SERIAL0 opens a moment after the process starts: the proxy retries its first connection
    async with FaultProxy("udpin:127.0.0.1:0", f"tcp:127.0.0.1:{arducopter}", "clean", seed=5,
                          connect_timeout_s=30.0, stats_interval_s=0) as proxy:
        c = await client_of(proxy)
        c.heartbeat()
        await proxy.wait_vehicle(30.0)

        def ap(kind: str) -> list[Any]:
            return [m for m in c.msgs if m.get_type() == kind and (m.get_srcSystem(), m.get_srcComponent()) == AP]

        await c.wait_until(lambda: any(m.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA for m in ap("HEARTBEAT")),
                           30.0, "ArduPilot's heartbeat through the proxy")
        # ArduPilot streams nothing until asked: ask for ATTITUDE at 50 Hz (resend until ACKed)
        for _ in range(10):
            c.send(c.mav.command_long_encode(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, ATTITUDE, 20000, 0, 0, 0, 0, 0))
            try:
                await c.wait_until(lambda: any(m.command == MAV_CMD_SET_MESSAGE_INTERVAL for m in ap("COMMAND_ACK")),
                                   2.0, "the ACK")
                break
            except AssertionError:
                continue
        await c.wait_until(lambda: len(ap("ATTITUDE")) >= 100, 30.0, "100 ATTITUDE")
        assert c.lost.get(AP, 0) == 0 and c.bad_crc == 0  # clean: nothing lost over TCP + UDP
        s = proxy.stats()
        assert s["downlink"]["dropped_total"] == 0 and s["peers"]["vehicle"] is not None
        assert s["downlink"]["bad_crc_in"] == 0 and s["internal_errors"] == 0
        # now 30 % loss on the downlink: the client's sequence gaps show it
        proxy.set_profile("loss30", {"uplink.loss": 0.0})
        got0, lost0 = c.received.get(AP, 0), c.lost.get(AP, 0)
        await c.wait_until(lambda: c.received.get(AP, 0) >= got0 + 700, 60.0, "700 more frames")
        got, lost = c.received[AP] - got0, c.lost.get(AP, 0) - lost0
        rate = lost / (got + lost)
        print(f"ArduPilot over TCP, loss30 downlink: client sequence gaps {rate:.3f} over {got + lost} frames")
        assert 0.22 < rate < 0.38
