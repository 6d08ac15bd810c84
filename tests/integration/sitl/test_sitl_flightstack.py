"""The SITL's flight logic (sitl.autopilot.FlightStack) in isolation: pure, in simulated time."""

from __future__ import annotations

import math

import pytest

from sitl.autopilot import (
    ACCEPTED,
    DENIED,
    Estimate,
    FlightStack,
    Mode,
    accel_to_attitude,
    limit_tilt,
)
from sitl.param_table import ParamTable, decode_int_bytewise, encode_int_bytewise

AIR = Estimate(0.0, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), on_ground=False)
GROUND = Estimate(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), on_ground=True)
LEVEL = (1.0, 0.0, 0.0, 0.0)


def at(est: Estimate, t_s: float) -> Estimate:
    return Estimate(t_s, est.position_ned_m, est.velocity_ned_m_s, est.q_wxyz, est.on_ground)


def flying_px4(**params: float) -> FlightStack:
    st = FlightStack(ParamTable("px4", params), "px4", 0.37)
    st.update(0.0, GROUND)
    assert st.arm(0.0, True, False, True) == (ACCEPTED, "")
    st.on_attitude_target(0.0, LEVEL, 0.5, 7)
    assert st.set_mode_px4(0.0, 6, 0)[0] == ACCEPTED
    st.update(0.004, at(AIR, 0.004))
    return st


def test_offboard_refused_until_setpoints_stream() -> None:
    st = FlightStack(ParamTable("px4"), "px4", 0.37)
    st.update(0.0, GROUND)
    assert st.set_mode_px4(1.0, 6, 0)[0] == DENIED
    assert any("Offboard" in e.text for e in st.pop_events())
    st.on_attitude_target(1.0, LEVEL, 0.2, 7)
    assert st.set_mode_px4(1.6, 6, 0)[0] == DENIED  # the newest is 0.6 s old: < 2 Hz
    st.on_attitude_target(1.7, LEVEL, 0.2, 7)
    assert st.set_mode_px4(1.8, 6, 0)[0] == ACCEPTED
    assert st.set_mode_px4(1.81, 6, 0)[0] == ACCEPTED  # idempotent
    assert st.custom_mode == 6 << 16 and st.heartbeat_now


@pytest.mark.parametrize(("action", "final"), [(4, Mode.LAND), (5, Mode.HOLD), (7, None)])
def test_offboard_loss_hold_then_action(action: int, final: Mode | None) -> None:
    st = flying_px4(COM_OBL_RC_ACT=action, COM_FAIL_ACT_T=2.0)
    st.on_attitude_target(1.0, LEVEL, 0.4, 7)
    t = 1.0
    while st.mode is Mode.OFFBOARD:
        t = round(t + 0.004, 3)
        st.update(t, at(AIR, t))
    assert 1.0 < t - 1.0 <= 1.004 and st.mode is Mode.HOLD and st.failsafe_active
    t_fs = t
    while t < t_fs + 3.0:
        t = round(t + 0.004, 3)
        st.update(t, at(AIR, t))
        if st.mode is not Mode.HOLD or not st.armed:
            break
    texts = [e.text for e in st.pop_events()]
    assert any("Offboard lost" in x for x in texts)
    if final is None:
        assert not st.armed and 2.0 <= t - t_fs <= 2.004
    elif final is Mode.LAND:
        assert st.mode is Mode.LAND and 2.0 <= t - t_fs <= 2.004
    else:
        assert st.mode is Mode.HOLD and st.armed


def test_disarm_in_air_needs_force_and_arm_is_idempotent() -> None:
    st = flying_px4()
    assert st.arm(0.1, True, False, False)[0] == ACCEPTED
    assert st.arm(0.1, False, False, False)[0] == DENIED and st.armed
    assert st.arm(0.1, False, True, False)[0] == ACCEPTED and not st.armed


def test_bad_setpoints_are_counted_never_raised() -> None:
    st = flying_px4()
    assert not st.on_attitude_target(0.1, (math.nan, 0, 0, 0), 0.5, 7)
    assert not st.on_attitude_target(0.1, (2.0, 0, 0, 0), 0.5, 7)
    assert not st.on_attitude_target(0.1, LEVEL, math.inf, 7)
    assert st.on_attitude_target(0.1, LEVEL, 3.0, 7)
    assert st.counters.setpoints_rejected == 3 and st.counters.setpoints_clipped == 1
    cmd = st.update(0.104, at(AIR, 0.104))
    assert cmd.thrust_norm == 1.0
    assert not st.on_local_target(0.2, 0x0C3F, (0, 0, 0), (0, 0, 0), (math.nan, 0, 0), 0.0)


def test_ardupilot_climb_rate_and_normalized_thrust() -> None:
    params = ParamTable("ardupilot")
    st = FlightStack(params, "ardupilot", 0.37)
    st.update(0.0, GROUND)
    assert st.custom_mode == 0  # STABILIZE at boot
    assert st.set_mode_ardupilot(0.0, 20)[0] == ACCEPTED and st.custom_mode == 20
    assert st.set_mode_ardupilot(0.0, 99)[0] == 3
    st.arm(0.0, True, False, True)
    st._airborne_since_arm = True
    # climb-rate demand: 0.5 at rest gives hover thrust for a level vehicle
    st.on_attitude_target(0.0, LEVEL, 0.5, 7)
    cmd = st.update(0.01, at(AIR, 0.01))
    assert cmd.thrust_norm == pytest.approx(0.37, abs=0.02)
    st.on_attitude_target(0.02, LEVEL, 1.0, 7)  # climb at 2.5 m/s: more thrust
    assert st.update(0.03, at(AIR, 0.03)).thrust_norm > 0.45
    # normalized thrust with angle boost; tilt limited to ATC_ANGLE_MAX
    params.set("GUID_OPTIONS", 8)
    roll = math.radians(50)
    st.on_attitude_target(0.04, (math.cos(roll / 2), math.sin(roll / 2), 0, 0), 0.4, 7)
    cmd = st.update(0.05, at(AIR, 0.05))
    assert math.degrees(2 * math.acos(cmd.q_wxyz[0])) == pytest.approx(30.0, abs=0.01)
    assert cmd.thrust_norm == pytest.approx(0.4 / math.cos(math.radians(30)), rel=1e-6)
    # GUID_TIMEOUT: after 3 s without a target, level
    cmd = st.update(3.1, at(AIR, 3.1))
    assert cmd.q_wxyz[0] == pytest.approx(1.0, abs=1e-3)
    # thrust-ignore bit makes ArduPilot hold instead of following
    assert not st.on_attitude_target(3.2, LEVEL, 0.9, 7 | 64)


def test_accel_to_attitude_and_tilt_limit() -> None:
    cmd = accel_to_attitude((0.0, 0.0, 0.0), 0.0, 0.37, math.radians(45))
    assert cmd.q_wxyz == pytest.approx(LEVEL) and cmd.thrust_norm == pytest.approx(0.37)
    # +x (north) acceleration needs nose down: negative pitch in FRD/NED
    q = accel_to_attitude((2.0, 0.0, 0.0), 0.0, 0.37, math.radians(45)).q_wxyz
    pitch = math.asin(2 * (q[0] * q[2] - q[3] * q[1]))
    assert pitch == pytest.approx(-math.atan2(2.0, 9.80665), abs=1e-6)
    q40 = (math.cos(math.radians(20)), math.sin(math.radians(20)), 0.0, 0.0)
    ql, clipped = limit_tilt(q40, math.radians(25))
    assert clipped and math.degrees(2 * math.acos(ql[0])) == pytest.approx(25.0, abs=1e-6)


def test_param_table_ranges_and_bytewise_ints() -> None:
    t = ParamTable("px4")
    assert t.set("COM_OF_LOSS_T", 2.0) == (True, "")
    ok, why = t.set("COM_OF_LOSS_T", math.nan)
    assert not ok and "finite" in why
    ok, why = t.set("COM_OF_LOSS_T", 1000.0)
    assert not ok and "out of range" in why
    assert not t.set("NO_SUCH_PARAM", 1.0)[0] and t.rejected_sets == 3
    assert t.wire_type("COM_OBL_RC_ACT") == 6
    assert decode_int_bytewise(t.wire_value("COM_OBL_RC_ACT")) == 4
    assert t.from_wire("COM_OBL_RC_ACT", encode_int_bytewise(5), 6) == 5.0
    assert "GUID_OPTIONS" not in t and "GUID_OPTIONS" in ParamTable("ardupilot")
    assert ParamTable("ardupilot").wire_value("GUID_OPTIONS") == 0.0  # C-cast encoding
