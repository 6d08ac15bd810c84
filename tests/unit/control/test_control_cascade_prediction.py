"""The cascade alone's hold predicted from a recorded disturbance (axis_sim.cascade_hold_error)
and the low-pass that takes the wind out of the DOB's estimate (axis_sim.lowpass)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexdob_gcs.control.axis_sim import (
    cascade_hold_error,
    lowpass,
    simulate_axis,
    thesis_controller,
)

DT = 0.01


def _sine(t: float) -> float:
    return 1.0 * math.sin(2.0 * math.pi * t / 8.0)


def test_the_prediction_is_the_cascade_flown_in_that_disturbance() -> None:
    c = thesis_controller("dob", 0.3)
    t = np.arange(0.0, 30.0, DT)
    e = cascade_hold_error(c.gains, c.limits, DT, c.nominal, 0.1, np.array([_sine(x) for x in t]))
    flown = simulate_axis(thesis_controller("pid", 0.3), _sine, duration_s=30.0, skip_s=0.0)
    assert e.shape == t.shape
    np.testing.assert_allclose(e, flown.x_m, atol=1e-9)
    assert 0.2 < float(np.sqrt(np.mean(e[1000:] ** 2))) < 0.8  # the cascade alone in the sine: tenths of a metre


def test_a_wind_the_cascade_had_settled_on_costs_no_error() -> None:
    c = thesis_controller("dob", 0.3)
    d = np.full(500, 4.0)
    assert np.max(np.abs(cascade_hold_error(c.gains, c.limits, DT, c.nominal, 0.1, d, settled_m_s2=4.0))) < 1e-9
    # the same wind arriving at once is a step the cascade rides out only slowly
    assert np.max(np.abs(cascade_hold_error(c.gains, c.limits, DT, c.nominal, 0.1, d))) > 0.3


def test_bad_input_is_refused() -> None:
    c = thesis_controller("dob", 0.3)
    for bad in (np.array([]), np.array([1.0, math.nan]), np.zeros((2, 2))):
        with pytest.raises(ValueError, match="d_m_s2"):
            cascade_hold_error(c.gains, c.limits, DT, c.nominal, 0.1, bad)


def test_lowpass_keeps_the_wind_and_drops_the_ringing() -> None:
    t = np.arange(0.0, 10.0, DT)
    wind = 2.0 + np.sin(2.0 * math.pi * 0.1 * t)
    ring = 6.0 * np.sin(2.0 * math.pi * 2.0 * t)
    y = lowpass(wind + ring, DT, 2.0 * math.pi * 0.5, x0=2.0)
    # 2 Hz at -24 dB (6 -> 0.38 m/s²), the wind as it was but for the lag (about 0.45 s)
    assert np.max(np.abs(y[200:] - wind[200:])) < 0.8
    assert np.max(np.abs(y[200:] - wind[200:])) < 0.2 * np.max(np.abs(ring))
    assert lowpass(np.full(50, 3.0), DT, 1.0)[0] == pytest.approx(3.0)  # at rest on the first value
    x = np.arange(5.0)
    np.testing.assert_array_equal(lowpass(x, DT, 1e6), x)  # at or above Nyquist: as it is
