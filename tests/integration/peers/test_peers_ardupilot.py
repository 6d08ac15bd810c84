"""ArduPilot's real ArduCopter SITL through ``sitl.peers.ArduPilotSitl``.

Every wait is on a message with a deadline; times are ArduPilot's simulated time, so the
tests hold on a loaded machine (the simulation then just runs slower than asked).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from pathlib import Path

import pytest

from sitl.peers import ArduPilotSitl, PeerStartError, WindNotExpressible
from sitl.peers.common import InstanceLock, pid_alive
from sitl.peers.mavconn import MavConn
from sitl.peers.pytest_plugin import PeerGcs
from sitl.peers.windsched import ArduPilotWindSchedule

pytestmark = [pytest.mark.integration, pytest.mark.slow]

Factory = Callable[..., Awaitable[ArduPilotSitl]]
GUIDED, MAV_CMD_DO_SET_MODE, MAV_CMD_ARM, MAV_CMD_TAKEOFF = 4, 176, 400, 22
MSG_ATTITUDE, MSG_LOCAL_POSITION_NED = 30, 32


async def test_start_ready_handover_and_stop_leaves_nothing(ardupilot_factory: Factory) -> None:
    ap = await ardupilot_factory()
    pid, workdir, instance = ap.pid, ap.workdir, ap.instance
    assert pid is not None and ap.running and pid_alive(pid)
    assert instance is not None and instance >= 3
    assert ap.client_url == f"tcp:127.0.0.1:{5760 + 10 * instance}"
    assert ap.gcs_url == f"tcp:127.0.0.1:{5762 + 10 * instance}"
    # ready: the EKF flags, pre-arm, GPS, origin and home, reached in simulated time
    st = ap.ready_state()
    assert ap.is_ready() and st["prearm_ok"] and st["gps_fix_type"] >= 3 and st["origin"] and st["home"]
    assert "pos_horiz_abs" in st["ekf_flags"] and "const_pos_mode" not in st["ekf_flags"]
    assert ap.ready_sim_s is not None and 20.0 < ap.ready_sim_s < ap.ready_timeout_sim_s
    assert ap.home is not None and ap.home[2] == pytest.approx(584.0, abs=2.0)  # ArduPilot's default field
    # SERIAL0 was handed over: the app (here a bare client) connects and hears the vehicle
    app = await PeerGcs.connect(ap.client_url)
    try:
        hb = await app.heartbeat()
        assert hb.type == 13 and hb.autopilot == 3  # hexarotor, ArduPilot
    finally:
        app.close()
    # stdout/stderr went to the exposed log
    assert ap.log_path is not None and "SERIAL0 on TCP port" in ap.log_text()
    rc = await ap.stop()
    assert rc is not None and not ap.running
    assert not pid_alive(pid)
    assert workdir is not None and not workdir.exists()  # the run directory is removed
    lock = InstanceLock("ardupilot", instance)
    assert lock.acquire()  # the instance is free again
    lock.release()


async def test_two_launchers_at_once_pick_different_free_instances(ardupilot_factory: Factory) -> None:
    a, b = await asyncio.gather(ardupilot_factory(), ardupilot_factory())
    assert a.instance != b.instance and a.client_url != b.client_url and a.gcs_url != b.gcs_url
    assert a.is_ready() and b.is_ready()
    # each is its own vehicle: a parameter set on one does not reach the other
    await a.set_param("SIM_WIND_TURB", 0.5)
    assert await b.get_param("SIM_WIND_TURB") == 0.0
    # a fixed instance that is taken is refused with a clear message
    assert a.instance is not None
    with pytest.raises(PeerStartError, match=f"instance {a.instance} is busy"):
        await ArduPilotSitl(instance=a.instance, binary=a.binary).start()


async def test_parameters_at_boot_and_at_run_time_read_back_on_serial1(ardupilot_factory: Factory) -> None:
    ap = await ardupilot_factory(params={"GUID_OPTIONS": 8, "ATC_ANGLE_MAX": 25.0, "MOT_SPIN_ARM": 0.12})
    gcs = await PeerGcs.connect(ap.gcs_url)
    try:
        assert await gcs.get_param("GUID_OPTIONS") == 8.0
        assert await gcs.get_param("ATC_ANGLE_MAX") == pytest.approx(25.0)
        assert await gcs.get_param("MOT_SPIN_ARM") == pytest.approx(0.12)
        assert await gcs.get_param("SIM_WIND_T") == 1.0  # the launcher's own: uniform wind at any height
        assert await ap.set_param("MOT_THST_HOVER", 0.41) == pytest.approx(0.41)
        assert await gcs.get_param("MOT_THST_HOVER") == pytest.approx(0.41)
        with pytest.raises(KeyError, match="NO_SUCH_PARAM"):
            await ap.set_param("NO_SUCH_PARAM", 1.0, timeout_s=1.0, tries=1)
    finally:
        gcs.close()


async def test_unknown_boot_parameter_is_a_clear_start_error(ardupilot_factory: Factory) -> None:
    with pytest.raises(PeerStartError, match="NOT_A_PARAM: ArduPilot has no such parameter"):
        await ardupilot_factory(params={"NOT_A_PARAM": 1.0}, wait_ready=False)


async def test_ready_means_guided_takeoff_is_accepted_and_truth_follows(ardupilot_factory: Factory) -> None:
    ap = await ardupilot_factory()
    gcs = await PeerGcs.connect(ap.gcs_url)
    try:
        assert await gcs.request_interval(MSG_LOCAL_POSITION_NED, 20.0) == 0
        t0 = ap.truth_ned_m()
        assert t0 is not None and math.hypot(*t0.position_ned_m[:2]) < 0.5 and abs(t0.position_ned_m[2]) < 0.5
        # at the moment the launcher says ready, ArduPilot takes GUIDED, arms and takes off
        assert await gcs.command(MAV_CMD_DO_SET_MODE, 1, GUIDED) == 0
        assert await gcs.command(MAV_CMD_ARM, 1) == 0
        assert await gcs.command(MAV_CMD_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == 0
        with ap.record_truth() as rec:
            await gcs.conn.wait_type("LOCAL_POSITION_NED", 30.0, lambda m: m.z < -4.5)
        ekf = gcs.conn.latest["LOCAL_POSITION_NED"]
        truth = ap.truth_ned_m()
        assert truth is not None and truth.position_ned_m[2] < -4.0
        # simulator truth and the EKF agree on where the vehicle is (NED from the EKF origin)
        assert abs(truth.position_ned_m[2] - ekf.z) < 0.5
        assert math.hypot(truth.position_ned_m[0] - ekf.x, truth.position_ned_m[1] - ekf.y) < 0.5
        times = [s.time_boot_s for s in rec.samples]
        assert len(times) > 20 and all(b >= a for a, b in zip(times, times[1:], strict=False))
        assert rec.samples[-1].position_ned_m[2] < rec.samples[0].position_ned_m[2] - 3.0  # it climbed
    finally:
        gcs.close()


def _sine_file(tmp_path: Path) -> Path:
    f = tmp_path / "sine-5-3.toml"  # 5 + 3 sin(2πt/8) m/s from the north
    f.write_text('name = "sine-5-3"\ndescription = "5 + 3 sin(2 pi t / 8) m/s from the north"\n'
                 '[[component]]\ntype = "sines"\nquantity = "velocity"\noffset = [-5.0, 0.0, 0.0]\n'
                 'terms = [{ axis = "x", amplitude = -3.0, freq_hz = 0.125, phase_rad = 0.0 }]\n', encoding="utf-8")
    return f


async def _observe_wind(ap: ArduPilotSitl, duration_s: float) -> list[tuple[float, float]]:
    """SIM_WIND_SPD as seen on SERIAL1 (PARAM_REQUEST_READ every 0.25 s simulated, and echoes)."""
    gcs = await PeerGcs.connect(ap.gcs_url)
    try:
        assert await gcs.request_interval(MSG_ATTITUDE, 20.0) == 0
        await gcs.wait_time(ap.time_boot_s, 10.0)
        first = len(gcs.param_log)  # from here on every PARAM_VALUE carries this link's clock
        t_end = gcs.time_boot_s + duration_s
        while gcs.time_boot_s < t_end:
            await gcs.get_param("SIM_WIND_SPD")
            await gcs.wait_time(gcs.time_boot_s + 0.25, 10.0)
        return [(t, v) for t, n, v in gcs.param_log[first:] if n == "SIM_WIND_SPD"]
    finally:
        gcs.close()


def _held_candidates(ap: ArduPilotSitl, t_obs: float, lag_s: float = 2.0) -> list[tuple[float, float]]:
    """Commands (time, speed) ArduPilot may hold at ``t_obs``: the one in force ``lag_s`` before,
    and those sent since (up to one telemetry period after: the two links' clocks differ)."""
    cmds = [(c.time_boot_s, c.speed_m_s) for c in ap.wind_commands]
    before = [c for c in cmds if c[0] <= t_obs - lag_s]
    recent = [c for c in cmds if t_obs - lag_s < c[0] <= t_obs + 0.2]
    return before[-1:] + recent


def _check_against_commands(ap: ArduPilotSitl, seen: list[tuple[float, float]]) -> None:
    """Each value ArduPilot held was one the launcher sent at most 2 s (simulated) before."""
    for t_obs, v in seen:
        cands = _held_candidates(ap, t_obs)
        assert any(abs(s - v) < 1e-3 for _, s in cands), f"SIM_WIND_SPD {v} at {t_obs} s: not among {cands}"
    # and every command is the schedule at its own schedule time (plus the lead)
    for c in ap.wind_commands:
        assert c.speed_m_s == pytest.approx(ap.schedule.sim_wind(c.schedule_t_s).speed_m_s, abs=0.021)
        assert 0.0 < c.schedule_t_s - ap.schedule_time_s(c.time_boot_s) < 0.5


async def test_sine_wind_drives_sim_wind_spd_on_simulated_time(ardupilot_factory: Factory, tmp_path: Path) -> None:
    ap = await ardupilot_factory(wind=_sine_file(tmp_path))
    seen = await _observe_wind(ap, 16.0)  # two periods
    assert len(seen) > 50
    _check_against_commands(ap, seen)
    values = [v for _, v in seen]
    assert min(values) < 2.4 and max(values) > 7.6  # 5 ± 3 really swept
    # it follows the sine in simulated time: each reading is the schedule at its time, give or
    # take the sine's slope (≤ 2.4 m/s²) times how late that command reached ArduPilot
    for t_obs, v in seen:
        want = 5.0 + 3.0 * math.sin(2 * math.pi * ap.schedule_time_s(t_obs) / 8.0)
        t_cmd = max(t for t, s in _held_candidates(ap, t_obs) if abs(s - v) < 1e-3)
        late_s = abs(t_obs - t_cmd) + ap.wind_lead_s + ap.wind_step_s + 0.1
        assert abs(v - want) < 2.4 * late_s + 0.05, (t_obs, v, want)
    assert await ap.get_param("SIM_WIND_DIR") == pytest.approx(0.0)  # from the north throughout
    assert ap.air_velocity_ned_m_s(ap.wind_epoch_boot_s + 2.0) == pytest.approx((-8.0, 0.0, 0.0))  # type: ignore[operator]


async def test_gust_wind_rises_holds_and_falls_on_simulated_time(ardupilot_factory: Factory) -> None:
    ap = await ardupilot_factory(wind="gust-1cos")  # 3 m/s; +6 m/s from 10 s: 1 s up, 2 s at 9, 1 s down
    seen = await _observe_wind(ap, 16.0)
    _check_against_commands(ap, seen)
    by_phase: dict[str, list[float]] = {"before": [], "peak": [], "after": []}
    for t_obs, v in seen:
        ts = ap.schedule_time_s(t_obs)
        if ts < 9.5:
            by_phase["before"].append(v)
        elif 11.3 <= ts <= 12.7:
            by_phase["peak"].append(v)
        elif ts > 14.6:
            by_phase["after"].append(v)
    for phase, want in (("before", 3.0), ("peak", 9.0), ("after", 3.0)):
        vs = by_phase[phase]
        assert len(vs) >= 3, (phase, seen)
        assert all(abs(v - want) < 0.05 for v in vs), (phase, vs)
    assert max(speed for _, speed, _, _ in ap.wind_log) == pytest.approx(9.0, abs=0.05)


async def test_turbulence_direction_and_runtime_wind_change(ardupilot_factory: Factory) -> None:
    ap = await ardupilot_factory(wind="dryden-light")
    gcs = await PeerGcs.connect(ap.gcs_url)
    try:
        assert await gcs.get_param("SIM_WIND_SPD") == pytest.approx(5.0)
        assert await gcs.get_param("SIM_WIND_DIR") == pytest.approx(0.0)
        assert await gcs.get_param("SIM_WIND_TURB") == pytest.approx(1.456 * math.sqrt(2.0), abs=1e-3)
        ap.set_wind("fig8-wind")  # 8.5 + 2.4 sin t from the west, no turbulence
        assert await gcs.request_interval(MSG_ATTITUDE, 20.0) == 0
        await gcs.wait_time(ap.time_boot_s + 1.0, 10.0)
        assert await gcs.get_param("SIM_WIND_DIR") % 360.0 == pytest.approx(270.0)
        assert await gcs.get_param("SIM_WIND_TURB") == pytest.approx(0.0)
        assert 6.0 < await gcs.get_param("SIM_WIND_SPD") < 11.0
    finally:
        gcs.close()


def test_equivalent_acceleration_wind_is_refused_before_anything_starts() -> None:
    with pytest.raises(WindNotExpressible) as e:
        ArduPilotSitl(wind="thesis-sines")
    text = str(e.value)
    assert 'thesis-sines[0] (sines, quantity = "accel")' in text and "equivalent acceleration" in text
    assert "steady-5" in text  # what can be used instead
    with pytest.raises(WindNotExpressible, match="tether"):
        ArduPilotSitl(wind="tether-pull")
    ArduPilotWindSchedule.load("gust-1cos")  # and an expressible one is fine


async def test_gcs_failsafe_still_fires_while_the_launcher_link_lives(ardupilot_factory: Factory) -> None:
    # the launcher speaks as system 246, not 255 (MAV_GCS_SYSID), and sends no heartbeat:
    # when the GCS goes silent, ArduPilot's own GCS failsafe must act as it would alone
    ap = await ardupilot_factory(params={"FS_GCS_ENABLE": 1})
    assert ap.conn is not None and ap.conn.mav.srcSystem != 255
    gcs = await PeerGcs.connect(ap.gcs_url)
    beat = True

    def heartbeat(m: object) -> None:  # a GCS heartbeat on every vehicle ATTITUDE while ``beat``
        if beat and getattr(m, "get_type", lambda: "")() == "ATTITUDE":
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID

    gcs.conn.add_listener(heartbeat)
    try:
        assert await gcs.request_interval(MSG_LOCAL_POSITION_NED, 20.0) == 0
        assert await gcs.request_interval(MSG_ATTITUDE, 10.0) == 0
        assert await gcs.command(MAV_CMD_DO_SET_MODE, 1, GUIDED) == 0
        assert await gcs.command(MAV_CMD_ARM, 1) == 0
        assert await gcs.command(MAV_CMD_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == 0
        await gcs.conn.wait_type("LOCAL_POSITION_NED", 30.0, lambda m: m.z < -4.5)
        beat = False  # the GCS falls silent; the launcher's link keeps streaming
        t_silent = gcs.time_boot_s
        hb = await gcs.conn.wait_type("HEARTBEAT", 30.0, lambda m: m.get_srcSystem() == 1
                                      and m.custom_mode in (6, 9))  # RTL or LAND
        assert hb.custom_mode in (6, 9)
        assert gcs.time_boot_s - t_silent > 3.0  # after FS_GCS_TIMEOUT, not at once
        assert any("failsafe" in t.lower() for t in gcs.statustexts), gcs.statustexts
    finally:
        gcs.close()


async def test_mavconn_urls_are_checked() -> None:
    with pytest.raises(ValueError, match="bad MAVLink URL"):
        await MavConn.open_url("serial:/dev/null", src_system=255, src_component=190)


async def test_not_ready_in_time_is_a_clear_error_bounded_in_simulated_time(ardupilot_factory: Factory) -> None:
    with pytest.raises(PeerStartError) as e:
        await ardupilot_factory(ready_timeout_sim_s=15.0)  # the EKF needs ~40 s of simulated time
    text = str(e.value)
    assert "not ready to fly in GUIDED after 15 s of simulated time" in text
    assert "ekf_flags" in text and "prearm_ok" in text and "arducopter.log" in text
