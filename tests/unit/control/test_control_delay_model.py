"""The modelled delay in the DOB's command path, and the run-time switches of the model.

The truth is a linear plant simulated finer than the control period (0.5 ms steps):
``a = Λp·e^(−s·Td)·u_sent + d`` with the command held over each control period, the delay
a whole number of fine steps (so a fraction of a control period), the disturbance a force
at the output (CONTROL.md care 3), then ``ẍ = a``. The controller under test never sees
how the plant is built.
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from collections.abc import Callable

import numpy as np
import pytest
from scipy import signal

from hexdob_gcs.control.axis_sim import simulate_axis
from hexdob_gcs.control.controller import Controller, ControlLimits, DobSpec
from hexdob_gcs.control.dob import AccelDOB
from hexdob_gcs.control.lti import DiscreteFilter, FractionalDelay, TransferFunction, discretize
from hexdob_gcs.control.nominal import (
    NominalModel,
    first_order_lag,
    pid_attitude_loop,
    second_order,
)
from hexdob_gcs.control.position import CascadeGains
from hexdob_gcs.control.qfilter import QFilterSpec
from hexdob_gcs.control.stability import TauBelowBound, tau_min_delay
from hexdob_gcs.types import Setpoint, VehicleState

FINE_S = 0.0005
HOVER = 3.99 / 10.8
THESIS = pid_attitude_loop(0.0282, 8.46, 28.2, 0.846)


class FinePlant:
    """``Λp·e^(−s·Td)`` then ``ẍ = a`` with the disturbance at the acceleration, 0.5 ms steps."""

    def __init__(self, inner: TransferFunction, delay_s: float) -> None:
        a, b, c, d = signal.tf2ss(inner.num, inner.den)
        ad, bd, _, _, _ = signal.cont2discrete((a, b, c, d), FINE_S, method="zoh")
        self._ad, self._bd = ad, bd[:, 0]
        self._c, self._d = c[0], float(d[0, 0])
        self._xi = np.zeros(a.shape[0])
        n = int(round(delay_s / FINE_S))
        assert abs(n * FINE_S - delay_s) < 1e-12, "delay must be whole fine steps"
        self._line: deque[float] = deque([0.0] * n)
        self.x_m = 0.0
        self.v_m_s = 0.0
        self._u_del = 0.0

    def inner_accel(self) -> float:
        return float(self._c @ self._xi) + self._d * self._u_del

    def advance(self, u: float, d: float, period_s: float) -> None:
        """Hold ``u`` for ``period_s`` (whole fine steps) with disturbance ``d``."""
        for _ in range(int(round(period_s / FINE_S))):
            self._line.append(u)
            self._u_del = self._line.popleft()
            a = float(self._c @ self._xi) + self._d * self._u_del + d
            self._xi = self._ad @ self._xi + self._bd * self._u_del
            self.v_m_s += a * FINE_S
            self.x_m += self.v_m_s * FINE_S


def _dob_loop(dob: AccelDOB, plant: FinePlant, d: Callable[[float], float], seconds: float,
              dt: float) -> np.ndarray:
    """The observer alone cancelling the disturbance: ``u = −d̂`` (no position loop)."""
    u = 0.0
    hist = []
    for k in range(int(round(seconds / dt))):
        t = k * dt
        a = plant.inner_accel() + d(t)
        dh = dob.update(np.array([a]), np.array([u]))[0]
        u = -dh
        hist.append(dh)
        plant.advance(u, d(t), dt)
        if not math.isfinite(dh) or abs(dh) > 1e6:
            break
    return np.array(hist)


# -- the delay line -------------------------------------------------------------------
def test_fractional_delay_is_a_shift_plus_linear_interpolation() -> None:
    ramp = np.arange(40, dtype=float)
    for delay_s, dt, want in ((0.03, 0.01, 3.0), (0.035, 0.01, 3.5), (0.0125, 0.005, 2.5)):
        line = FractionalDelay(delay_s, dt, channels=1)
        ys = np.array([line.step(np.array([r]))[0] for r in ramp])
        np.testing.assert_allclose(ys[10:], ramp[10:] - want, atol=1e-12)  # exact on a ramp
        assert line.samples == pytest.approx(want)
    zero = FractionalDelay(0.0, 0.01, channels=2)
    u = np.array([0.1 + 1e-17, -3.3])
    assert np.array_equal(zero.step(u), u)  # no delay: the input itself, bit for bit
    line = FractionalDelay(0.02, 0.01, channels=2)
    line.reset(np.array([1.0, -2.0]))
    np.testing.assert_array_equal(line.step(np.array([5.0, 5.0])), [1.0, -2.0])


def test_fractional_delay_resampled_keeps_the_real_history() -> None:
    line = FractionalDelay(0.0, 0.01, channels=1, history_s=1.0)
    for k in range(100):
        line.step(np.array([0.01 * k]))  # u(t) = t
    longer = line.resampled(0.105, 0.01)  # switched on later: starts from the real history
    assert longer.step(np.array([1.0]))[0] == pytest.approx(1.0 - 0.105, abs=1e-12)
    slower = line.resampled(0.1, 0.02)  # another period, same history
    assert slower.step(np.array([1.01]))[0] == pytest.approx(1.01 - 0.1, abs=1e-12)
    with pytest.raises(ValueError, match="delay_s"):
        FractionalDelay(-0.01, 0.01)
    with pytest.raises(ValueError, match="dt_s"):
        FractionalDelay(0.1, float("nan"))


# -- the observer with a modelled delay -----------------------------------------------
def test_zero_model_delay_is_todays_observer_bit_for_bit() -> None:
    q = QFilterSpec(0.096)
    rng = np.random.default_rng(5)
    a_in, u_in = rng.normal(0, 2, (500, 2)), rng.normal(0, 2, (500, 2))
    for method in ("tustin", "zoh"):
        dob = AccelDOB(THESIS, q, 0.01, method, model_delay_s=0.0)
        fa = DiscreteFilter(discretize(q.tf() * THESIS.tf.inverse(), 0.01, method))
        fq = DiscreteFilter(discretize(q.tf(), 0.01, method))
        for a, u in zip(a_in, u_in, strict=True):
            want = fa.step(a) - fq.step(u)  # d̂ = Q·Λn⁻¹·a − Q·u, the thesis form
            assert np.array_equal(dob.update(a, u), want)


@pytest.mark.parametrize("nominal", [first_order_lag(0.15), second_order(9.0, 0.7)],
                         ids=["lag", "second-order"])
def test_with_the_delay_modelled_d_hat_converges_at_a_tau_below_the_thesis_bound(
        nominal: NominalModel) -> None:
    """Td = 0.105 s (10.5 periods). The thesis-form bound is τ_min(0.105) ≈ 0.044 s; at
    τ = 0.03 s the observer that models the delay holds, the one that does not diverges."""
    td, dt, tau, step = 0.105, 0.01, 0.03, 2.0
    assert tau < tau_min_delay(td)

    def dist(t: float) -> float:
        return 0.0 if t < 0.5 else step

    modelled = _dob_loop(AccelDOB(nominal, QFilterSpec(tau), dt, "tustin", 1, model_delay_s=td),
                         FinePlant(nominal.tf, td), dist, 4.0, dt)
    # A step of force at the output kicks Q·Λn⁻¹ (it differentiates what Λn smooths), then
    # the estimate settles on the step and stays: stable, and converged.
    assert np.all(np.abs(modelled[int(1.5 / dt):] - step) <= 0.005 * step), "d̂ did not converge"
    assert abs(modelled[-1] - step) < 1e-6
    assert np.max(np.abs(modelled)) < 15.0 * step
    today = _dob_loop(AccelDOB(nominal, QFilterSpec(tau), dt, "tustin", 1), FinePlant(nominal.tf, td),
                      dist, 6.0, dt)
    swing = [float(np.max(np.abs(today[i * 100:(i + 1) * 100] - step))) for i in range(6)]
    assert swing[5] > 2.5 * swing[2] and swing[5] > 20 * step, f"Td_model = 0 should diverge: {swing}"
    # Today's observer above its bound: converges, as it always did.
    safe = _dob_loop(AccelDOB(nominal, QFilterSpec(0.1), dt, "tustin", 1), FinePlant(nominal.tf, td), dist,
                     6.0, dt)
    assert np.all(np.abs(safe[int(4.0 / dt):] - step) <= 0.02 * step)


def _controller(nominal: NominalModel, tau: float, model_delay_s: float = 0.0,
                analysis_delay_s: float = 0.1, dt: float = 0.01, **kw: object) -> Controller:
    dob = DobSpec(nominal, QFilterSpec(tau), model_delay_s=model_delay_s,
                  analysis_delay_s=analysis_delay_s)
    return Controller("dob", CascadeGains(), dob, ControlLimits(HOVER), dt, has_dob=True, **kw)  # type: ignore[arg-type]


def _fly(ctl: Controller, plant: FinePlant, d: Callable[[float], float], t0: float, t1: float,
         on_step: Callable[[float, Controller], None] | None = None
         ) -> dict[str, np.ndarray]:
    """Hold north = 0 from ``t0`` to ``t1`` with the controller on the fine plant."""
    out: dict[str, list[float]] = {"t": [], "x": [], "d": [], "dh": [], "u": []}
    t = t0
    while t < t1 - 1e-9:
        if on_step is not None:
            on_step(t, ctl)
        dt = ctl.dt_s
        a = plant.inner_accel() + d(t)
        state = VehicleState(t, (plant.x_m, 0.0, -10.0), (plant.v_m_s, 0.0, 0.0),
                             (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (a, 0.0, 0.0))
        _, diag = ctl.update(dt, state, Setpoint((0.0, 0.0, -10.0)))
        for key, v in (("t", t), ("x", plant.x_m), ("d", d(t)), ("dh", diag.d_hat_m_s2[0]),
                       ("u", diag.u_m_s2[0])):
            out[key].append(v)
        plant.advance(diag.u_m_s2[0], d(t), dt)
        t += dt
    return {k: np.array(v) for k, v in out.items()}


def test_controller_with_the_delay_modelled_holds_position_at_a_small_tau() -> None:
    """The whole controller, outer loop closed: Td modelled (0.1 s), unmodelled Td 0.01 s,
    τ = 0.03 s (below the thesis-form bound 0.042 s for the full 0.1 s)."""
    lag = first_order_lag(0.15)
    ctl = _controller(lag, 0.03, model_delay_s=0.1, analysis_delay_s=0.01)
    assert ctl.model_delay_s == 0.1 and ctl.tau_min_s < 0.03 < tau_min_delay(0.1)
    r = _fly(ctl, FinePlant(lag.tf, 0.1), lambda t: 0.0 if t < 1.0 else 2.0, 0.0, 15.0)
    tail = r["t"] >= 10.0
    assert np.max(np.abs(r["dh"][tail] - 2.0)) < 0.02
    assert np.max(np.abs(r["x"][tail])) < 0.01
    assert np.max(np.abs(r["x"])) < 0.2
    # The same τ without the delay modelled: the small-gain bound was right to refuse it.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        today = _controller(lag, 0.03, q_tau_override=True)
    r0 = _fly(today, FinePlant(lag.tf, 0.1), lambda t: 0.0 if t < 1.0 else 2.0, 0.0, 15.0)
    swing = float(np.max(np.abs(r0["x"][r0["t"] >= 10.0])))
    assert swing > 10.0 * float(np.max(np.abs(r["x"][tail]))), "expected a sustained oscillation"
    assert np.max(np.abs(r0["dh"][r0["t"] >= 10.0] - 2.0)) > 1.0


# -- run-time switches ----------------------------------------------------------------
def test_set_model_mid_flight_is_bumpless_and_the_new_model_is_used() -> None:
    """Start with the thesis model (eq. 2.18, no delay modelled, τ recommended for Td =
    0.1 s); the real loop is a 0.15 s lag with 0.1 s delay. At 20 s switch in the fitted
    model (lag, Td modelled, τ = 0.03 s for an unmodelled 0.01 s)."""
    lag = first_order_lag(0.15)
    ctl = _controller(THESIS, 0.096)
    switched: list[float] = []

    def switch(t: float, c: Controller) -> None:
        if abs(t - 20.0) < 1e-9:
            c.set_model(lag, 0.1, 0.03, analysis_delay_s=0.01)
            switched.append(t)

    def wind(t: float) -> float:
        return 1.0 + 1.5 * math.sin(2 * math.pi * 0.3 * t) + 0.5 * math.sin(2 * math.pi * 0.9 * t)

    r = _fly(ctl, FinePlant(lag.tf, 0.1), wind, 0.0, 40.0, on_step=switch)
    assert switched == [pytest.approx(20.0)]
    k = int(np.argmin(np.abs(r["t"] - 20.0)))
    du = np.abs(np.diff(r["u"]))
    typical = float(np.max(du[k - 100:k - 1]))  # per-period change in the second before
    assert du[k - 1] <= 1.5 * typical + 1e-3, f"command jumped {du[k - 1]:.4f} m/s² at the switch"
    assert float(np.max(du[k - 1:k + 20])) <= 2.0 * typical + 0.02
    assert abs(r["dh"][k] - r["dh"][k - 1]) <= 1.5 * float(np.max(np.abs(np.diff(r["dh"][k - 100:k - 1])))) + 1e-3
    # The new model is the one flying: getters, and a better estimate and hold.
    assert ctl.nominal == lag and ctl.model_delay_s == 0.1 and ctl.q_tau_s == 0.03
    assert ctl.analysis_delay_s == 0.01 and ctl.tau_min_s == pytest.approx(tau_min_delay(0.01))
    before = (r["t"] >= 10.0) & (r["t"] < 20.0)
    after = r["t"] >= 30.0
    err_before = float(np.sqrt(np.mean((r["dh"] - r["d"])[before] ** 2)))
    err_after = float(np.sqrt(np.mean((r["dh"] - r["d"])[after] ** 2)))
    rms_before = float(np.sqrt(np.mean(r["x"][before] ** 2)))
    rms_after = float(np.sqrt(np.mean(r["x"][after] ** 2)))
    assert err_after < 0.5 * err_before, (err_before, err_after)
    # The hold itself is bound by the 0.1 s delay the correction arrives late by (the
    # oracle's limit too), so it can only improve a little.
    assert rms_after < rms_before, (rms_before, rms_after)


def test_set_model_checks_everything_before_it_changes_anything() -> None:
    ctl = _controller(THESIS, 0.096)
    nominal, tau, delay = ctl.nominal, ctl.q_tau_s, ctl.model_delay_s
    with pytest.raises(TauBelowBound) as exc:
        ctl.set_model(first_order_lag(0.15), 0.1, 0.03)  # bound for the kept Td = 0.1 s
    assert exc.value.bound_s == pytest.approx(tau_min_delay(0.1)) and exc.value.delay_s == 0.1
    with pytest.raises(TauBelowBound):
        ctl.set_model(first_order_lag(0.15), 0.1, 0.06, analysis_delay_s=0.2)
    third = NominalModel(TransferFunction.of([1.0], [1.0, 3.0, 3.0, 1.0]), "custom")
    with pytest.raises(ValueError, match="improper"):
        ctl.set_model(third, 0.1, 0.1)  # relative degree 3 > Q's 2
    with pytest.raises(ValueError, match="model_delay_s"):
        ctl.set_model(first_order_lag(0.15), -0.1, 0.1)
    with pytest.raises(ValueError, match="control period"):
        ctl.set_model(first_order_lag(0.15), 0.1, 0.005, analysis_delay_s=0.0)
    assert (ctl.nominal, ctl.q_tau_s, ctl.model_delay_s) == (nominal, tau, delay)
    assert ctl.analysis_delay_s == 0.1
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        ctl.set_model(first_order_lag(0.15), 0.1, 0.03, override=True)
    assert any("override accepted" in str(w.message) for w in seen)
    assert ctl.q_tau_s == 0.03 and ctl.nominal.kind == "lag"


def test_set_period_re_discretises_bumplessly() -> None:
    """Steady hold in a constant pull at 100 Hz, then the loop runs at 50 Hz."""
    so = second_order(9.0, 0.7)
    ctl = _controller(so, 0.08, model_delay_s=0.05, analysis_delay_s=0.05)
    plant = FinePlant(so.tf, 0.05)
    periods: list[float] = []

    def slow_down(t: float, c: Controller) -> None:
        if abs(t - 10.0) < 1e-9:
            c.set_period(0.02)
        periods.append(c.dt_s)

    r = _fly(ctl, plant, lambda t: 2.0 if t < 14.0 else -1.0, 0.0, 24.0, on_step=slow_down)
    assert periods[0] == 0.01 and periods[-1] == 0.02 and ctl.dt_s == 0.02
    assert ctl._dob._f_accel.model.dt_s == 0.02 and ctl._dob._line.samples == pytest.approx(2.5)
    k = int(np.argmin(np.abs(r["t"] - 10.0)))
    assert np.max(np.abs(np.diff(r["u"][k - 50:k + 50]))) < 0.01  # steady, no jump
    assert np.max(np.abs(r["dh"][k - 50:k + 50] - 2.0)) < 0.01
    tail = r["t"] >= 20.0  # and it still estimates at the new period
    assert np.max(np.abs(r["dh"][tail] + 1.0)) < 0.02
    assert np.max(np.abs(r["x"][tail])) < 0.02
    with pytest.raises(ValueError, match="shorter than the control period"):
        ctl.set_period(0.1)
    for bad in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="dt_s"):
            ctl.set_period(bad)
    assert ctl.dt_s == 0.02


def test_getters_and_new_observer() -> None:
    ctl = _controller(first_order_lag(0.2), 0.05, model_delay_s=0.08, analysis_delay_s=0.02)
    assert (ctl.dt_s, ctl.q_tau_s, ctl.model_delay_s, ctl.analysis_delay_s) == (0.01, 0.05, 0.08, 0.02)
    assert ctl.hover_thrust_norm == HOVER and ctl.tilt_max_deg == 35.0
    assert ctl.nominal.kind == "lag" and ctl.nominal.describe() == "lag time_constant_s=0.2"
    obs = ctl.new_observer()
    assert (obs.nominal, obs.tau_s, obs.model_delay_s, obs.dt_s) == (ctl.nominal, 0.05, 0.08, 0.01)
    assert np.all(obs.d_hat == 0.0)
    # the margin tau recommendations keep (an in-flight fit proposes tau for it)
    assert ctl.margin == 0.5
    assert _controller(first_order_lag(0.2), 0.05, model_delay_s=0.08, analysis_delay_s=0.02).margin == 0.5
    for bad in (0.0, 1.0, float("nan")):
        with pytest.raises(ValueError, match="margin must be in"):
            DobSpec(first_order_lag(0.2), QFilterSpec(0.05), margin=bad)
    assert DobSpec(first_order_lag(0.2), QFilterSpec(0.05), margin=0.7).margin == 0.7


def test_axis_sim_uses_the_controllers_own_model_by_default() -> None:
    """``simulate_axis`` builds its plant from ``controller.nominal`` (the thesis setting)."""
    ctl = _controller(second_order(12.0, 0.9), 0.1)
    r = simulate_axis(ctl, lambda t: 1.5, duration_s=8.0, delay_s=0.1)
    assert abs(r.d_hat_m_s2[-1] - 1.5) < 0.01 and abs(r.x_m[-1]) < 0.01
