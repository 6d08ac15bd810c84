"""The wrong-model detector (hexdob_gcs.control.guard) on synthetic, seeded signals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexdob_gcs.control.guard import GuardSpec, ModelGuard

DT = 0.01


def _feed(g: ModelGuard, dx: np.ndarray, dy: np.ndarray, sat: np.ndarray) -> list[float]:
    """Feed the series; the times (s) at which it tripped (rearmed after each)."""
    trips = []
    for i in range(len(dx)):
        if g.update(float(dx[i]), float(dy[i]), bool(sat[i])):
            trips.append(i * DT)
            g.rearm()
    return trips


def _t(duration_s: float) -> np.ndarray:
    return np.arange(int(round(duration_s / DT))) * DT


def test_a_ringing_dob_at_the_tilt_limit_trips_within_four_seconds() -> None:
    # what ArduPilot's SITL does with the thesis model: d^ +-4 m/s2 at 0.8 Hz, tilt at its
    # limit two periods out of three
    t = _t(6.0)
    rng = np.random.default_rng(1)
    dx = -2.0 + 3.5 * np.sin(2 * np.pi * 0.8 * t) + 0.1 * rng.standard_normal(t.size)
    dy = 3.0 * np.cos(2 * np.pi * 0.8 * t)
    sat = np.abs(np.sin(2 * np.pi * 0.8 * t)) > 0.5
    g = ModelGuard(DT)
    trips = _feed(g, dx, dy, sat)
    assert trips and trips[0] <= 4.0
    assert g.frequency_hz == pytest.approx(0.8, abs=0.2)


def test_a_large_ring_trips_without_saturation_and_a_small_one_needs_it() -> None:
    t = _t(8.0)
    big = 3.5 * np.sin(2 * np.pi * 1.2 * t)  # RMS 2.5 m/s2: over ring_alone
    small = 2.0 * np.sin(2 * np.pi * 1.2 * t)  # RMS 1.4: counts only with saturation
    no = np.zeros(t.size, dtype=bool)
    assert _feed(ModelGuard(DT), big, np.zeros(t.size), no)
    assert not _feed(ModelGuard(DT), small, np.zeros(t.size), no)
    assert _feed(ModelGuard(DT), small, np.zeros(t.size), np.ones(t.size, dtype=bool))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_wind_the_dob_follows_never_trips(seed: int) -> None:
    # slow wind (the thesis's sines: -5..2.5 m/s2, periods of seconds), a steady push,
    # sensor noise through the observer, and saturation now and then
    rng = np.random.default_rng(seed)
    t = _t(60.0)
    ph = rng.uniform(0, 2 * np.pi, 4)
    dx = 3.0 + sum(a * np.sin(2 * np.pi * f * t + p) for a, f, p in zip((2.0, 1.5, 1.0, 0.5), (0.05, 0.1, 0.17, 0.25), ph, strict=True))
    dy = -1.0 + 2.0 * np.sin(2 * np.pi * 0.08 * t + ph[0])
    dx = dx + 0.15 * rng.standard_normal(t.size)
    dy = dy + 0.15 * rng.standard_normal(t.size)
    sat = rng.random(t.size) < 0.1
    g = ModelGuard(DT)
    assert _feed(g, dx, dy, sat) == []
    assert g.peak_score < 0.5


def test_steps_and_ramps_of_the_wind_do_not_trip_even_at_the_tilt_limit() -> None:
    # a 1-cosine gust (6 m/s2 over 1 s) and a 5 m/s2 step, the command at its limit throughout
    t = _t(20.0)
    gust = np.where((t > 5) & (t < 7), 3.0 * (1 - np.cos(np.pi * (t - 5))), 0.0)
    step = np.where(t > 12, 5.0, 0.0)
    g = ModelGuard(DT)
    assert _feed(g, gust + step, np.zeros(t.size), np.ones(t.size, dtype=bool)) == []
    ramp = ModelGuard(DT)
    for i in range(3000):
        ramp.update(0.002 * i, 0.0, False)
    assert ramp.ring_m_s2 < 1e-3  # the second-order high-pass leaves a ramp at zero


def test_grace_inactive_reset_and_nan() -> None:
    spec = GuardSpec(grace_s=2.0, trip_s=0.5)
    g = ModelGuard(DT, spec)
    t = _t(10.0)
    ring = 4.0 * np.sin(2 * np.pi * 1.0 * t)
    for i in range(150):  # 1.5 s: still in grace
        assert not g.update(float(ring[i]), 0.0, True)
    assert g.counting_score == 0.0
    tripped = [i for i in range(150, 400) if g.update(float(ring[i]), 0.0, True)]
    # grace, then four swings (a half period each) while the score holds
    assert tripped and (tripped[0] * DT) == pytest.approx(2.0 + 2.0, abs=0.15)
    # not again without a rearm
    assert not any(g.update(float(ring[i]), 0.0, True) for i in range(400, 600))
    g.rearm()
    assert g.ring_m_s2 == 0.0 and g.over_s == 0.0
    assert not g.update(math.nan, 0.0, True)  # skipped
    g.update(0.0, 0.0, False, active=False)  # the DOB off: forget everything
    assert g.active_s == 0.0 and g.peak_score == 0.0


def test_bad_specs_and_periods_are_refused() -> None:
    with pytest.raises(ValueError, match="band_lo_hz"):
        GuardSpec(band_lo_hz=5.0, band_hi_hz=4.0)
    with pytest.raises(ValueError, match="saturation_confirm"):
        GuardSpec(saturation_confirm=1.5)
    with pytest.raises(ValueError, match="ring_alone"):
        GuardSpec(ring_alone=0.5)
    with pytest.raises(ValueError, match="window_s"):
        GuardSpec(window_s=math.nan)
    with pytest.raises(ValueError, match="Nyquist"):
        ModelGuard(0.2)
    g = ModelGuard(DT)
    g.set_period(0.02)
    assert g.dt_s == 0.02


def test_the_dob_hands_the_wind_to_the_integrator_when_ramped_out() -> None:
    from hexdob_gcs.config import ControllerConfig, VehicleConfig
    from hexdob_gcs.named_controllers import make_controller
    from hexdob_gcs.types import Setpoint, VehicleState

    ctrl = make_controller("dob", VehicleConfig(), ControllerConfig(), DT)
    state = VehicleState(0.0, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    sp = Setpoint((0.0, 0.0, -10.0))
    ctrl.update(DT, state, sp)
    before = ctrl._cascade.vel_int.copy()
    ctrl.set_dob_hand_back((2.0, -1.0))
    ctrl.set_dob_enabled(False)
    for _ in range(100):  # 1 s: past the 0.5 s ramp
        ctrl.update(DT, state, sp)
    moved = ctrl._cascade.vel_int - before
    # the integrator also integrates the (zero) velocity error: only the hand-back moved it
    assert moved[0] == pytest.approx(-2.0, abs=1e-6) and moved[1] == pytest.approx(1.0, abs=1e-6)
    ctrl.set_dob_enabled(True)
    for _ in range(100):
        ctrl.update(DT, state, sp)
    with pytest.raises(ValueError, match="hand-back"):
        ctrl.set_dob_hand_back((math.nan, 0.0))


@pytest.mark.parametrize("f_hz, amp, zeta", [(0.6, 8.0, 0.15), (0.6, 12.0, 0.25), (1.2, 8.0, 0.17),
                                              (0.5, 12.0, 0.2), (2.0, 12.0, 0.15)])
def test_a_stable_loop_ringing_down_after_a_wind_step_at_the_tilt_limit_does_not_trip(
        f_hz: float, amp: float, zeta: float) -> None:
    # a wind that stops at once (8 m/s to calm: the vehicle tilted into it is suddenly
    # pushed by nothing): d^ rings down from amp m/s2 with the command at its limit (each of
    # these tripped the guard before it told a ring-down from a ring); the same ring kept up
    # is a model that does not fit, and trips
    t = _t(14.0)
    w = 2 * np.pi * f_hz
    decay = np.where(t > 2.0, np.exp(-zeta * w * (t - 2.0)), 0.0)
    ring = amp * decay * np.sin(w * np.sqrt(1 - zeta**2) * (t - 2.0))
    sat = np.ones(t.size, dtype=bool)
    assert _feed(ModelGuard(DT), ring, np.zeros(t.size), sat) == []
    assert _feed(ModelGuard(DT, GuardSpec(sustain=0.0, swings=3)), ring, np.zeros(t.size), sat)
    kept = np.where(t > 2.0, 3.5 * np.sin(w * (t - 2.0)), 0.0)
    trips = _feed(ModelGuard(DT), kept, np.zeros(t.size), sat)
    assert trips and trips[0] <= 2.0 + 5.0


def test_sustain_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match="sustain"):
        GuardSpec(sustain=1.0)
