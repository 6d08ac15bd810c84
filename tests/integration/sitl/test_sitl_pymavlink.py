"""pymavlink flies the SITL (subprocess, loopback UDP, lockstep): the PX4 face's contract."""

from __future__ import annotations

import math

import pytest

from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

NAN = math.nan
PREARM_CHECK, GEOFENCE = 0x10000000, 0x100000


async def test_pymavlink_px4_face_offboard_attitude_flight(mav_client, px4_modes) -> None:
    async with SitlProcess(lockstep=True, gcs=False, seed=3, speed=2.0) as sitl:
        c = mav_client(sitl.client_url)
        hb = c.heartbeat()
        assert (hb.type, hb.autopilot) == (13, 12)  # hexarotor, PX4
        assert hb.base_mode & 1 and not hb.base_mode & 128 and hb.system_status == 3
        assert hb.custom_mode == px4_modes["HOLD"]
        assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing
        # telemetry flows while nobody drives the lockstep clock
        imu = c.wait("HIGHRES_IMU")
        assert -10.3 < imu.zacc < -9.3 and imu.fields_updated & 0x3F == 0x3F
        q = c.wait("ATTITUDE_QUATERNION")
        assert abs(math.sqrt(q.q1**2 + q.q2**2 + q.q3**2 + q.q4**2) - 1) < 1e-4
        c.wait("ATTITUDE")
        c.wait("DEBUG_VECT", lambda m: m.name == "WIND_TRUE")
        st = c.wait("SYS_STATUS")
        for field in ("present", "enabled", "health"):
            bits = getattr(st, f"onboard_control_sensors_{field}")
            assert bits & PREARM_CHECK and bits & GEOFENCE
        assert c.wait("EXTENDED_SYS_STATE").landed_state == 1
        c.wait("HOME_POSITION", timeout_s=5.0)

        # OFFBOARD is refused before setpoints stream, with a reason
        ack = c.command(176, 1, 6, 0)
        assert ack.result == 2 and (ack.target_system, ack.target_component) == (255, 0)
        c.wait("STATUSTEXT", lambda m: "Offboard" in m.text)

        # arm with NaN in the unused params, as MAVSDK sends it; the heartbeat follows at once
        ack = c.command(400, 1, NAN, NAN, NAN, NAN, NAN, NAN)
        assert ack.result == 0
        assert c.heartbeat(timeout_s=0.5).base_mode & 128
        assert c.command(400, 1).result == 0  # idempotent (MAVSDK retries)

        # lockstep: each setpoint advances exactly one 10 ms period
        t0 = c.step(0.1).time_boot_ms
        assert c.step(0.1).time_boot_ms == t0 + 10
        assert c.step(0.1).time_boot_ms == t0 + 20
        ack = c.command(176, 1, 6, 0)
        assert ack.result == 0
        assert c.heartbeat(timeout_s=0.5).custom_mode == px4_modes["OFFBOARD"]
        assert c.command(176, 1, 6, 0).result == 0  # idempotent

        # climb with thrust, then descend
        z = 0.0
        for _ in range(400):
            z = c.step(0.6).z
            if z < -3.0:
                break
        assert z < -3.0, "did not climb 3 m with thrust 0.6"
        assert c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 2, timeout_s=2.0)
        vz = 0.0
        for _ in range(400):
            lp = c.step(0.15)
            vz = lp.vz
            if vz > 1.0:
                break
        assert vz > 1.0, "did not start descending with thrust 0.15"
        # a roll target tilts the vehicle the same way (FRD/NED convention check)
        for _ in range(60):
            c.step(0.4, q=(math.cos(0.1), math.sin(0.1), 0.0, 0.0))
        att = c.wait("ATTITUDE")
        assert 0.1 < att.roll < 0.3
        # stop offboard: HOLD, shown at once
        assert c.command(176, 1, 4, 3).result == 0
        assert c.heartbeat(timeout_s=0.5).custom_mode == px4_modes["HOLD"]


async def test_pymavlink_params_commands_and_bad_input(mav_client) -> None:
    async with SitlProcess(gcs=False, seed=1) as sitl:
        c = mav_client(sitl.client_url)
        c.heartbeat()
        # parameter list with real PX4 names and SIM_* names
        c.mav.param_request_list_send(1, 1)
        names: dict[str, float] = {}
        first = c.wait("PARAM_VALUE")
        names[first.param_id] = first.param_value
        while len(names) < first.param_count:
            m = c.wait("PARAM_VALUE")
            names[m.param_id] = m.param_value
        for want in ("COM_OF_LOSS_T", "MPC_THR_HOVER", "COM_OBL_RC_ACT", "SIM_ATT_DELAY", "SIM_WIND_ON"):
            assert want in names
        assert names["COM_OF_LOSS_T"] == pytest.approx(1.0)
        # settable at run time; NaN and out-of-range refused (the current value comes back)
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 2.5, 9)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T").param_value == 2.5
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", NAN, 9)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T").param_value == 2.5
        c.mav.param_set_send(1, 1, b"MPC_THR_HOVER", 7.0, 9)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "MPC_THR_HOVER").param_value < 1.0
        c.mav.param_request_read_send(1, 1, b"SIM_ATT_DELAY", -1)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "SIM_ATT_DELAY").param_value == pytest.approx(0.1)

        # unknown command -> UNSUPPORTED; NaN in a needed param -> DENIED; both to our ids
        ack = c.command(31999, 1, 2, 3)
        assert ack.result == 3 and ack.target_system == 255
        assert c.command(400, NAN).result == 2
        assert c.command(176, NAN, NAN).result == 2
        # SET_MESSAGE_INTERVAL and REQUEST_MESSAGE
        assert c.command(511, 105, 4000).result == 0  # HIGHRES_IMU at 250 Hz
        assert c.command(511, 12345, 1000).result == 3
        assert c.command(512, 148).result == 0
        ver = c.wait("AUTOPILOT_VERSION")
        assert ver.capabilities & 8192 and ver.capabilities & 128 and ver.capabilities & 256
        assert c.command(512, 242).result == 0
        c.wait("HOME_POSITION")

        # garbage, truncated frames and out-of-range setpoints never crash the plant
        sock = c.conn.port
        host, port = sitl.ready["api_local"].rsplit(":", 1)
        peer = (host, int(port))
        for junk in (b"\x00" * 40, b"\xfd\x09\x00\x00\x00\x01\x01", b"\xfe" * 300, bytes(range(256))):
            sock.sendto(junk, peer)
        c.attitude_sp(NAN)
        c.attitude_sp(0.5, q=(2.0, 0.0, 0.0, 0.0))
        c.attitude_sp(7.0)
        c.attitude_sp(0.5, q=(NAN, 0.0, 0.0, 0.0))
        # still alive and answering
        assert c.command(512, 242).result == 0
        hb = c.heartbeat()
        assert hb.autopilot == 12
    counts = sitl.exit_counts()
    assert sitl.returncode == 0
    assert counts["api_rx_bad"] >= 3 and counts["setpoints_rejected"] == 3
    assert counts["setpoints_clipped"] == 1 and counts["unknown_commands"] >= 1
    assert counts["param_sets_rejected"] == 2
