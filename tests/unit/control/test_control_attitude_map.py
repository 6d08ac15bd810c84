"""G(‖a‖, ψ), its inverse, and the exact thrust-vector map."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hexdob_gcs.control.attitude_map import (
    attitude_from_accel,
    attitude_small_angle,
    g_inverse,
    g_matrix,
    limit_accel,
    roll_pitch_small_angle,
)
from hexdob_gcs.frames import GRAVITY_M_S2, quat_to_dcm

HOVER = 3.99 / 10.8


@given(st.floats(0.1, 30.0), st.floats(-10.0, 10.0))
def test_g_times_g_inverse_is_identity_at_any_yaw(a_norm: float, yaw: float) -> None:
    np.testing.assert_allclose(g_matrix(a_norm, yaw) @ g_inverse(a_norm, yaw), np.eye(2), atol=1e-12)


def test_g_signs_follow_ned_frd() -> None:
    # Nose up (positive pitch) at yaw 0 accelerates backwards (−north); right roll → +east.
    acc = g_matrix(GRAVITY_M_S2, 0.0) @ np.array([0.0, 0.1])
    assert acc[0] < 0 and acc[1] == pytest.approx(0.0)
    acc = g_matrix(GRAVITY_M_S2, 0.0) @ np.array([0.1, 0.0])
    assert acc[1] > 0 and acc[0] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="singular"):
        g_inverse(0.0, 0.0)


def test_hover_gives_level_attitude_and_hover_thrust() -> None:
    for yaw in (0.0, 1.0, -2.5):
        r = attitude_from_accel((0.0, 0.0, 0.0), yaw, HOVER)
        assert r.tilt_rad == pytest.approx(0.0, abs=1e-12)
        assert r.thrust_norm == pytest.approx(HOVER)
        assert r.yaw_rad == pytest.approx(yaw)
        assert r.roll_rad == pytest.approx(0.0, abs=1e-12)


@given(st.floats(-8.0, 8.0), st.floats(-8.0, 8.0), st.floats(-5.0, 5.0), st.floats(-3.1, 3.1))
def test_exact_map_produces_the_asked_acceleration(ax: float, ay: float, az: float, yaw: float) -> None:
    r = attitude_from_accel((ax, ay, az), yaw, HOVER)
    # Thrust along body −z, scaled so that hover thrust balances g.
    force = quat_to_dcm(r.q_wxyz) @ np.array([0.0, 0.0, -r.thrust_norm * GRAVITY_M_S2 / HOVER])
    np.testing.assert_allclose(force + [0.0, 0.0, GRAVITY_M_S2], [ax, ay, az], atol=1e-9)
    assert math.cos(r.yaw_rad - yaw) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0, 3.0])
def test_exact_agrees_with_small_angle_at_small_tilt(yaw: float) -> None:
    acc = (0.12, -0.08)
    exact = attitude_from_accel((*acc, 0.0), yaw, HOVER)
    roll, pitch = roll_pitch_small_angle(acc, GRAVITY_M_S2, yaw)
    assert exact.roll_rad == pytest.approx(roll, abs=2e-5)
    assert exact.pitch_rad == pytest.approx(pitch, abs=2e-5)
    small = attitude_small_angle((*acc, 0.0), yaw, HOVER)
    assert small.thrust_norm == pytest.approx(exact.thrust_norm, rel=1e-4)


@given(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0), st.floats(-30.0, 30.0))
def test_limit_honours_tilt_and_thrust(ax: float, ay: float, az: float) -> None:
    tilt_max = math.radians(35.0)
    lim = limit_accel((ax, ay, az), HOVER, tilt_max, 0.12, 1.0)
    r = attitude_from_accel(lim.accel_ned_m_s2, 0.0, HOVER)
    assert r.tilt_rad <= tilt_max + 1e-9
    assert 0.12 - 1e-9 <= r.thrust_norm <= 1.0 + 1e-9
    # Direction of the horizontal command is kept.
    h_in, h_out = math.hypot(ax, ay), math.hypot(*lim.accel_ned_m_s2[:2])
    if h_out > 1e-9:
        assert (ax * lim.accel_ned_m_s2[0] + ay * lim.accel_ned_m_s2[1]) == pytest.approx(h_in * h_out, rel=1e-9)
    if lim.tilt_saturated:
        assert r.tilt_rad == pytest.approx(tilt_max, abs=1e-9)
