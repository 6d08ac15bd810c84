"""Mixer of eq. 2.2, pseudo-inverse, saturation priorities, PWM map of eq. 2.1."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.allocation import Mixer, allocation_matrix, mixer_matrix, pwm_from_thrust, thrust_from_pwm

L, BK, FMAX = 0.275, 0.016, 1.8 * 9.80665


def test_mixer_rows_are_eq_2_2() -> None:
    z = mixer_matrix(L, BK)
    s = math.sqrt(3) / 2
    assert z[0] == pytest.approx([1, 1, 1, 1, 1, 1])
    # roll: (F2, F3, F4) against (F1, F5, F6)
    assert z[1] == pytest.approx([-L / 2, L / 2, L, L / 2, -L / 2, -L])
    # pitch: (F1, F2) against (F4, F5)
    assert z[2] == pytest.approx([s * L, s * L, 0, -s * L, -s * L, 0])
    assert z[3] == pytest.approx([BK, -BK, BK, -BK, BK, -BK])


def test_pseudo_inverse_round_trips_and_is_minimum_norm() -> None:
    z, zp = mixer_matrix(L, BK), allocation_matrix(L, BK)
    assert z @ zp == pytest.approx(np.eye(4))
    u = np.array([39.1, 0.3, -0.2, 0.05])
    f = zp @ u
    # minimum norm: orthogonal to the null space of Z
    _, _, vt = np.linalg.svd(z)
    assert np.abs(vt[4:] @ f).max() < 1e-9


def test_unsaturated_allocation_gives_the_wrench_back() -> None:
    m = Mixer(L, BK, FMAX)
    f, sat = m.allocate_flag(39.1, 0.5, -0.4, 0.05)
    assert not sat
    assert m.wrench(f) == pytest.approx((39.1, 0.5, -0.4, 0.05))
    assert all(0 <= v <= FMAX for v in f)


def test_saturation_keeps_roll_pitch_before_yaw() -> None:
    m = Mixer(L, BK, FMAX)
    f, sat = m.allocate_flag(39.1, 2.0, 0.0, 2.0)  # far more yaw than the rotors can give
    assert sat
    t, r, p, y = m.wrench(f)
    assert r == pytest.approx(2.0, rel=1e-6) and p == pytest.approx(0.0, abs=1e-9)
    assert t == pytest.approx(39.1, rel=1e-6)
    assert 0.0 <= y < 2.0
    assert all(0.0 <= v <= FMAX for v in f)


def test_saturation_shifts_collective_to_keep_torque_at_low_thrust() -> None:
    m = Mixer(L, BK, FMAX)
    f, sat = m.allocate_flag(3.0, 1.5, 0.0, 0.0)
    assert sat
    _, r, _, _ = m.wrench(f)
    assert r == pytest.approx(1.5, rel=1e-6)
    assert min(f) == pytest.approx(0.0, abs=1e-12)


def test_clipped_when_nothing_else_works() -> None:
    m = Mixer(L, BK, FMAX)
    f = m.allocate(200.0, 0.0, 0.0, 0.0)
    assert f == pytest.approx([FMAX] * 6)


def test_pwm_map_eq_2_1() -> None:
    assert thrust_from_pwm(1500.0) == pytest.approx(0.025628 * 1500 - 29.7089)
    assert pwm_from_thrust(thrust_from_pwm(1700.0)) == pytest.approx(1700.0)
    assert pwm_from_thrust(0.0) == pytest.approx(1159.2, abs=0.1)
    assert pwm_from_thrust(FMAX) == pytest.approx(1848.0, abs=0.5)
    assert thrust_from_pwm(1000.0) == 0.0
