"""Per-axis closed loop of the real Controller on a plant where wind is a force.

The plant is Λn·e^(−s·0.1) then ẍ = a with the disturbance added at the acceleration
(CONTROL.md care 3), the thesis's sum-of-sines disturbance (−5 … 2.5 m/s²).
"""

from __future__ import annotations

import numpy as np
import pytest

from hexdob_gcs.config import ControllerConfig, VehicleConfig
from hexdob_gcs.control.axis_sim import AxisSimResult, simulate_axis, thesis_sines
from hexdob_gcs.control.lti import DiscreteFilter
from hexdob_gcs.named_controllers import make_controller

DT = 0.01


def _run(name: str, disturbance=thesis_sines, **kw: object) -> tuple[AxisSimResult, float]:
    ctl = make_controller(name, VehicleConfig(), ControllerConfig(), DT)
    return simulate_axis(ctl, disturbance, **kw), ctl.q_tau_s  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def rms_figures() -> dict[str, float]:
    out = {}
    for name in ("pid", "dob-thesis", "dob"):
        r, _ = _run(name, duration_s=60.0)
        out[name] = r.rms_m
    print(f"\nper-axis RMS (m): no DOB {out['pid']:.3f}, tau=0.25 s {out['dob-thesis']:.3f}, "
          f"recommended tau {out['dob']:.3f}")
    return out


def test_sum_of_sines_spans_the_thesis_range() -> None:
    d = np.array([thesis_sines(t) for t in np.arange(0.0, 100.0, 0.01)])
    assert d.min() == pytest.approx(-5.0, abs=1e-9) and d.max() == pytest.approx(2.5, abs=1e-9)
    assert thesis_sines(50.0) == pytest.approx(-5.0) and thesis_sines(0.0) == pytest.approx(2.5)


def test_dob_cuts_rms_error_at_least_twice_and_more_at_recommended_tau(
        rms_figures: dict[str, float]) -> None:
    assert rms_figures["pid"] >= 2.0 * rms_figures["dob-thesis"]
    assert rms_figures["dob"] < rms_figures["dob-thesis"]
    assert rms_figures["pid"] >= 4.0 * rms_figures["dob"]


@pytest.mark.parametrize("name", ["dob-thesis", "dob"])
def test_step_disturbance_is_estimated_within_ten_percent_after_five_tau(name: str) -> None:
    step, t0 = 2.0, 1.0
    r, tau = _run(name, lambda t: 0.0 if t < t0 else step, duration_s=t0 + 15 * tau_of(name))
    k5 = int(round((t0 + 5 * tau) / DT))
    assert abs(r.d_hat_m_s2[k5] - step) <= 0.1 * step
    k10 = int(round((t0 + 10 * tau) / DT))
    assert np.all(np.abs(r.d_hat_m_s2[k10:] - step) <= 0.1 * step)


def tau_of(name: str) -> float:
    return 0.25 if name == "dob-thesis" else ControllerConfig().effective_q_tau_s()


def test_noise_only_keeps_d_hat_within_the_noise_bound() -> None:
    sigma = 0.3  # m/s² white accelerometer noise per sample
    ctl = make_controller("dob", VehicleConfig(), ControllerConfig(), DT)
    f = DiscreteFilter(ctl._dob._f_accel.model, channels=1)
    h = np.array([f.step(np.array([1.0 if i == 0 else 0.0]))[0] for i in range(3000)])
    bound = sigma * float(np.sqrt(np.sum(h * h)))  # open-loop std of Q·Λn⁻¹·noise
    r = simulate_axis(ctl, lambda t: 0.0, duration_s=30.0, accel_noise_std_m_s2=sigma, seed=7)
    dh = r.d_hat_m_s2[200:]
    assert float(np.sqrt(np.mean(dh**2))) <= 2.0 * bound
    assert float(np.max(np.abs(dh))) <= 6.0 * bound
    assert r.rms_m < 0.05


def test_saturated_for_seconds_d_hat_stays_bounded_and_recovers() -> None:
    def dist(t: float) -> float:
        return 8.0 if 2.0 <= t < 5.0 else 1.0  # 8 m/s² > 35° tilt capacity (6.9 m/s²)

    r, _ = _run("dob", dist, duration_s=30.0)
    sat = np.nonzero(r.tilt_saturated)[0] * DT
    assert sat.size and sat.max() - sat.min() >= 2.5  # saturated for seconds
    assert np.max(np.abs(r.d_hat_m_s2)) <= 1.1 * 8.0  # no wind-up of the estimate
    tail = r.t_s >= 22.0
    assert np.max(np.abs(r.d_hat_m_s2[tail] - 1.0)) < 0.05
    assert np.max(np.abs(r.x_m[tail])) < 0.5


@pytest.mark.parametrize("variant", [{"discretization": "zoh"},
                                     {"nominal_model": "lag", "lag_time_constant_s": 0.05}])
def test_zoh_and_lag_model_variants_also_reject_the_disturbance(
        variant: dict[str, object], rms_figures: dict[str, float]) -> None:
    import dataclasses

    from hexdob_gcs.control.nominal import pid_attitude_loop

    ctrl = dataclasses.replace(ControllerConfig(), **variant)
    ctl = make_controller("dob", VehicleConfig(), ctrl, DT)
    plant = pid_attitude_loop(0.0282, 8.46, 28.2, 0.846).tf  # the real loop stays eq. 2.18
    r = simulate_axis(ctl, thesis_sines, duration_s=60.0, plant_inner=plant)
    assert r.rms_m * 4.0 <= rms_figures["pid"]
