"""Physics of the SITL plant: hover, free fall, ground, attitude step, drag, determinism."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy import signal

from hexdob_gcs.frames import GRAVITY_M_S2, euler_from_quat, quat_from_euler
from sitl.dynamics import aero_force_frd
from sitl.plant import Plant
from sitl.plant_config import AeroParams, AttitudeParams, PlantConfig, SensorParams, VehicleParams
from sitl.wind import ConstantWind, load_wind

Mk = Callable[..., Plant]


def _hold(p: Plant, thrust_norm: float, seconds: float, q: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)) -> None:
    """Stream a target at 100 Hz for ``seconds`` of simulated time."""
    for _ in range(round(seconds / 0.01)):
        p.set_attitude_target(q, thrust_norm)
        p.step(10)


def test_hover_thrust_is_weight_over_max_thrust_within_1pct(hovering: Plant, mk: Mk) -> None:
    cfg = PlantConfig()
    expected = cfg.vehicle.mass_kg * GRAVITY_M_S2 / (6 * cfg.vehicle.max_motor_thrust_n)
    assert hovering.hover_thrust_norm == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(3.99 / 10.8, rel=1e-9)  # 1.8 kgf a motor
    # at the stated hover thrust the body holds height: |a_z| < 1 % of g
    _hold(hovering, hovering.hover_thrust_norm, 2.0)
    tr = hovering.truth
    assert abs(tr.accel_ned_m_s2[2]) < 0.01 * GRAVITY_M_S2
    assert abs(tr.velocity_ned_m_s[2]) < 0.01
    assert tr.thrust_n == pytest.approx(cfg.vehicle.mass_kg * GRAVITY_M_S2, rel=0.01)
    # ±1 % thrust climbs / sinks: the equilibrium is within 1 % of the formula
    for sign in (+1, -1):
        p = mk()
        p.set_armed(True)
        p.reset_state((0.0, 0.0, -10.0))
        _hold(p, hovering.hover_thrust_norm * (1 + 0.01 * sign), 1.0)
        assert -sign * p.truth.velocity_ned_m_s[2] > 0.0


def test_free_fall_matches_g_in_vacuum(mk: Mk) -> None:
    p = mk(aero=AeroParams(air_density_kg_m3=0.0))
    p.reset_state((0.0, 0.0, -100.0))
    t_fall = 2.0
    p.step(round(t_fall / p.dt_s))
    tr = p.truth
    assert tr.accel_ned_m_s2 == pytest.approx((0.0, 0.0, GRAVITY_M_S2), abs=1e-9)
    assert tr.velocity_ned_m_s[2] == pytest.approx(GRAVITY_M_S2 * t_fall, rel=1e-9)
    # semi-implicit Euler: z error of g·t·dt/2
    assert tr.position_ned_m[2] == pytest.approx(-100.0 + 0.5 * GRAVITY_M_S2 * t_fall**2, abs=0.02)
    # an accelerometer in free fall reads nothing
    assert np.allclose(tr.specific_force_frd_m_s2, 0.0, atol=1e-9)


def test_free_fall_in_air_starts_at_g_and_drag_slows_it(mk: Mk) -> None:
    p = mk()
    p.reset_state((0.0, 0.0, -500.0))
    p.step(1)
    assert p.truth.accel_ned_m_s2[2] == pytest.approx(GRAVITY_M_S2, rel=1e-6)
    p.step(3000)
    tr = p.truth
    v = tr.velocity_ned_m_s[2]
    drag = 0.5 * 1.225 * 0.20 * v * v
    assert tr.accel_ned_m_s2[2] == pytest.approx(GRAVITY_M_S2 - drag / 3.99, rel=5e-3)


def test_rests_on_ground_before_take_off_and_never_falls_through(plant: Plant) -> None:
    p = plant
    assert p.truth.on_ground and p.truth.position_ned_m[2] == 0.0
    assert p.truth.specific_force_frd_m_s2 == pytest.approx((0.0, 0.0, -GRAVITY_M_S2))
    p.step(2000)  # disarmed: stays put
    assert p.truth.position_ned_m == (0.0, 0.0, 0.0) and p.truth.on_ground
    assert p.truth.motor_pwm_us == (1000.0,) * 6
    p.set_armed(True)
    _hold(p, 0.9 * p.hover_thrust_norm, 1.0)  # below hover thrust: still resting
    assert p.truth.on_ground and p.truth.position_ned_m[2] == 0.0
    max_z = 0.0
    for _ in range(150):  # climb 1.5 s
        p.set_attitude_target((1.0, 0.0, 0.0, 0.0), 0.5)
        p.step(10)
        max_z = max(max_z, p.truth.position_ned_m[2])
    assert not p.truth.on_ground and p.truth.position_ned_m[2] < -1.0
    landed_at = None
    for i in range(600):  # motors idle: falls and lands, never below the ground
        p.set_attitude_target((1.0, 0.0, 0.0, 0.0), 0.0)
        for _ in range(10):
            p.step(1)
            max_z = max(max_z, p.truth.position_ned_m[2])
        if landed_at is None and p.truth.on_ground:
            landed_at = i
    assert max_z <= 0.0
    assert landed_at is not None
    tr = p.truth
    assert tr.on_ground and tr.position_ned_m[2] == 0.0 and tr.velocity_ned_m_s == (0.0, 0.0, 0.0)
    roll, pitch, _ = euler_from_quat(tr.q_wxyz)
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12


def test_wind_does_not_slide_a_landed_vehicle(mk: Mk) -> None:
    p = mk(wind=ConstantWind((-5.0, 0.0, 0.0)))
    p.step(3000)
    assert p.truth.position_ned_m == (0.0, 0.0, 0.0)


def _attitude_step(mk: Mk, cfg: PlantConfig, step_rad: float, seconds: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    p = mk(cfg)
    p.set_armed(True)
    p.reset_state((0.0, 0.0, -20.0))
    q = tuple(float(c) for c in quat_from_euler(step_rad, 0.0, 0.0))
    p.set_attitude_target(q, p.hover_thrust_norm / math.cos(step_rad))
    ts, roll = [], []
    for _ in range(round(seconds / p.dt_s)):
        p.step(1)
        ts.append(p.t_s)
        roll.append(euler_from_quat(p.truth.q_wxyz)[0])
    return np.array(ts), np.array(roll)


def _model_step(ts: np.ndarray, step_rad: float, delay_s: float) -> np.ndarray:
    """Λn(s)·e^(−s·Td) step response (eq. 2.18), scipy."""
    j, p, i, d = 0.0282, 8.46, 28.2, 0.846
    tm = np.arange(0.0, ts[-1] + 0.01, 0.0005)
    _, y = signal.step(signal.lti([d, p, i], [j, d, p, i]), T=tm)
    return np.interp(ts - delay_s, tm, y, left=0.0) * step_rad


def _settling_time(ts: np.ndarray, y: np.ndarray, final: float, tol: float = 0.02) -> float:
    bad = np.nonzero(np.abs(y - final) > tol * abs(final))[0]
    return float(ts[bad[-1]]) if bad.size else 0.0


@pytest.mark.parametrize("motor_tau_s, rms_tol", [(0.0, 0.02), (0.005, 0.03)])
def test_attitude_step_settles_as_lambda_n_with_delay_predicts(
    motor_tau_s: float, rms_tol: float, mk: Mk, quiet_sensors: SensorParams
) -> None:
    step = 0.05
    cfg = dataclasses.replace(PlantConfig(), vehicle=VehicleParams(motor_tau_s=motor_tau_s), sensors=quiet_sensors)
    ts, roll = _attitude_step(mk, cfg, step)
    model = _model_step(ts, step, cfg.attitude.attitude_delay_s)
    err = roll - model
    # nothing moves before the 0.1 s delay has passed
    assert np.all(np.abs(roll[ts < 0.099]) < 1e-9)
    assert math.sqrt(float(np.mean(err**2))) < rms_tol * step
    assert abs(_settling_time(ts, roll, step) - _settling_time(ts, model, step)) < 0.05
    assert roll.max() / step == pytest.approx(model.max() / step, abs=0.1)
    assert roll[-1] == pytest.approx(step, rel=0.01)


def test_px4_mode_tracks_an_attitude_step(mk: Mk) -> None:
    cfg = dataclasses.replace(PlantConfig(), attitude=AttitudeParams(mode="px4"))
    ts, roll = _attitude_step(mk, cfg, 0.1, seconds=2.0)
    assert np.all(np.abs(roll[ts < 0.099]) < 1e-9)
    assert roll[-1] == pytest.approx(0.1, rel=0.02)
    assert _settling_time(ts, roll, 0.1, tol=0.05) < 1.5


def test_steady_5_m_s_wind_gives_the_stated_drag_force(mk: Mk) -> None:
    # stated in sitl/plant_config.py: ½ρ·CdA·|v|·v + k_r·T·v = 1.531 + 1.957 = 3.488 N at hover
    body = 0.5 * 1.225 * 0.10 * 5.0 * 5.0
    weight = 3.99 * GRAVITY_M_S2
    rotor = 0.01 * weight * 5.0
    assert body == pytest.approx(1.531, abs=1e-3)
    assert body + rotor == pytest.approx(3.488, abs=2e-3)
    assert aero_force_frd((-5.0, 0.0, 0.0), weight, 1.225, (0.10, 0.10, 0.20), 0.01)[0] == pytest.approx(-(body + rotor))
    p = mk(wind=load_wind("steady-5"))
    p.set_armed(True)
    p.reset_state((0.0, 0.0, -10.0))
    p.set_attitude_target((1.0, 0.0, 0.0, 0.0), p.hover_thrust_norm)
    p.step(20)
    tr = p.truth
    assert tr.wind_velocity_ned_m_s == (-5.0, 0.0, 0.0)
    assert tr.wind_force_ned_n[0] == pytest.approx(-(body + rotor), rel=0.01)
    assert abs(tr.wind_force_ned_n[1]) < 1e-9 and abs(tr.wind_force_ned_n[2]) < 1e-6
    assert tr.wind_accel_ned_m_s2[0] == pytest.approx(-(body + rotor) / 3.99, rel=0.01)
    # it is a force on the body: the vehicle accelerates downwind at F/m
    assert tr.accel_ned_m_s2[0] == pytest.approx(tr.wind_accel_ned_m_s2[0], rel=1e-3)
    # drifting with the air, there is no drag
    p.reset_state((0.0, 0.0, -10.0), velocity_ned_m_s=(-5.0, 0.0, 0.0))
    p.step(1)
    assert abs(p.truth.wind_force_ned_n[0]) < 1e-6


def test_profile_acceleration_enters_as_a_force_and_is_published(mk: Mk) -> None:
    p = mk(wind=ConstantWind(accel_ned_m_s2=(1.5, -2.0, 0.0)), aero=AeroParams(air_density_kg_m3=0.0))
    p.set_armed(True)
    p.reset_state((0.0, 0.0, -10.0))
    p.set_attitude_target((1.0, 0.0, 0.0, 0.0), p.hover_thrust_norm)
    p.step(5)
    tr = p.truth
    assert tr.wind_accel_ned_m_s2 == pytest.approx((1.5, -2.0, 0.0))
    assert tr.accel_ned_m_s2[:2] == pytest.approx((1.5, -2.0), rel=1e-6)


def test_target_path_is_delayed_by_attitude_delay(hovering: Plant) -> None:
    p = hovering
    q = tuple(float(c) for c in quat_from_euler(0.1, 0.0, 0.0))
    p.set_attitude_target(q, 0.4)
    p.step(100)  # the controller period starting at t = 0.1 s is the first to use it
    assert p.attitude_target[1] == pytest.approx(p.hover_thrust_norm)
    p.step(1)
    assert p.attitude_target == (pytest.approx(q), 0.4)
    p.set_attitude_delay(0.0)
    p.set_attitude_target((1.0, 0.0, 0.0, 0.0), 0.3)
    p.step(3)
    assert p.attitude_target[1] == 0.3


def test_bad_targets_are_refused_without_touching_the_plant(hovering: Plant) -> None:
    before = hovering.truth
    for q, th in [((math.nan, 0, 0, 0), 0.5), ((0, 0, 0, 0), 0.5), ((1, 0, 0, 0), math.inf), ((1, 0, 0), 0.5)]:
        with pytest.raises(ValueError):
            hovering.set_attitude_target(q, th)
    assert hovering.truth == before
    hovering.set_attitude_target((2.0, 0.0, 0.0, 0.0), 7.0)  # normalised, clamped
    hovering.set_attitude_delay(0.0)
    hovering.step(3)
    assert hovering.attitude_target == ((1.0, 0.0, 0.0, 0.0), 1.0)


def test_pwm_follows_eq_2_1(hovering: Plant) -> None:
    _hold(hovering, hovering.hover_thrust_norm, 0.5)
    tr = hovering.truth
    per_motor = 3.99 * GRAVITY_M_S2 / 6
    for f, pwm in zip(tr.motor_thrust_n, tr.motor_pwm_us, strict=True):
        assert f == pytest.approx(per_motor, rel=1e-3)
        assert 0.025628 * pwm - 29.7089 == pytest.approx(per_motor, rel=1e-3)
    hovering.set_armed(False)
    assert hovering.truth.motor_pwm_us == (1000.0,) * 6


def _run(mk: Mk, seed: int) -> list[tuple[float, ...]]:
    p = mk(wind=load_wind("dryden-light"), seed=seed)
    p.set_armed(True)
    p.reset_state((0.0, 0.0, -10.0))
    out = []
    for i in range(100):
        p.set_attitude_target(tuple(float(c) for c in quat_from_euler(0.02 * math.sin(i / 10), 0.0, 0.0)), p.hover_thrust_norm)
        p.step(10)
        tr = p.truth
        out.append(tr.position_ned_m + tr.q_wxyz + p.imu().specific_force_frd_m_s2 + p.position_estimate().position_ned_m)
    return out


def test_same_seed_same_run_other_seed_other_run(mk: Mk) -> None:
    a, b, c = _run(mk, 7), _run(mk, 7), _run(mk, 8)
    assert a == b
    assert a != c


def test_yaw_target_is_followed_and_the_mixer_yaw_sign_is_right(hovering: Plant) -> None:
    q = tuple(float(c) for c in quat_from_euler(0.0, 0.0, 0.5))
    _hold(hovering, hovering.hover_thrust_norm, 4.0, q)
    assert euler_from_quat(hovering.truth.q_wxyz)[2] == pytest.approx(0.5, abs=0.01)


def test_step_chunking_does_not_change_the_run(mk: Mk) -> None:
    # lockstep, real time and benchmarks step in different chunks: same trajectory, bit for bit
    runs = []
    for chunk in (1, 7, 10, 1000):
        p = mk(wind=load_wind("dryden-moderate"), seed=3)
        p.set_armed(True)
        p.reset_state((0.0, 0.0, -10.0))
        p.set_attitude_target(tuple(float(c) for c in quat_from_euler(0.05, -0.03, 0.2)), p.hover_thrust_norm)
        left = 2000
        while left:
            n = min(chunk, left)
            p.step(n)
            left -= n
        tr = p.truth
        runs.append((tr.position_ned_m, tr.velocity_ned_m_s, tr.q_wxyz, tr.motor_thrust_n))
    assert all(r == runs[0] for r in runs[1:])
