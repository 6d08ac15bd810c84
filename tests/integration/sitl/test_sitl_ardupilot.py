"""The SITL's ArduPilot Copter face: GUIDED_NOGPS attitude targets, both thrust semantics."""

from __future__ import annotations

import pytest

from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

GUIDED_NOGPS = 20


async def test_ardupilot_guided_nogps_normalized_and_climb_rate_thrust(mav_client) -> None:
    async with SitlProcess(autopilot="ardupilot", lockstep=True, gcs=False, seed=6, speed=2.0) as sitl:
        c = mav_client(sitl.client_url)
        hb = c.heartbeat()
        assert (hb.type, hb.autopilot, hb.custom_mode) == (13, 3, 0)  # hexa, ArduPilot, STABILIZE
        # streams start at 0: two heartbeats (≥ 1 s) go by with no position
        c.heartbeat()
        c.heartbeat()
        assert "LOCAL_POSITION_NED" not in c.last and "ATTITUDE" not in c.last
        assert c.command(511, 32, 20000).result == 0
        assert c.command(511, 30, 20000).result == 0
        c.wait("LOCAL_POSITION_NED")
        c.wait("ATTITUDE")
        # GUID_OPTIONS bit 3: normalized thrust (INT32, C-cast encoding)
        c.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8.0, 6)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_OPTIONS").param_value == 8.0
        c.mav.param_request_read_send(1, 1, b"MOT_THST_HOVER", -1)
        hover = c.wait("PARAM_VALUE", lambda m: m.param_id == "MOT_THST_HOVER").param_value
        assert 0.2 < hover < 0.6
        assert c.command(176, 1, GUIDED_NOGPS).result == 0
        assert c.heartbeat(timeout_s=0.5).custom_mode == GUIDED_NOGPS
        assert c.command(400, 1).result == 0
        z = 0.0
        for _ in range(300):
            z = c.step(hover + 0.2).z
            if z < -2.0:
                break
        assert z < -2.0, "normalized thrust above hover did not climb"
        # GUID_OPTIONS 0: thrust is a climb-rate demand; 0.5 holds altitude
        c.mav.param_set_send(1, 1, b"GUID_OPTIONS", 0.0, 6)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_OPTIONS").param_value == 0.0
        c.step_ms = None  # the parameter exchange may have let the SITL idle
        for _ in range(200):  # 2 s to settle the climb into a hold
            lp = c.step(0.5)
        z0 = lp.z
        for _ in range(200):
            lp = c.step(0.5)
        assert abs(lp.z - z0) < 0.3 and abs(lp.vz) < 0.3
        for _ in range(200):
            lp = c.step(1.0)  # full climb demand: PILOT_SPEED_UP = 2.5 m/s
        assert -3.0 < lp.vz < -2.0
        # tilt is limited by ATC_ANGLE_MAX (30 deg)
        import math
        for _ in range(100):
            c.step(0.5, q=(math.cos(0.35), math.sin(0.35), 0.0, 0.0))  # 40 deg roll asked
        att = c.wait("ATTITUDE")
        assert 0.4 < att.roll < math.radians(31)
