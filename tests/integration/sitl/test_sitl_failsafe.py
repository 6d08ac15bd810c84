"""PX4 offboard-loss failsafe, measured in simulated time over MAVLink (lockstep SITL)."""

from __future__ import annotations

import pytest

from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


async def test_sitl_offboard_loss_holds_after_1s_then_lands(mav_client, px4_modes) -> None:
    # lockstep; once the client stops, the SITL free-runs at 4x after 0.5 s of wall time
    async with SitlProcess(lockstep=True, gcs=False, seed=5, speed=4.0) as sitl:
        c = mav_client(sitl.client_url)
        c.heartbeat()
        c.mav.param_set_send(1, 1, b"COM_FAIL_ACT_T", 1.5, 9)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_FAIL_ACT_T").param_value == 1.5
        assert c.command(511, 32, 4000).result == 0  # LOCAL_POSITION_NED at 250 Hz: 4 ms resolution
        assert c.command(400, 1).result == 0
        for _ in range(5):
            c.step(0.2)
        assert c.command(176, 1, 6, 0).result == 0
        z = 0.0
        for _ in range(300):
            z = c.step(0.55).z
            if z < -2.0:
                break
        assert z < -2.0
        for _ in range(20):
            last = c.step(0.37)
        # the setpoint of the last step was applied at the start of its 10 ms period
        last_sp_ms = last.time_boot_ms - 10
        # stop sending: wait for the heartbeat showing HOLD, then the first position after it
        hb = c.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == px4_modes["HOLD"],
                    timeout_s=10.0)
        assert hb is not None
        after = c.wait("LOCAL_POSITION_NED")
        fired_ms = after.time_boot_ms - 4  # the heartbeat went out in the tick before this sample
        assert 1000 < fired_ms - last_sp_ms <= 1008, f"failsafe after {fired_ms - last_sp_ms} ms"
        assert any("Offboard lost" in t for t in c.statustexts)
        # still flying, holding; then LAND after COM_FAIL_ACT_T
        assert after.z < -1.5
        c.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == px4_modes["LAND"],
               timeout_s=10.0)
        land_ms = c.wait("LOCAL_POSITION_NED").time_boot_ms - 4
        assert 1500 <= land_ms - fired_ms <= 1520
        assert any("landing" in t for t in c.statustexts)
        # lands and disarms by itself (COM_DISARM_LAND)
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 1, timeout_s=20.0)
        c.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and not m.base_mode & 128, timeout_s=10.0)
