"""Q-filter and nominal model: closed forms and python-control cross-checks."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from hexdob_gcs.control.lti import DiscreteFilter, discretize
from hexdob_gcs.control.nominal import first_order_lag, pid_attitude_loop, second_order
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


def test_second_order_model_closed_form_python_control_and_the_dob_accepts_it() -> None:
    from hexdob_gcs.control.dob import AccelDOB

    m = second_order(8.0, 0.6)
    assert m.kind == "second-order" and m.relative_degree == 2 and m.tf.dc_gain() == pytest.approx(1.0)
    ref = control.tf([64.0], [1.0, 2 * 0.6 * 8.0, 64.0])
    w = np.logspace(-1, 3, 40)
    np.testing.assert_allclose(m.tf.freqresp(w), ref(1j * w), rtol=1e-12)
    poles = np.sort_complex(m.tf.poles())
    np.testing.assert_allclose(np.abs(poles), [8.0, 8.0], rtol=1e-12)  # |p| = ωn
    np.testing.assert_allclose(-poles.real / np.abs(poles), [0.6, 0.6], rtol=1e-12)  # ζ
    # Relative degree 2 = Q's: Q·Λn⁻¹ is biproper (a direct feedthrough), still proper.
    qlinv = q_tf(0.1) * m.tf.inverse()
    assert qlinv.is_proper and len(qlinv.num) == len(qlinv.den)
    for method in ("tustin", "zoh"):
        ss = discretize(qlinv, 0.01, method)
        assert ss.d != 0.0 and ss.dc_gain() == pytest.approx(1.0, abs=1e-12)
        dob = AccelDOB(m, QFilterSpec(0.1), 0.01, method)
        for _ in range(300):
            dob.update(np.array([1.5, -0.5]), np.zeros(2))  # a constant push, nothing sent
        np.testing.assert_allclose(dob.d_hat, [1.5, -0.5], rtol=1e-6)


def test_nominal_models_refuse_what_the_dob_cannot_invert() -> None:
    from hexdob_gcs.control.dob import AccelDOB
    from hexdob_gcs.control.lti import TransferFunction
    from hexdob_gcs.control.nominal import NominalModel

    for bad in ((0.0, 0.8), (-1.0, 0.8), (float("nan"), 0.8), (10.0, 0.0), (10.0, -0.2)):
        with pytest.raises(ValueError, match="omega_rad_s|zeta"):
            second_order(*bad)
    with pytest.raises(ValueError, match="time_constant_s"):
        first_order_lag(0.0)
    with pytest.raises(ValueError, match="not stable"):
        NominalModel(TransferFunction.of([1.0], [1.0, -1.0]), "custom")
    with pytest.raises(ValueError, match="zero with Re >= 0"):
        NominalModel(TransferFunction.of([-0.5, 1.0], [1.0, 3.0, 2.0]), "custom")  # RHP zero
    with pytest.raises(ValueError, match="improper"):
        NominalModel(TransferFunction.of([1.0, 0.0, 1.0], [1.0, 1.0]), "custom")
    third = NominalModel(TransferFunction.of([1.0], [1.0, 3.0, 3.0, 1.0]), "custom")
    with pytest.raises(ValueError, match="improper"):
        AccelDOB(third, QFilterSpec(0.1), 0.01)  # relative degree 3 > Q's 2
    fitted = NominalModel(TransferFunction.of([1.0], [0.24, 1.0]), "custom")  # any stable lag
    assert AccelDOB(fitted, QFilterSpec(0.1), 0.01).nominal == fitted
