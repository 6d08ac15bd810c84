"""Q-filter and nominal model: closed forms and python-control cross-checks."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from hexdob_gcs.control.lti import DiscreteFilter, discretize
from hexdob_gcs.control.nominal import first_order_lag, pid_attitude_loop
from hexdob_gcs.control.qfilter import QFilterSpec, q_bandwidth_rad_s, q_mag, q_tf


@pytest.mark.parametrize("tau", [0.04, 0.1, 0.25, 1.0])
@pytest.mark.parametrize("method", ["tustin", "zoh"])
def test_q_dc_gain_is_one_continuous_and_discrete(tau: float, method: str) -> None:
    assert q_tf(tau).dc_gain() == pytest.approx(1.0)
    assert discretize(q_tf(tau), 0.01, method).dc_gain() == pytest.approx(1.0, abs=1e-12)


def test_q_closed_form_bandwidth() -> None:
    # a0 = 1, a1 = 2: |Q| = 1/(1 + (τω)²), -3 dB at τω = sqrt(sqrt(2) - 1).
    for tau in (0.05, 0.1, 0.25):
        assert q_bandwidth_rad_s(tau) == pytest.approx(math.sqrt(math.sqrt(2) - 1) / tau, rel=1e-9)
    # Underdamped Q (a1 small) has a resonance: the bandwidth is the last -3 dB crossing.
    bw = q_bandwidth_rad_s(0.1, 1.0, 0.5)
    assert float(q_mag(np.array([bw]), 0.1, 1.0, 0.5)[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    assert float(q_mag(np.array([1.05 * bw]), 0.1, 1.0, 0.5)[0]) < 1 / math.sqrt(2)


def test_q_matches_python_control() -> None:
    w = np.logspace(-1, 3, 50)
    for tau, a0, a1 in ((0.1, 1.0, 2.0), (0.05, 2.0, 1.0)):
        ref = control.tf([a0], [tau**2, a1 * tau, a0])
        mag_ref = np.abs(ref(1j * w))
        np.testing.assert_allclose(q_mag(w, tau, a0, a1), mag_ref, rtol=1e-12)
        np.testing.assert_allclose(np.abs(q_tf(tau, a0, a1).freqresp(w)), mag_ref, rtol=1e-12)


def test_nominal_pid_loop_closed_form_and_python_control() -> None:
    m = pid_attitude_loop(0.0282, 8.46, 28.2, 0.846)
    # J s³ + D s² + P s + I = J (s + 10)³ with the thesis gains.
    np.testing.assert_allclose(np.sort_complex(m.tf.poles()).real, [-10, -10, -10], atol=2e-3)
    assert m.tf.dc_gain() == pytest.approx(1.0)
    ref = control.feedback(control.tf([0.846, 8.46, 28.2], [1, 0]) * control.tf([1], [0.0282, 0, 0]))
    w = np.logspace(-1, 3, 40)
    np.testing.assert_allclose(m.tf.freqresp(w), ref(1j * w), rtol=1e-10)
    # Relative degree 1 -> Q·Λn⁻¹ proper.
    assert (q_tf(0.1) * m.tf.inverse()).is_proper
    with pytest.raises(ValueError, match="unstable"):
        pid_attitude_loop(1.0, 1.0, 10.0, 1.0)


def test_first_order_lag_model() -> None:
    m = first_order_lag(0.15)
    assert m.kind == "lag" and m.relative_degree == 1
    assert m.tf.dc_gain() == pytest.approx(1.0)
    assert abs(m.tf.freqresp(np.array([1 / 0.15]))[0]) == pytest.approx(1 / math.sqrt(2))
    f = DiscreteFilter(discretize(q_tf(0.1) * m.tf.inverse(), 0.01), channels=1)
    ys = [float(f.step(np.array([1.0]))[0]) for _ in range(300)]
    assert ys[-1] == pytest.approx(1.0, abs=1e-6)


def test_qfilter_spec_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="tau_s"):
        QFilterSpec(0.0)
    with pytest.raises(ValueError, match="a1"):
        QFilterSpec(0.1, 1.0, float("nan"))
