"""The bench's flight plan and its wrapper, without a SITL: the plan the in-process engine
flies is the one the flight procedures fly (the climb of ``api.climb_reference`` from the
engage point, the hold at its top, the path about the top from record time 0); scenarios
the procedures cannot fly are refused; the shadow observer follows the controller's
period and model switches."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from hexdob_gcs.api import climb_reference
from hexdob_gcs.bench.runs import (
    CLIMB_M_S,
    BenchPlan,
    RunSpec,
    check_plan,
    climb_duration_s,
    make_bench_controller,
    takeoff_settle_s,
)
from hexdob_gcs.bench.scenarios import load_scenario
from hexdob_gcs.schema import ConfigError
from hexdob_gcs.types import Setpoint, VehicleState

GROUND = VehicleState(t_s=12.34, position_ned_m=(0.003, -0.002, 0.001), velocity_ned_m_s=(0.0, 0.0, 0.0),
                      q_wxyz=(math.cos(0.005), 0.0, 0.0, math.sin(0.005)), rates_frd_rad_s=(0.0, 0.0, 0.0),
                      accel_ned_m_s2=(0.0, 0.0, 0.0))


def test_the_plan_is_the_procedures_climb_then_the_hold_at_its_top() -> None:
    scn = load_scenario("steady-5")
    plan = BenchPlan(scn, GROUND)
    climb = climb_reference(GROUND.position_ned_m, 10.0, CLIMB_M_S, 0.01)
    assert plan.climb == climb
    d = climb.duration_s
    assert d == pytest.approx(climb_duration_s(scn)) and 8.0 < d < 10.0
    for tau in (0.0, 0.5, 3.0, d - 0.1):
        assert plan.setpoint(tau) == climb.setpoint(tau)
    top = plan.top_ned_m
    assert top == pytest.approx((0.003, -0.002, 0.001 - 10.0), abs=1e-12)
    for tau in (d + 0.01, scn.takeoff_s, scn.takeoff_s + 30.0):
        sp = plan.setpoint(tau)
        assert sp.position_ned_m == top and sp.velocity_ned_m_s == pytest.approx((0.0, 0.0, 0.0))
        assert sp.yaw_rad == pytest.approx(0.01)
    assert takeoff_settle_s(scn) == pytest.approx(scn.takeoff_s - d)


def test_the_figure8_starts_at_record_time_zero_about_the_top() -> None:
    scn = load_scenario("fig8-wind")
    plan = BenchPlan(scn, GROUND)
    top = plan.top_ned_m
    assert plan.setpoint(scn.takeoff_s - 0.01).position_ned_m == top
    assert plan.setpoint(scn.takeoff_s).position_ned_m == top  # sin(0) = 0, at rest
    t = 1.3
    sp = plan.setpoint(scn.takeoff_s + t)
    want = scn.path_setpoint(t, top, plan.climb.yaw_rad)
    assert sp.position_ned_m == pytest.approx(want.position_ned_m, abs=1e-12)
    assert sp.velocity_ned_m_s == pytest.approx(want.velocity_ned_m_s, abs=1e-12)
    assert sp.position_ned_m[0] == pytest.approx(top[0] + 1.25 * math.sin(t))
    assert sp.position_ned_m[2] == pytest.approx(top[2] + 0.75 * math.sin(2 * t))
    # the take-off step ends FIGURE8_LEAD_S before record time 0, after the climb
    assert takeoff_settle_s(scn) == pytest.approx(scn.takeoff_s - 1.0 - plan.climb.duration_s)


def test_scenarios_the_procedures_cannot_fly_are_refused(tmp_path: Path) -> None:
    short8 = dataclasses.replace(load_scenario("fig8-wind"), takeoff_s=8.0)
    with pytest.raises(ConfigError, match="takeoff_s"):
        check_plan(short8)
    check_plan(dataclasses.replace(load_scenario("steady-5"), takeoff_s=3.0))  # a hover may record mid-climb
    bad = tmp_path / "off.toml"
    bad.write_text('name = "off"\nwind = "calm"\n[hover]\nposition_ned_m = [2.0, 0.0, -10.0]\n')
    with pytest.raises(ConfigError, match="north = east = 0"):
        load_scenario(str(bad))
    yaw = tmp_path / "yaw.toml"
    yaw.write_text('name = "yaw"\nwind = "calm"\n[hover]\nposition_ned_m = [0.0, 0.0, -10.0]\nyaw_rad = 1.0\n')
    with pytest.raises(ConfigError, match="yaw_rad"):
        load_scenario(str(yaw))


def test_the_shadow_observer_follows_period_and_model_switches() -> None:
    scn = load_scenario("steady-5")
    ctl = make_bench_controller("dob", RunSpec(scn, "dob", 0), lambda: None, dt_s=0.01)
    ctl.set_period(0.02)  # before record time 0: a fresh shadow at the new period
    assert ctl.inner.dt_s == pytest.approx(0.02) and ctl._shadow.dt_s == pytest.approx(0.02)
    # fly into the record so the shadow runs, then switch: its estimate carries on
    st = dataclasses.replace(GROUND, accel_ned_m_s2=(0.7, -0.3, 0.0))
    t = 0.0
    for _ in range(int((scn.takeoff_s + 2.0) / 0.02)):
        t += 0.02
        # the wrapper flies its own plan: the loop's setpoint argument is not used
        ctl.update(0.02, dataclasses.replace(st, t_s=t), Setpoint((0.0, 0.0, 0.0)))
    d_before = ctl._shadow.d_hat.copy()
    assert np.all(np.abs(d_before) > 0.05)
    ctl.set_period(0.01)
    assert ctl._shadow.dt_s == pytest.approx(0.01) and ctl.inner.dt_s == pytest.approx(0.01)
    assert np.allclose(ctl._shadow.d_hat, d_before)
    ctl.set_q_tau(0.2)
    assert ctl._shadow.tau_s == pytest.approx(0.2)
    assert np.allclose(ctl._shadow.d_hat, d_before)
