"""The observer alone: it must be fed the command actually sent (CONTROL.md care 4)."""

from __future__ import annotations

import numpy as np
import pytest

from hexdob_gcs.control.dob import AccelDOB
from hexdob_gcs.control.nominal import pid_attitude_loop
from hexdob_gcs.control.qfilter import QFilterSpec

DT = 0.01
LIMIT = 6.9  # m/s², what the tilt limit lets through


def _loop(feed_sent: bool, method: str = "tustin", d: float = 10.0, seconds: float = 5.0) -> np.ndarray:
    """Perfect inner loop (a = sent + d) with a clamp; returns the d̂ history (x axis)."""
    dob = AccelDOB(pid_attitude_loop(0.0282, 8.46, 28.2, 0.846), QFilterSpec(0.1), DT, method)
    sent_prev = np.zeros(2)
    u_prev = np.zeros(2)
    hist = []
    for _ in range(int(seconds / DT)):
        a = sent_prev + np.array([d, 0.0])
        d_hat = dob.update(a, sent_prev if feed_sent else u_prev)
        u = -d_hat  # u_r = 0: cancel the disturbance
        sent = np.clip(u, -LIMIT, LIMIT)
        sent_prev, u_prev = sent, u
        hist.append(d_hat[0])
    return np.array(hist)


@pytest.mark.parametrize("method", ["tustin", "zoh"])
def test_fed_the_sent_command_d_hat_is_the_disturbance_even_when_saturated(method: str) -> None:
    h = _loop(feed_sent=True, method=method)
    assert h[-1] == pytest.approx(10.0, rel=1e-3)
    assert np.max(np.abs(h)) <= 10.0 * 1.1


def test_fed_the_unclamped_command_d_hat_winds_up() -> None:
    h = _loop(feed_sent=False)
    assert abs(h[-1]) > 30.0  # grows without bound while saturated: the failure care 4 avoids


def test_reset_and_freeze() -> None:
    dob = AccelDOB(pid_attitude_loop(0.0282, 8.46, 28.2, 0.846), QFilterSpec(0.1), DT)
    for _ in range(200):
        dob.update(np.array([1.0, -1.0]), np.zeros(2))
    np.testing.assert_allclose(dob.d_hat, [1.0, -1.0], rtol=1e-3)
    dob.frozen = True
    np.testing.assert_allclose(dob.update(np.array([9.0, 9.0]), np.zeros(2)), [1.0, -1.0], rtol=1e-3)
    dob.reset()
    assert np.all(dob.d_hat == 0.0)
