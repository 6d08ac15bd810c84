"""Controller.set_excitation: the offset reaches the target exactly, within the limits, and
the DOB is told the command sent (it neither sees the excitation as wind nor runs away)."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from hexdob_gcs.config import load_controller_config, load_vehicle_config
from hexdob_gcs.control.axis_sim import THESIS_HOVER_THRUST_NORM, simulate_axis, thesis_controller
from hexdob_gcs.control.controller import Controller, ControlLimits, DobSpec
from hexdob_gcs.control.nominal import pid_attitude_loop
from hexdob_gcs.control.position import CascadeGains
from hexdob_gcs.control.qfilter import QFilterSpec
from hexdob_gcs.flight.excite import Schedule
from hexdob_gcs.flight.mission import ExciteSpec
from hexdob_gcs.frames import euler_from_quat, tilt_rad
from hexdob_gcs.named_controllers import make_controller
from hexdob_gcs.types import Setpoint, VehicleState


def _ctrl(attitude_map: str = "exact", tilt_max_deg: float = 35.0):
    cfg = dataclasses.replace(load_controller_config(None), attitude_map=attitude_map, tilt_max_deg=tilt_max_deg)
    return make_controller("dob", load_vehicle_config(None), cfg, 0.01)


def _state(yaw: float = 0.0, pos=(0.3, -0.2, -2.0), vel=(0.1, 0.0, 0.0)) -> VehicleState:
    return VehicleState(0.0, pos, vel, (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))


@pytest.mark.parametrize("attitude_map", ["exact", "small-angle"])
@pytest.mark.parametrize("yaw", [0.0, 0.6, -2.5])
def test_app_excite_offset_is_added_exactly_to_roll_and_pitch(attitude_map: str, yaw: float) -> None:
    c = _ctrl(attitude_map)
    sp = Setpoint((0.0, 0.0, -2.0), yaw_rad=yaw)
    base, d0 = copy.deepcopy(c).update(0.01, _state(yaw), sp)
    c.set_excitation(math.radians(4.0), math.radians(-2.5))
    assert c.excitation_rad == pytest.approx((math.radians(4.0), math.radians(-2.5)))
    t, d1 = c.update(0.01, _state(yaw), sp)
    r0, p0, y0 = euler_from_quat(base.q_wxyz)
    r1, p1, y1 = euler_from_quat(t.q_wxyz)
    assert math.degrees(r1 - r0) == pytest.approx(4.0, abs=1e-9)
    assert math.degrees(p1 - p0) == pytest.approx(-2.5, abs=1e-9)
    assert y1 == pytest.approx(y0, abs=1e-12)
    assert (t.roll_rad, t.pitch_rad) == pytest.approx((r1, p1), abs=1e-12)
    # the command the DOB and the log get is the one of the offset attitude; the position
    # loop's own command (u_r) is untouched
    assert d1.u_r_m_s2 == pytest.approx(d0.u_r_m_s2)
    assert np.hypot(*np.subtract(d1.u_m_s2, d0.u_m_s2)) > 0.5
    # vertical specific force kept: the thrust grows with the tilt
    assert t.thrust_norm * math.cos(tilt_rad(t.q_wxyz)) == pytest.approx(
        base.thrust_norm * math.cos(tilt_rad(base.q_wxyz)), rel=1e-6)


def test_app_excite_stays_within_the_tilt_limit() -> None:
    c = _ctrl(tilt_max_deg=20.0)
    # far off the setpoint: the position loop alone asks for the full 20 deg
    far = _state(pos=(-30.0, 0.0, -2.0), vel=(0.0, 0.0, 0.0))
    sp = Setpoint((0.0, 0.0, -2.0))
    base, _ = copy.deepcopy(c).update(0.01, far, sp)
    assert math.degrees(tilt_rad(base.q_wxyz)) == pytest.approx(20.0, abs=1e-6)
    c.set_excitation(0.0, math.radians(-8.0))  # same direction as the loop's pitch: would be 28 deg
    t, d = c.update(0.01, far, sp)
    assert math.degrees(tilt_rad(t.q_wxyz)) <= 20.0 + 1e-6
    assert d.tilt_saturated
    # and an excitation that reaches the limit by itself is refused, nothing changed
    with pytest.raises(ValueError, match="tilt limit"):
        c.set_excitation(math.radians(20.0), 0.0)
    with pytest.raises(ValueError, match="finite"):
        c.set_excitation(math.nan, 0.0)
    assert c.excitation_rad == pytest.approx((0.0, math.radians(-8.0)))
    c.reset()
    assert c.excitation_rad == (0.0, 0.0)
    c.set_excitation(0.01, 0.0)
    c.set_excitation(0.0, 0.0)
    assert c.excitation_rad == (0.0, 0.0)


def _doublets_on_pitch(amp_deg: float = 4.0):
    sch = Schedule.of(ExciteSpec(amplitude_deg=amp_deg, axes="pitch", repetitions=5, settle_s=2.0))
    t_start = 5.0

    def on_step(t: float, ctrl) -> None:
        roll, pitch = sch.at(t - t_start) if t >= t_start else (0.0, 0.0)
        ctrl.set_excitation(roll, pitch)

    return sch, t_start, on_step


def test_app_excite_dob_told_the_command_sent_sees_no_wind_in_the_excitation() -> None:
    # the plant is the DOB's own model (Λn and the one period of delay it models), calm
    # air: whatever d̂ shows during the doublets is excitation it mistook for a
    # disturbance. Told only the position loop's command it would show all of it (0.69
    # m/s² through Q); told the command sent, only the discretisation's few percent.
    nominal = pid_attitude_loop(0.0282, 8.46, 28.2, 0.846)
    ctrl = Controller("dob", CascadeGains(), DobSpec(nominal, QFilterSpec(0.096), model_delay_s=0.01),
                      ControlLimits(THESIS_HOVER_THRUST_NORM), 0.01, has_dob=True)
    sch, t0, on_step = _doublets_on_pitch()
    res = simulate_axis(ctrl, lambda t: 0.0, duration_s=t0 + sch.duration_s, delay_s=0.01, on_step=on_step,
                        skip_s=0.0)
    during = (res.t_s >= t0) & (res.t_s < t0 + sch.duration_s)
    exc_accel = 9.80665 * math.tan(math.radians(4.0))  # 0.69 m/s² of commanded excitation
    assert np.max(np.abs(res.u_sent_m_s2[during] - res.u_r_m_s2[during])) > 0.9 * exc_accel
    assert np.max(np.abs(res.d_hat_m_s2[during])) < 0.06 * exc_accel
    assert np.max(np.abs(res.x_m[during])) < 0.3  # the position loop keeps it near the point


def test_app_excite_dob_stays_bounded_with_a_delay_it_does_not_model() -> None:
    # the thesis setting: 0.1 s of delay the DOB does not model; d̂ shows the model error
    # the excitation reveals, bounded, and settles when the excitation stops
    ctrl = thesis_controller("dob", 0.096, delay_s=0.1)
    sch, t0, on_step = _doublets_on_pitch()
    t_end = t0 + sch.duration_s
    res = simulate_axis(ctrl, lambda t: -1.0, duration_s=t_end + 5.0, delay_s=0.1, on_step=on_step, skip_s=0.0)
    before = (res.t_s > t0 - 2.0) & (res.t_s < t0)
    during = (res.t_s >= t0) & (res.t_s < t_end)
    after = res.t_s > t_end + 3.0
    dh = res.d_hat_m_s2
    assert np.all(np.isfinite(dh))
    assert np.max(np.abs(dh[during] - (-1.0))) < 1.0  # bounded by the excitation's 0.69 m/s² order
    assert np.abs(np.mean(dh[before]) - (-1.0)) < 0.05
    assert np.max(np.abs(dh[after] - (-1.0))) < 0.05  # and back on the wind once it stops
    assert np.max(np.abs(res.x_m[during])) < 0.5
