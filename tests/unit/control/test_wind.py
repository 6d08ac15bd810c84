"""The wind estimator (hexdob_gcs.control.wind) on synthetic d̂ and velocity from a known
drag and wind: it converges, its uncertainty shrinks, bad input never raises."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexdob_gcs.control.wind import (
    DragModel,
    WindEstimator,
    _lag,
    angle_diff_deg,
    fit_drag,
    from_direction_deg,
)

TRUE = DragModel(0.098, 0.0153)  # the bundled SITL's airframe: k_r·g and ½ρ·CdA/m
DT = 0.01


def _flight(wind_fn, seconds: float = 60.0, seed: int = 1, circle: tuple[float, float] = (10.0, 28.0)):
    """d̂ (lagged like the DOB's, with noise) and velocity: hover, a 1 m circle, hover."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, DT)
    w = np.array([wind_fn(x) for x in t])
    v = np.zeros((len(t), 2))
    om = 2 * math.pi / 6.0
    m = (t > circle[0]) & (t < circle[1])
    v[m, 0] = om * np.cos(om * (t[m] - circle[0]))
    v[m, 1] = om * np.sin(om * (t[m] - circle[0]))
    d = np.array([TRUE.accel(r) for r in w - v])
    return t, w, v, _lag(d, DT, 0.1) + rng.normal(0.0, 0.03, d.shape)


def _run(est: WindEstimator, t, v, d):
    out = []
    for i in range(len(t)):
        est.update(DT, d[i], v[i], t[i])
        out.append(est.estimate())
    return out


def test_direction_convention_is_meteorological_from() -> None:
    assert from_direction_deg(-5.0, 0.0) == pytest.approx(0.0)  # air moving south: from the north
    assert from_direction_deg(0.0, -3.0) == pytest.approx(90.0)
    assert from_direction_deg(5.0, 0.0) == pytest.approx(180.0)
    assert angle_diff_deg(359.0, 1.0) == pytest.approx(-2.0)


def test_drag_model_inverts() -> None:
    for s in (0.0, 0.5, 5.0, 12.0):
        assert TRUE.airspeed(TRUE.secant_per_s(s) * s) == pytest.approx(s, abs=1e-12)
    assert DragModel(0.2).airspeed(1.0) == pytest.approx(5.0)
    assert math.isnan(DragModel(0.0, 0.0).airspeed(1.0))  # no drag: no airspeed, no division by zero


def test_steady_wind_converges_and_uncertainty_shrinks() -> None:
    t, w, v, d = _flight(lambda x: (-5.0, 0.0))
    est = WindEstimator(dhat_lag_tau_s=0.1)
    out = _run(est, t, v, d)
    before, after = out[int(9.0 / DT)], out[-1]
    assert after.speed_sigma_m_s < 0.5 * before.speed_sigma_m_s
    sp = np.array([o.speed_m_s for o in out[int(30 / DT):]])
    assert np.sqrt(np.mean((sp - 5.0) ** 2)) < 0.25
    assert abs(angle_diff_deg(after.from_deg, 0.0)) < 3.0
    assert after.drag.secant_per_s(5.0) == pytest.approx(TRUE.secant_per_s(5.0), rel=0.1)
    assert after.excited and not before.excited


def test_hover_never_divides_by_zero_and_bad_input_is_ignored() -> None:
    est = WindEstimator()
    assert math.isnan(est.estimate().speed_m_s)  # nothing yet
    for _ in range(500):  # calm hover: d̂ = 0, v = 0
        assert est.update(DT, (0.0, 0.0), (0.0, 0.0))
    e = est.estimate()
    assert math.isfinite(e.speed_m_s) and e.speed_m_s < 0.5
    assert math.isfinite(e.speed_sigma_m_s)
    for bad in [(math.nan, 0.0), (math.inf, 1.0), ("x", 1), (1e9, 0.0), ()]:
        assert est.update(DT, bad, (0.0, 0.0)) is False  # type: ignore[arg-type]
    assert est.update(0.0, (0.1, 0.0), (0.0, 0.0)) is False
    assert est.update(-1.0, (0.1, 0.0), (0.0, 0.0)) is False
    assert est.update(math.nan, (0.1, 0.0), (0.0, 0.0)) is False
    assert est.update(DT, (0.1, 0.0), (math.nan, 0.0)) is False
    assert est.update(DT, (0.1, 0.0), (0.0, 0.0), u_sent_ne_m_s2=(math.nan, 0.0))
    assert np.all(np.isfinite(est._x)) and np.all(np.isfinite(est._p))


def test_drag_is_not_learnt_while_hovering() -> None:
    """Hovering, a change of d̂ is a change of wind: the drag stays as given."""
    est = WindEstimator(prior=DragModel(0.15, 0.01))
    for i in range(3000):
        s = 5.0 + 3.0 * math.sin(2 * math.pi * i * DT / 8.0)
        est.update(DT, TRUE.accel((-s, 0.0)), (0.0, 0.0))
    assert est.drag() == DragModel(0.15, 0.01)


def test_known_drag_tracks_a_swinging_wind() -> None:
    t, w, v, d = _flight(lambda x: (-5.0 - 3.0 * math.sin(2 * math.pi * x / 8.0), 0.0))
    est = WindEstimator(dhat_lag_tau_s=0.1)
    est.set_drag(TRUE)
    out = _run(est, t, v, d)
    m = t > 30.0
    sp = np.array([o.speed_m_s for o in out])[m]
    assert np.sqrt(np.mean((sp - np.hypot(w[m, 0], w[m, 1])) ** 2)) < 0.4


def test_unmodelled_delay_term_is_taken_off() -> None:
    """d̂ = d + Q·(u(t − T) − u(t)): with u given, the estimate sees d only."""
    est = WindEstimator(dhat_lag_tau_s=0.0)
    est.set_unmodelled_delay(0.1)
    est.set_drag(TRUE, (1e-4, 1e-5))
    d = TRUE.accel((-5.0, 0.0))
    for i in range(3000):
        u = (0.0, math.sin(2 * math.pi * i * DT / 4.0))
        u_then = (0.0, math.sin(2 * math.pi * (i * DT - 0.1) / 4.0))
        est.update(DT, (d[0] + u_then[0] - u[0], d[1] + u_then[1] - u[1]), (0.0, 0.0), u_sent_ne_m_s2=u)
    e = est.estimate()
    assert e.speed_m_s == pytest.approx(5.0, abs=0.05)
    assert abs(angle_diff_deg(e.from_deg, 0.0)) < 1.0


def test_batch_fit_recovers_the_drag() -> None:
    t, w, v, d = _flight(lambda x: (-5.0, 0.0), seconds=30.0)
    m = (t > 10.0) & (t < 28.0)
    fit = fit_drag(d[m], v[m], dt_s=DT, dhat_lag_tau_s=0.1)
    assert fit.ok, fit.reason
    assert fit.wind_ne_m_s == pytest.approx((-5.0, 0.0), abs=0.1)
    assert fit.drag.secant_per_s(5.0) == pytest.approx(TRUE.secant_per_s(5.0), rel=0.05)
    # hovering alone cannot separate drag from wind: said, not guessed
    hover = fit_drag(d[t < 9.0], v[t < 9.0], dt_s=DT)
    assert not hover.ok
    assert not fit_drag([[math.nan, 0.0]] * 5, [[0.0, 0.0]] * 5, dt_s=DT).ok
