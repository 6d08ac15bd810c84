"""``--forward`` on ArduPilot's own SITL (hexa, speed-up 5): MAVProxy attached through the
app while it flies take-off 2 m, a 3 s hold, land. MAVProxy sees the vehicle, its modes
and the app's d̂/u_r/u, its own requests (the parameter list, its stream rates) reach
the vehicle, and the app, speaking as ArduPilot's GCS id 255 as MAVProxy does, still
flies. Skipped, saying why, without the SITL."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import connect
from sitl.launcher import free_udp_port

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fly"))
from forward_helpers import MavProxy, named_values, seen

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(300)]


async def test_ardupilot_flies_with_mavproxy_attached_through_the_app(ardupilot_factory: Any,
                                                                     tmp_path: Path) -> None:
    ap = await ardupilot_factory(speedup=5.0, wind="calm", params={"GUID_OPTIONS": 8.0})
    port = free_udp_port()
    mp = MavProxy(tmp_path, f"udpin:127.0.0.1:{port}")  # its default stream requests
    try:
        await asyncio.to_thread(mp.wait_for, "Waiting for heartbeat")
        opts: dict[str, Any] = {"autopilot": "ardupilot", "on_exit": "land", "failsafe": "configure",
                                "connect_timeout_s": 30.0, "model": "no-identify", "forward": [f"udpout:127.0.0.1:{port}"]}
        async with connect(ap.client_url, "pymavlink", "dob", **opts) as vehicle:
            await asyncio.to_thread(mp.wait_for, "Detected vehicle 1:1", 30.0)
            assert vehicle.link.source_system == 255  # the vehicle's GCS id, as MAVProxy's own
            await vehicle.takeoff(2.0, climb_speed_m_s=1.0, settle_s=1.0)
            await vehicle.hold(3.0)
            telemetry_hz = vehicle.loop.stats()["telemetry_rate_hz"]
            await vehicle.land()
            assert not vehicle.link.snapshot.status.armed
            assert vehicle.link.target_system == 1 and not vehicle.taken_over
            stats = vehicle.forwarder.stats()
    finally:
        lines = mp.stop()
    assert telemetry_hz > 20, telemetry_hz  # the app's states kept coming beside MAVProxy's stream requests
    ep = stats["endpoints"][f"udpout:127.0.0.1:{port}"]
    assert ep["frames_out"] > 500 and ep["frames_in"] > 0 and ep["dropped_garbage_bytes"] == 0
    text = "\n".join(lines)
    assert "GUIDED_NOGPS" in text or "Mode GUIDED" in text, text[-3000:]
    msgs = mp.tlog()
    kinds = seen(msgs)
    assert kinds[("HEARTBEAT", 1, 1)] >= 2
    assert kinds[("PARAM_VALUE", 1, 1)] >= 50  # its PARAM_REQUEST_LIST reached ArduPilot
    assert {"DHAT_N", "UR_N", "U_N"} <= named_values(msgs, 255)
