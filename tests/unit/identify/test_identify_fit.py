"""Identification core on synthetic flights with known inner loops, noise and a position
loop closed around them (tests/unit/identify/synth.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal
from synth import fly, lag, pid_loop, second_order

from hexdob_gcs.control import identify as idf
from hexdob_gcs.control import robust
from hexdob_gcs.control.stability import tau_recommended_delay

NOISE = math.radians(0.2)  # attitude estimate noise, per sample


def _series(f):
    return [(f.t_cmd_s, f.cmd_rad, f.t_att_s, f.att_rad)]


@pytest.mark.parametrize(("num", "den", "delay"), [
    (*lag(0.24), 0.1037), (*second_order(12.0, 0.6), 0.05), (*pid_loop(0.0282, 8.46, 28.2, 0.846), 0.17)])
def test_delayed_zoh_filter_is_exact_for_held_input(num, den, delay) -> None:
    m, b, a = idf.delayed_zoh_filter(num, den, 0.01, delay)
    u = np.zeros(200)
    u[10:] = 1.0
    y = signal.lfilter(b, a, np.concatenate([np.zeros(m), u])[:200])
    tt = np.arange(0, 3, 1e-4)
    _, ys = signal.step((num, den), T=tt)
    ref = np.interp(np.arange(200) * 0.01 - 0.1 - delay, tt, ys, left=0.0)
    assert np.max(np.abs(y - ref)) < 1e-6


def test_lag_fit_inside_a_position_loop() -> None:
    rng = np.random.default_rng(3)
    f = fly(*lag(0.24), 0.10, rng=rng, noise_rad=NOISE)
    r = idf.identify_axis("roll", _series(f), rng, n_draws=60)
    assert r.selection.chosen == "lag", r.selection.reason
    m = r.chosen.model
    assert abs(m.delay_s - 0.10) < 0.010
    assert abs(m.params["T_s"] / 0.24 - 1) < 0.15
    assert abs(m.gain - 1) < 0.05
    iv = r.bootstraps["lag"].intervals
    assert iv["delay_s"].low < m.delay_s < iv["delay_s"].high
    assert r.excitation.count == 6


def test_second_order_fit_and_selection() -> None:
    rng = np.random.default_rng(4)
    f = fly(*second_order(9.0, 0.45), 0.06, rng=rng, noise_rad=NOISE)
    r = idf.identify_axis("pitch", _series(f), rng, n_draws=40)
    assert r.selection.chosen == "second-order", r.selection.reason
    m = r.chosen.model
    assert abs(m.delay_s - 0.06) < 0.010
    assert abs(m.params["omega_rad_s"] / 9.0 - 1) < 0.1
    assert abs(m.params["zeta"] / 0.45 - 1) < 0.15
    lagc = r.selection.candidate("lag")
    assert lagc.validation.nrmse > r.selection.candidate("second-order").validation.nrmse


def test_eq_2_18_model_delay_only_and_with_gain_scale() -> None:
    rng = np.random.default_rng(5)
    gains = idf.PidGains(0.0282, 8.46, 28.2, 0.846)
    # the true loop is 20 % "stiffer" than the configured gains
    f = fly(*pid_loop(0.0282 / 1.2, 8.46, 28.2, 0.846), 0.1, rng=rng, noise_rad=NOISE)
    data = idf.resample_many(_series(f))
    exc = idf.find_excitation(data)
    with_scale = idf.fit_model("pid", data, exc.windows, pid=gains, fit_gain_scale=True)
    assert abs(with_scale.model.delay_s - 0.1) < 0.005
    assert abs(with_scale.model.params["gain_scale"] / 1.2 - 1) < 0.05
    delay_only = idf.fit_model("pid", data, exc.windows, pid=gains, fit_gain_scale=False)
    assert delay_only.model.params == {}
    assert delay_only.rss > with_scale.rss
    sel = idf.select_model(data, exc, ("lag", "second-order", "pid"), pid=gains)
    assert sel.chosen == "pid", sel.reason


def test_frequency_response_matches_the_plant_on_the_coherent_band() -> None:
    rng = np.random.default_rng(6)
    f = fly(*lag(0.2), 0.08, rng=rng, noise_rad=NOISE, duration_s=60.0, exc_count=12)
    data = idf.resample_many(_series(f))
    frf = idf.frequency_response(data)
    lo, hi = frf.band_rad_s
    assert lo < 2 * math.pi * 0.5 and hi > 2 * math.pi * 1.5
    true = idf.Model("lag", {"T_s": 0.2}, 0.08)
    sel = (frf.omega_rad_s >= lo) & (frf.omega_rad_s <= min(hi, 2 * math.pi * 2.0))
    err = np.abs(frf.h[sel] / true.freqresp(frf.omega_rad_s[sel]) - 1)
    assert np.median(err) < 0.1


def test_robust_tau_is_the_pure_delay_bound_for_an_exact_nominal() -> None:
    point = idf.Model("lag", {"T_s": 0.2}, 0.1)
    res = robust.robust_taus(point, [], dt_s=0.01)
    # thesis form: Delta = e^(-s Td) - 1 exactly -> the closed-form recommendation
    assert res["thesis"]["point"].tau_recommended_s == pytest.approx(tau_recommended_delay(0.1), abs=1.5e-3)
    # delayed form with the exact delay: no uncertainty, the floor decides
    assert res["delayed"]["point"].hinf_at_recommended < 1e-9
    # a wider region needs a larger tau
    draws = [idf.Model("lag", {"T_s": 0.2}, 0.12)]
    wide = robust.robust_taus(point, draws, dt_s=0.01)
    assert wide["thesis"]["region"].tau_recommended_s > res["thesis"]["point"].tau_recommended_s
    assert wide["delayed"]["region"].tau_recommended_s == pytest.approx(tau_recommended_delay(0.02), abs=2e-3)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_bootstrap_intervals_cover_the_truth() -> None:
    """25 seeded flights at realistic noise: the 95 % intervals of Td, T and K must each
    cover the truth in at least 90 % of them (and the point estimates stay close)."""
    trials = 25
    hits = {"delay_s": 0, "T_s": 0, "gain": 0}
    for seed in range(trials):
        rng = np.random.default_rng(1000 + seed)
        f = fly(*lag(0.24), 0.10, rng=rng, noise_rad=math.radians(0.3), duration_s=24.0, exc_count=5)
        data = idf.resample_many(_series(f))
        exc = idf.find_excitation(data)
        fit = idf.fit_model("lag", data, exc.windows)
        assert abs(fit.model.delay_s - 0.10) < 0.010
        assert abs(fit.model.params["T_s"] / 0.24 - 1) < 0.15
        b = idf.bootstrap(fit, data, exc.windows, rng, n_draws=100)
        truth = {"delay_s": 0.10, "T_s": 0.24, "gain": 1.0}
        for k in hits:
            hits[k] += b.intervals[k].contains(truth[k])
    cover = {k: v / trials for k, v in hits.items()}
    print("coverage", cover)
    assert all(c >= 0.9 for c in cover.values()), cover
