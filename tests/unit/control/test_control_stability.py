"""‖Δ·Q‖∞, τ bounds and Bode data: CONTROL.md's table, closed forms, cross-checks."""

from __future__ import annotations

import control
import numpy as np
import pytest

from hexdob_gcs.control.nominal import pid_attitude_loop
from hexdob_gcs.control.stability import (
    bode_data,
    delay_delta,
    hinf_delay,
    hinf_delay_full_loop,
    hinf_freq_data,
    outer_loop_tf,
    tau_min_delay,
    tau_min_freq_data,
    tau_recommended_delay,
)

# CONTROL.md, "The stability bound is far looser than the thesis states".
TABLE = {
    0.05: (0.59, 0.48, 0.25, 0.10),
    0.10: (1.03, 0.88, 0.48, 0.20),
    0.20: (1.52, 1.37, 0.88, 0.39),
}
TAUS = (0.04, 0.05, 0.10, 0.25)


@pytest.mark.parametrize("delay_s", sorted(TABLE))
def test_reproduces_control_md_table_within_one_percent(delay_s: float) -> None:
    for tau, expected in zip(TAUS, TABLE[delay_s], strict=True):
        got = hinf_delay(delay_s, tau)
        # The table is printed to 2 decimals: within 1 % or the rounding half-step.
        assert abs(got - expected) <= max(0.01 * expected, 0.005 + 1e-9), (delay_s, tau, got)


def test_norm_matches_brute_force_with_python_control_q() -> None:
    w = np.linspace(0.01, 400.0, 400001)
    for delay_s, tau in ((0.1, 0.04), (0.1, 0.25), (0.2, 0.1)):
        q = control.tf([1.0], [tau**2, 2 * tau, 1.0])
        brute = float(np.max(np.abs(delay_delta(w, delay_s) * q(1j * w))))
        assert hinf_delay(delay_s, tau) == pytest.approx(brute, rel=1e-4)


def test_norm_depends_on_ratio_only_and_falls_with_tau() -> None:
    assert hinf_delay(0.1, 0.05) == pytest.approx(hinf_delay(0.2, 0.1), rel=1e-6)
    norms = [hinf_delay(0.1, t) for t in np.linspace(0.02, 0.5, 25)]
    assert all(a > b for a, b in zip(norms, norms[1:], strict=False))


def test_tau_min_and_recommended() -> None:
    tmin = tau_min_delay(0.1)
    assert tmin == pytest.approx(0.041, abs=0.0015)  # CONTROL.md: crosses 1 at τ ≈ 0.041 s
    assert hinf_delay(0.1, tmin) < 1.0 < hinf_delay(0.1, tmin * 0.99)
    rec = tau_recommended_delay(0.1, margin=0.5)
    assert hinf_delay(0.1, rec) <= 0.5 < hinf_delay(0.1, rec - 0.002)
    assert tau_min_delay(0.0) == 0.0
    with pytest.raises(ValueError, match="margin"):
        tau_recommended_delay(0.1, margin=1.5)


def test_frequency_data_delta_agrees_with_closed_form() -> None:
    w = np.logspace(-2, 3, 20000)
    d = delay_delta(w, 0.1)
    assert hinf_freq_data(w, d, 0.1) == pytest.approx(hinf_delay(0.1, 0.1), rel=1e-3)
    assert tau_min_freq_data(w, d) == pytest.approx(tau_min_delay(0.1), rel=1e-3)
    # A Δ measured as magnitudes only works the same (only |Δ| matters).
    assert hinf_freq_data(w, np.abs(d), 0.05) == pytest.approx(hinf_freq_data(w, d, 0.05))
    with pytest.raises(ValueError, match="finite"):
        hinf_freq_data([1.0, 2.0], [0.1, float("nan")], 0.1)


def test_bode_data_crossing_matches_norm() -> None:
    b = bode_data(0.1, [0.04, 0.25])
    # Q(τ=0.04) pokes above Δ⁻¹ (norm > 1), Q(τ=0.25) stays below everywhere.
    assert np.any(b.q_db[0.04] > b.delta_inv_db)
    assert np.all(b.q_db[0.25] < b.delta_inv_db)
    assert b.q_db[0.25][0] == pytest.approx(-10 * np.log10(1 + (0.25 * 0.1) ** 2) * 2, rel=1e-6)


def test_full_loop_reduces_to_q_without_outer_loop_and_is_tighter_with_it() -> None:
    nom = pid_attitude_loop(0.0282, 8.46, 28.2, 0.846).tf
    zero = outer_loop_tf(0.0, 0.0, 0.0, 0.0, 5.0)
    assert hinf_delay_full_loop(0.1, 0.1, nom, zero) == pytest.approx(hinf_delay(0.1, 0.1), rel=1e-4)
    px4 = outer_loop_tf(0.95, 1.8, 0.4, 0.2, 5.0)
    for tau in (0.05, 0.1, 0.25):
        assert hinf_delay_full_loop(0.1, tau, nom, px4) > hinf_delay(0.1, tau)


def test_full_loop_with_a_modelled_delay_matches_the_loop_equations() -> None:
    """T = (Q·e^(−sTm) + P·O)/(1 + P·O), P = Λn·e^(−sTm), against the loop solved directly."""
    from hexdob_gcs.control.nominal import first_order_lag
    from hexdob_gcs.control.qfilter import q_tf
    from hexdob_gcs.control.stability import tau_min_full_loop

    lam = first_order_lag(0.15).tf
    outer = outer_loop_tf(0.95, 1.8, 0.4, 0.2, 5.0)
    tm, tau, td = 0.1, 0.05, 0.02
    w = np.logspace(-1, 2.5, 300)
    s_ = 1j * w
    lam_w, out_w, q_w = lam.freqresp(w), outer.freqresp(w), q_tf(tau).freqresp(w)
    e_w = np.exp(-s_ * tm)
    t_direct = np.empty(w.size, dtype=complex)
    for k in range(w.size):
        # unknowns [a, u, d̂, u_r]; the perturbation's output p enters at a (p = 1):
        # a = Λn·E·u + p,  d̂ = Q/Λn·a − Q·E·u,  u = u_r − d̂,  u_r = −O·a.  T = −Λn·E·u.
        m = np.array([[1.0, -lam_w[k] * e_w[k], 0.0, 0.0],
                      [-q_w[k] / lam_w[k], q_w[k] * e_w[k], 1.0, 0.0],
                      [0.0, 1.0, 1.0, -1.0],
                      [out_w[k], 0.0, 0.0, 1.0]], dtype=complex)
        a, u, _, _ = np.linalg.solve(m, np.array([1.0, 0.0, 0.0, 0.0], dtype=complex))
        t_direct[k] = -lam_w[k] * e_w[k] * u
    direct = float(np.max(np.abs(delay_delta(w, td)) * np.abs(t_direct)))
    ours = hinf_delay_full_loop(td, tau, lam, outer, model_delay_s=tm)
    assert ours >= direct - 1e-9 and ours == pytest.approx(direct, rel=0.02)
    # Open outer loop: |Q·e^(−sTm)| = |Q|, the thesis test, whatever Tm.
    zero = outer_loop_tf(0.0, 0.0, 0.0, 0.0, 5.0)
    assert hinf_delay_full_loop(td, tau, lam, zero, model_delay_s=tm) == pytest.approx(
        hinf_delay(td, tau), rel=1e-4)
    # With Tm modelled the full-loop bound is about the small-gain bound of what is left.
    assert tau_min_full_loop(0.01, lam, outer, model_delay_s=0.1) == pytest.approx(
        tau_min_delay(0.01), rel=0.05)
