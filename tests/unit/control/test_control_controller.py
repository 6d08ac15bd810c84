"""Controller contract: names, limits, bad input, bumpless DOB switching, hold, τ."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hexdob_gcs.config import ControllerConfig, VehicleConfig
from hexdob_gcs.control.controller import Controller
from hexdob_gcs.control.stability import TauBelowBound
from hexdob_gcs.frames import quat_from_euler, tilt_rad
from hexdob_gcs.named_controllers import CONTROLLER_NAMES, make_controller
from hexdob_gcs.types import Setpoint, VehicleState

DT = 0.01
HOVER = 3.99 * 9.80665 / (6 * 1.8 * 9.80665)


def _state(x: float = 0.0, vx: float = 0.0, ax: float = 0.0, yaw: float = 0.0) -> VehicleState:
    q = quat_from_euler(0.0, 0.0, yaw)
    return VehicleState(0.0, (x, 0.0, -10.0), (vx, 0.0, 0.0), tuple(q.tolist()),  # type: ignore[arg-type]
                        (0.0, 0.0, 0.0), (ax, 0.0, 0.0))


def _ctl(name: str = "dob", **ctrl_kw: object) -> Controller:
    return make_controller(name, VehicleConfig(), dataclasses.replace(ControllerConfig(), **ctrl_kw), DT)


def test_all_names_build_and_hover_at_setpoint() -> None:
    for name in CONTROLLER_NAMES:
        c = _ctl(name)
        assert c.name == name
        assert c.has_dob == name.startswith("dob")
        assert c.dob_enabled == c.has_dob
        target, diag = c.update(DT, _state(), Setpoint((0.0, 0.0, -10.0)))
        assert target.thrust_norm == pytest.approx(HOVER)
        assert tilt_rad(target.q_wxyz) == pytest.approx(0.0, abs=1e-9)
        assert diag.u_m_s2 == (0.0, 0.0)
    assert _ctl("dob").q_tau_s == pytest.approx(ControllerConfig().tau_recommended_s())
    assert _ctl("dob-thesis").q_tau_s == 0.25
    with pytest.raises(ValueError, match="unknown controller"):
        _ctl("lqr")


finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pos=vec3, vel=vec3, acc=vec3, sp=vec3, vff=vec3, aff=vec3,
       quat=st.tuples(finite, finite, finite, finite).filter(lambda q: sum(v * v for v in q) > 1e-6),
       yaw=finite, name=st.sampled_from(CONTROLLER_NAMES), steps=st.integers(1, 4))
def test_any_finite_input_gives_a_finite_target_within_limits(pos, vel, acc, sp, vff, aff, quat, yaw,
                                                              name, steps) -> None:
    c = _ctl(name)
    ctrl = ControllerConfig()
    state = VehicleState(0.0, pos, vel, quat, (0.0, 0.0, 0.0), acc)
    for _ in range(steps):
        target, diag = c.update(DT, state, Setpoint(sp, vff, aff, yaw))
        vals = [*target.q_wxyz, target.thrust_norm, target.roll_rad, target.pitch_rad, target.yaw_rad,
                *diag.u_m_s2, *diag.u_r_m_s2, *diag.d_hat_m_s2, diag.tilt_deg]
        assert all(math.isfinite(v) for v in vals)
        assert ctrl.thrust_min_norm - 1e-9 <= target.thrust_norm <= ctrl.thrust_max_norm + 1e-9
        assert math.degrees(tilt_rad(target.q_wxyz)) <= ctrl.tilt_max_deg + 1e-6
        assert abs(float(np.linalg.norm(target.q_wxyz)) - 1.0) < 1e-9


bad = st.sampled_from([float("nan"), float("inf"), -float("inf")])


@settings(max_examples=60, deadline=None)
@given(field=st.sampled_from(["position", "velocity", "accel", "q", "sp", "vff", "aff", "yaw", "dt"]),
       idx=st.integers(0, 2), value=bad)
def test_nan_or_inf_input_is_refused_with_a_clear_error(field: str, idx: int, value: float) -> None:
    c = _ctl("dob")
    c.update(DT, _state(), Setpoint((0.0, 0.0, -10.0)))
    vecs = {"position": [0.0, 0.0, -10.0], "velocity": [0.0] * 3, "accel": [0.0] * 3,
            "q": [1.0, 0.0, 0.0, 0.0], "sp": [0.0, 0.0, -10.0], "vff": [0.0] * 3, "aff": [0.0] * 3}
    yaw, dt = 0.0, DT
    if field == "yaw":
        yaw = value
    elif field == "dt":
        dt = value
    else:
        vecs[field][idx] = value
    state = VehicleState(0.0, tuple(vecs["position"]), tuple(vecs["velocity"]), tuple(vecs["q"]),  # type: ignore[arg-type]
                         (0.0, 0.0, 0.0), tuple(vecs["accel"]))  # type: ignore[arg-type]
    names = {"position": "position_ned_m", "velocity": "velocity_ned_m_s", "accel": "accel_ned_m_s2",
             "q": "q_wxyz", "sp": "setpoint.position_ned_m", "vff": "setpoint.velocity_ned_m_s",
             "aff": "setpoint.accel_ned_m_s2", "yaw": "yaw_rad", "dt": "dt_s"}
    before = c.d_hat_m_s2
    with pytest.raises(ValueError, match=names[field].replace(".", r"\.")):
        c.update(dt, state, Setpoint(tuple(vecs["sp"]), tuple(vecs["vff"]), tuple(vecs["aff"]), yaw))  # type: ignore[arg-type]
    assert c.d_hat_m_s2 == before  # refused before any state changed


def _steady_dob(c: Controller, d: float, seconds: float = 4.0) -> list[float]:
    """Fake plant where the achieved accel is the sent command plus d (perfect inner loop)."""
    us = []
    u_prev = 0.0
    for _ in range(int(seconds / DT)):
        _, diag = c.update(DT, _state(ax=u_prev + d), Setpoint((0.0, 0.0, -10.0)))
        u_prev = diag.u_m_s2[0]
        us.append(u_prev)
    return us


def test_dob_enable_and_disable_are_bumpless() -> None:
    c = _ctl("dob")
    us = _steady_dob(c, 2.0)
    assert c.d_hat_m_s2[0] == pytest.approx(2.0, rel=0.05)
    assert us[-1] == pytest.approx(-2.0, rel=0.05)
    c.set_dob_enabled(False)
    assert not c.dob_enabled
    us_off = _steady_dob(c, 2.0, 1.0)
    steps = np.abs(np.diff([us[-1], *us_off]))
    assert steps.max() < 0.1  # a 2 m/s² correction removed over 0.5 s, no jump
    assert us_off[-1] == pytest.approx(0.0, abs=1e-9)
    c.set_dob_enabled(True)
    us_on = _steady_dob(c, 2.0, 1.0)
    assert np.abs(np.diff([us_off[-1], *us_on])).max() < 0.1
    assert us_on[-1] == pytest.approx(-2.0, rel=0.05)
    with pytest.raises(ValueError, match="no DOB"):
        _ctl("pid").set_dob_enabled(True)


def test_freeze_holds_d_hat_and_reset_clears_it() -> None:
    c = _ctl("dob")
    _steady_dob(c, 1.5)
    held = c.d_hat_m_s2
    c.set_dob_frozen(True)
    _steady_dob(c, -3.0, 0.5)
    assert c.d_hat_m_s2 == held
    c.set_dob_frozen(False)
    _steady_dob(c, -3.0, 3.0)
    assert c.d_hat_m_s2[0] == pytest.approx(-3.0, rel=0.05)
    c.reset()
    assert c.d_hat_m_s2 == (0.0, 0.0)


def test_hold_level_is_level_at_current_heading_and_freezes_the_dob() -> None:
    c = _ctl("dob")
    _steady_dob(c, 1.0)
    held = c.d_hat_m_s2
    t = c.hold_level(_state(yaw=1.2))
    assert tilt_rad(t.q_wxyz) == pytest.approx(0.0, abs=1e-12)
    assert t.yaw_rad == pytest.approx(1.2)
    assert t.thrust_norm == pytest.approx(HOVER)
    assert c.hold_level(None).yaw_rad == pytest.approx(1.2)
    bad_state = VehicleState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (float("nan"), 0.0, 0.0, 0.0))
    assert math.isfinite(c.hold_level(bad_state).thrust_norm)
    assert c.d_hat_m_s2 == held
    c.update(DT, _state(ax=1.0), Setpoint((0.0, 0.0, -10.0)))  # resumes


def test_set_q_tau_refuses_below_bound_unless_override() -> None:
    c = _ctl("dob")
    assert c.tau_min_s == pytest.approx(0.0418, abs=5e-4)
    with pytest.raises(TauBelowBound) as exc:
        c.set_q_tau(0.03)
    assert exc.value.bound_s == pytest.approx(c.tau_min_s)
    assert "q_tau_s" in str(exc.value)
    with pytest.warns(RuntimeWarning, match="override"):
        c.set_q_tau(0.03, override=True)
    assert c.q_tau_s == 0.03
    c.set_q_tau(0.25)
    assert c.q_tau_s == 0.25
    with pytest.raises(ValueError, match="control period"):
        c.set_q_tau(0.005, override=True)


def test_set_q_tau_live_does_not_jump_d_hat() -> None:
    c = _ctl("dob")
    _steady_dob(c, 2.0)
    before = c.d_hat_m_s2[0]
    c.set_q_tau(0.2)
    us = _steady_dob(c, 2.0, 0.2)
    assert abs(c.d_hat_m_s2[0] - before) < 0.05
    assert abs(us[0] + before) < 0.1


def test_oracle_feeds_the_true_disturbance_forward() -> None:
    c = _ctl("oracle")
    c.set_disturbance_feedforward((1.0, -0.5))
    _, diag = c.update(DT, _state(), Setpoint((0.0, 0.0, -10.0)))
    assert diag.u_m_s2 == pytest.approx((-1.0, 0.5))
    assert diag.d_hat_m_s2 == pytest.approx((1.0, -0.5))
    c.set_disturbance_feedforward(None)
    _, diag = c.update(DT, _state(), Setpoint((0.0, 0.0, -10.0)))
    assert diag.u_m_s2 == pytest.approx((0.0, 0.0), abs=1e-9)
    with pytest.raises(ValueError, match="finite"):
        c.set_disturbance_feedforward((float("nan"), 0.0))


def test_pid_noi_has_no_horizontal_integrator_and_pid_does() -> None:
    for name, grows in (("pid", True), ("pid-noi", False)):
        c = _ctl(name)
        outs = [c.update(DT, _state(x=-1.0), Setpoint((0.0, 0.0, -10.0)))[1].u_r_m_s2[0]
                for _ in range(200)]
        assert (outs[-1] > outs[0] + 0.1) is grows


def test_yaw_setpoint_is_slew_limited_and_g_carries_yaw() -> None:
    c = _ctl("pid")
    t, _ = c.update(DT, _state(yaw=0.0), Setpoint((0.0, 0.0, -10.0), yaw_rad=math.pi / 2))
    assert t.yaw_rad == pytest.approx(math.radians(90.0) * DT, rel=1e-6)
    # At yaw 90° a north position error still commands north acceleration.
    c2 = _ctl("pid")
    _, diag = c2.update(DT, _state(x=-1.0, yaw=math.pi / 2), Setpoint((0.0, 0.0, -10.0), yaw_rad=math.pi / 2))
    assert diag.u_m_s2[0] > 0.5 and abs(diag.u_m_s2[1]) < 1e-9


def test_small_angle_map_option_is_close_to_exact() -> None:
    a = _ctl("pid")
    b = _ctl("pid", attitude_map="small-angle")
    ta, _ = a.update(DT, _state(x=-0.1), Setpoint((0.0, 0.0, -10.0)))
    tb, _ = b.update(DT, _state(x=-0.1), Setpoint((0.0, 0.0, -10.0)))
    assert tb.pitch_rad == pytest.approx(ta.pitch_rad, rel=1e-3)


def test_tau_between_the_two_bounds_warns_about_the_full_loop() -> None:
    c = _ctl("dob")
    assert c.tau_min_full_loop_s > c.tau_min_s
    with pytest.warns(RuntimeWarning, match="full-loop bound"):
        c.set_q_tau(0.5 * (c.tau_min_s + c.tau_min_full_loop_s))


def test_enabling_the_dob_after_pid_wound_its_integrator_causes_no_excursion() -> None:
    """PID holds a constant 2 m/s² pull with its integrator; switching the DOB on must not
    cancel the pull twice (without the hand-over the linear axis sim swings 0.9 m)."""
    from hexdob_gcs.control.axis_sim import simulate_axis

    c = _ctl("dob")
    c.set_dob_enabled(False)
    c.reset()

    def switch_on(t_s: float, ctl: Controller) -> None:
        if abs(t_s - 30.0) < 1e-9:
            ctl.set_dob_enabled(True)

    r = simulate_axis(c, lambda t: 2.0, duration_s=45.0, on_step=switch_on, skip_s=0.0)
    before = np.abs(r.x_m[(r.t_s > 25.0) & (r.t_s < 30.0)]).max()
    after = np.abs(r.x_m[r.t_s >= 30.0]).max()
    assert before < 0.02  # the integrator holds the constant pull
    assert after < 0.03, f"excursion {after:.3f} m after enabling the DOB"
    assert c._cascade.vel_int[0] == pytest.approx(0.0, abs=0.05)  # the DOB carries the pull now
