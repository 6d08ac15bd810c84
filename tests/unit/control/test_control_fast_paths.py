"""The control period's plain-float paths equal the general (numpy) forms on random inputs.

Each fast path sits beside a general one (``step``/``step_floats``, ``update``/
``update_floats``, ``attitude_from_accel``/``attitude_from_accel_floats``, …); the
references here are the matrix/array forms the fast paths replaced, written out with
numpy. Agreement is to rounding (BLAS sums in another order), bit for bit where both
paths share the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexdob_gcs.control.attitude_map import (
    attitude_from_accel,
    attitude_from_accel_floats,
    attitude_small_angle,
    attitude_small_angle_floats,
    limit_accel,
    limit_accel_floats,
    limit_constants,
)
from hexdob_gcs.control.controller import _finite3, _finite4
from hexdob_gcs.control.dob import AccelDOB
from hexdob_gcs.control.lti import DiscreteFilter, FractionalDelay, discretize
from hexdob_gcs.control.nominal import first_order_lag, pid_attitude_loop, second_order
from hexdob_gcs.control.position import CascadeGains, PositionCascade
from hexdob_gcs.control.qfilter import QFilterSpec, q_tf
from hexdob_gcs.frames import GRAVITY_M_S2, quat_from_euler

PID = pid_attitude_loop(0.0282, 8.46, 28.2, 0.846)


@pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients")
@pytest.mark.parametrize("nominal", [PID, first_order_lag(0.1), second_order(10.0, 0.8)])
@pytest.mark.parametrize("method", ["tustin", "zoh"])
@pytest.mark.parametrize("channels", [1, 2, 3])
def test_filter_step_equals_the_matrix_form(nominal: object, method: str, channels: int) -> None:
    for tf in (q_tf(0.096), q_tf(0.096) * nominal.tf.inverse()):  # type: ignore[attr-defined]
        ss = discretize(tf, 0.01, method)
        f = DiscreteFilter(ss, channels)
        g = DiscreteFilter(ss, channels)
        rng = np.random.default_rng(channels)
        x = np.zeros((ss.order, channels))
        for _ in range(200):
            u = rng.normal(size=channels)
            y_ref = (ss.c.reshape(1, -1) @ x)[0] + ss.d * u
            x = ss.a @ x + ss.b.reshape(-1, 1) * u
            y = f.step(u)
            y_fast = g.step_floats(tuple(u.tolist()))
            assert np.array_equal(y, np.array(y_fast))  # one compiled update behind both
            np.testing.assert_allclose(y, y_ref, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(y_ref).max()))
        np.testing.assert_allclose(f.state, x, rtol=1e-10, atol=1e-12 * np.abs(x).max())
        assert np.array_equal(f.output(u), f.output(u))  # output does not advance
        f.reset(np.ones(channels))
        np.testing.assert_allclose(f.state[:, 0], ss.steady_state(1.0))


def test_order_zero_filter_is_a_gain() -> None:
    from hexdob_gcs.control.lti import TransferFunction

    f = DiscreteFilter(discretize(TransferFunction.of([3.0], [2.0]), 0.01), 2)
    assert f.step_floats((1.0, -2.0)) == (1.5, -3.0)
    np.testing.assert_array_equal(f.step(np.array([2.0, 4.0])), [3.0, 6.0])


@pytest.mark.parametrize("delay_s", [0.0, 0.02, 0.035, 0.1])
def test_delay_line_step_floats_equals_step_and_the_shift(delay_s: float) -> None:
    a = FractionalDelay(delay_s, 0.01, 2, history_s=0.2)
    b = FractionalDelay(delay_s, 0.01, 2, history_s=0.2)
    rng = np.random.default_rng(3)
    us = rng.normal(size=(60, 2))
    m = delay_s / 0.01
    n, f = int(math.floor(m + 1e-9)), m - math.floor(m + 1e-9)
    for k, u in enumerate(us):
        y = a.step(u)
        y_fast = b.step_floats(tuple(u.tolist()))
        assert np.array_equal(y, np.array(y_fast))
        old = us[k - n] if k - n >= 0 else np.zeros(2)
        older = us[k - n - 1] if k - n - 1 >= 0 else np.zeros(2)
        np.testing.assert_allclose(y, (1.0 - f) * old + f * older, rtol=1e-12, atol=1e-15)
    hist = a.history()
    np.testing.assert_array_equal(hist[0], us[-1])
    np.testing.assert_array_equal(hist[3], us[-4])


@pytest.mark.parametrize("delay_s", [0.0, 0.025])
def test_dob_update_floats_equals_update(delay_s: float) -> None:
    a = AccelDOB(PID, QFilterSpec(0.096), 0.01, model_delay_s=delay_s)
    b = AccelDOB(PID, QFilterSpec(0.096), 0.01, model_delay_s=delay_s)
    rng = np.random.default_rng(5)
    for k in range(300):
        acc, u = rng.normal(size=2), rng.normal(size=2)
        d = a.update(acc, u)
        d_fast = b.update_floats(tuple(acc.tolist()), tuple(u.tolist()))
        assert np.array_equal(d, np.array(d_fast))
        if k == 150:  # a bumpless switch on both
            a.set_q(QFilterSpec(0.12))
            b.set_q(QFilterSpec(0.12))
    with pytest.raises(ValueError, match="finite"):
        b.update_floats((math.nan, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        b.update_floats((0.0, 0.0), (0.0, math.inf))
    assert b.update_floats((1e308, 1e308), (0.0, 0.0)) is not None  # finite, only the sum overflows
    b.frozen = True
    assert b.update_floats((5.0, 5.0), (0.0, 0.0)) == tuple(b.d_hat.tolist())


def _cascade_reference(g: CascadeGains, xy_i: bool, steps: list[tuple]) -> list[np.ndarray]:
    """The array form of the cascade, as it was written with numpy."""
    kp = np.array([g.xy_p, g.xy_p, g.z_p])
    kv = np.array([g.xy_vel_p, g.xy_vel_p, g.z_vel_p])
    ki_xy = g.xy_vel_i if xy_i else 0.0
    ki = np.array([ki_xy, ki_xy, g.z_vel_i])
    kd = np.array([g.xy_vel_d, g.xy_vel_d, g.z_vel_d])
    vel_int, vel_prev, vel_dot = np.zeros(3), None, np.zeros(3)
    out = []
    for dt, pos, vel, pos_sp, vel_ff, acc_ff, limit in steps:
        vel_sp = kp * (pos_sp - pos) + vel_ff
        h = math.hypot(vel_sp[0], vel_sp[1])
        if h > g.xy_vel_max_m_s:
            vel_sp[:2] *= g.xy_vel_max_m_s / h
        vel_sp[2] = min(max(vel_sp[2], -g.z_vel_max_up_m_s), g.z_vel_max_dn_m_s)
        if vel_prev is None:
            vel_dot[:] = 0.0
        else:
            rc = 1.0 / (2.0 * math.pi * g.vel_deriv_lpf_hz)
            vel_dot += dt / (dt + rc) * ((vel - vel_prev) / dt - vel_dot)
        vel_prev = vel.copy()
        err = vel_sp - vel
        acc = kv * err + vel_int - kd * vel_dot + acc_ff
        out.append(np.concatenate([acc, vel_sp, err]))
        wanted, produced = acc[:2], acc[:2] * limit
        e = err.copy()
        low, high = limit < 0.7, limit > 0.9
        if (low and e[2] >= 0.0) or (high and e[2] <= 0.0):
            e[2] = 0.0
        lim = produced if float(wanted @ wanted) > float(produced @ produced) else wanted
        e[:2] -= 2.0 / kv[0] * (wanted - lim)
        vel_int += ki * e * dt
        vel_int[2] = min(max(vel_int[2], -GRAVITY_M_S2), GRAVITY_M_S2)
    return out


@pytest.mark.parametrize("xy_i", [True, False])
def test_cascade_float_path_equals_the_array_form(xy_i: bool) -> None:
    g = CascadeGains()
    rng = np.random.default_rng(7)
    steps = [(0.01 + 0.002 * rng.random(), rng.normal(size=3) * 5, rng.normal(size=3) * 2,
              rng.normal(size=3) * 5, rng.normal(size=3), rng.normal(size=3), rng.random())
             for _ in range(300)]
    steps[5] = (0.01, np.zeros(3), np.zeros(3), np.array([40.0, 0.0, 0.0]), np.zeros(3), np.zeros(3), 1.0)
    ref = _cascade_reference(g, xy_i, steps)
    a, b = PositionCascade(g, xy_i), PositionCascade(g, xy_i)
    for (dt, pos, vel, pos_sp, vel_ff, acc_ff, limit), want in zip(steps, ref, strict=True):
        o = a.update(dt, pos, vel, pos_sp, vel_ff, acc_ff)
        acc, vel_sp, err = b.update_floats(dt, *(tuple(v.tolist()) for v in (pos, vel, pos_sp, vel_ff, acc_ff)))
        got = np.concatenate([o.accel_sp_ned_m_s2, o.vel_sp_ned_m_s, o.vel_err_ned_m_s])
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
        assert np.array_equal(got, np.array([*acc, *vel_sp, *err]))
        a.integrate(dt, o.vel_err_ned_m_s, o.accel_sp_ned_m_s2[:2], o.accel_sp_ned_m_s2[:2] * limit,
                    limit < 0.7, limit > 0.9)
        b.integrate_floats(dt, err, (acc[0], acc[1]), (acc[0] * limit, acc[1] * limit), limit < 0.7, limit > 0.9)
    assert np.array_equal(a.vel_int, b.vel_int)
    a.bleed_xy_integrator(0.25)
    assert a.vel_int[0] == pytest.approx(0.75 * b.vel_int[0])


def _exact_reference(ax: float, ay: float, az: float, yaw: float) -> np.ndarray:
    """Body axes as columns, then the quaternion from the matrix with numpy (w >= 0)."""
    f = np.array([ax, ay, az - GRAVITY_M_S2])
    zb = -f / np.linalg.norm(f)
    yc = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    xb = np.cross(yc, zb)
    xb /= np.linalg.norm(xb)
    yb = np.cross(zb, xb)
    r = np.column_stack([xb, yb, zb])
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(r).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def test_attitude_maps_float_paths_equal_the_general_ones() -> None:
    rng = np.random.default_rng(11)
    for _ in range(500):
        ax, ay = rng.normal(size=2) * 4.0
        az = rng.uniform(-8.0, 8.0)
        yaw = rng.uniform(-math.pi, math.pi)
        for general, fast in ((attitude_from_accel, attitude_from_accel_floats),
                              (attitude_small_angle, attitude_small_angle_floats)):
            t = general((ax, ay, az), yaw, 0.4)
            assert (t.q_wxyz, t.thrust_norm, t.roll_rad, t.pitch_rad, t.yaw_rad, t.tilt_rad) == \
                fast(ax, ay, az, yaw, 0.4)
        q, thrust, roll, pitch, yaw_out, _ = attitude_from_accel_floats(ax, ay, az, yaw, 0.4)
        np.testing.assert_allclose(q, _exact_reference(ax, ay, az, yaw), atol=1e-14)
        qe = quat_from_euler(roll, pitch, yaw_out)
        np.testing.assert_allclose(q, qe if qe[0] >= 0 else -qe, atol=1e-14)
        assert thrust == pytest.approx(math.hypot(ax, ay, GRAVITY_M_S2 - az) * 0.4 / GRAVITY_M_S2, rel=1e-15)


def test_limit_float_path_equals_limit_accel() -> None:
    rng = np.random.default_rng(13)
    consts = limit_constants(0.4, math.radians(35.0), 0.12, 1.0)
    for _ in range(2000):
        a = tuple((rng.normal(size=3) * (2.0, 12.0, 15.0)[rng.integers(3)]).tolist())
        lim = limit_accel(a, 0.4, math.radians(35.0), 0.12, 1.0)
        ax, ay, az, tilt_sat, thrust_sat = limit_accel_floats(*a, *consts)
        assert lim.accel_ned_m_s2 == (ax, ay, az)
        assert (lim.tilt_saturated, lim.thrust_saturated) == (tilt_sat, thrust_sat)


def test_finite_tuples_check_as_the_vector_check_does() -> None:
    assert _finite3("p", (1, 2.5, np.float64(3.0))) == (1.0, 2.5, 3.0)
    assert _finite3("p", np.array([1.0, 2.0, 3.0])) == (1.0, 2.0, 3.0)
    assert _finite3("p", (1e308, 1e308, 0.0)) == (1e308, 1e308, 0.0)  # finite; its sum is not
    assert _finite4("q", [1.0, 0.0, 0.0, 0.0]) == (1.0, 0.0, 0.0, 0.0)
    for bad, match in (((1.0, math.nan, 0.0), "finite"), ((1.0, 2.0), "3 numbers"),
                       ((1.0, 2.0, 3.0, 4.0), "3 numbers"), (None, "3 numbers"),
                       (("a", 1.0, 2.0), "3 numbers"), ((math.inf, -math.inf, 0.0), "finite")):
        with pytest.raises(ValueError, match=match):
            _finite3("p", bad)
    with pytest.raises(ValueError, match="finite"):
        _finite4("q", (1.0, 0.0, 0.0, math.nan))
