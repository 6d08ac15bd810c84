"""Discretisation and hand-stepped filters against scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from hexdob_gcs.control.lti import DiscreteFilter, TransferFunction, discretize
from hexdob_gcs.control.nominal import pid_attitude_loop
from hexdob_gcs.control.qfilter import q_tf


@pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients")
@pytest.mark.parametrize("method", ["tustin", "zoh"])
def test_step_matches_scipy_dlsim(method: str) -> None:
    tf = q_tf(0.1) * pid_attitude_loop(0.0282, 8.46, 28.2, 0.846).tf.inverse()
    dt = 0.01
    ss = discretize(tf, dt, method)
    rng = np.random.default_rng(1)
    u = rng.normal(size=300)
    f = DiscreteFilter(ss, channels=2)
    ours = np.array([f.step(np.array([x, -2.0 * x])) for x in u])
    sys_d = signal.cont2discrete((np.array(tf.num), np.array(tf.den)), dt,
                                 method="bilinear" if method == "tustin" else "zoh")
    _, ref = signal.dlsim((sys_d[0], sys_d[1], dt), u)
    np.testing.assert_allclose(ours[:, 0], ref[:, 0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours[:, 1], -2.0 * ref[:, 0], rtol=1e-9, atol=1e-9)


def test_tustin_frequency_response_matches_warped_continuous() -> None:
    tf = q_tf(0.05)
    dt = 0.01
    ss = discretize(tf, dt, "tustin")
    w = np.array([1.0, 5.0, 20.0, 60.0])
    z = np.exp(1j * w * dt)
    hd = np.array([ss.c @ np.linalg.solve(zz * np.eye(ss.order) - ss.a, ss.b) + ss.d for zz in z])
    w_warp = 2.0 / dt * np.tan(w * dt / 2.0)  # Tustin maps jω_c = (2/T) tan(ωT/2)
    np.testing.assert_allclose(hd, tf.freqresp(w_warp), rtol=1e-9)


def test_steady_state_reset_gives_constant_output() -> None:
    ss = discretize(q_tf(0.2), 0.01, "zoh")
    f = DiscreteFilter(ss, channels=2)
    f.reset([3.0, -1.0])
    for _ in range(5):
        y = f.step(np.array([3.0, -1.0]))
        np.testing.assert_allclose(y, [3.0, -1.0], atol=1e-12)
    f.reset()
    assert np.all(f.state == 0.0)


def test_improper_and_bad_method_are_refused() -> None:
    with pytest.raises(ValueError, match="improper"):
        discretize(TransferFunction.of([1.0, 0.0, 0.0], [1.0, 1.0]), 0.01)
    with pytest.raises(ValueError, match="not one of"):
        discretize(q_tf(0.1), 0.01, "euler")
    with pytest.raises(ValueError, match="positive"):
        discretize(q_tf(0.1), 0.0)
