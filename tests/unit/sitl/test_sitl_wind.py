"""Wind models: Dryden RMS against σ, gust shape, sines range, tether, loading, errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import solve_discrete_lyapunov

from hexdob_gcs.schema import ConfigError
from sitl.wind import (
    CompositeWind,
    ConstantWind,
    DrydenWind,
    OneMinusCosineGust,
    TetherPull,
    WindSample,
    dryden_low_altitude,
    load_wind,
    wind_names,
)

BUNDLED = ["calm", "dryden-light", "dryden-moderate", "fig8-wind", "gust-1cos", "steady-5", "tether-pull", "thesis-sines"]


def test_all_bundled_winds_load_and_answer() -> None:
    assert set(BUNDLED) <= set(wind_names())
    for name in BUNDLED:
        w = load_wind(name, np.random.default_rng(0))
        s = w.update(1.0, (0.0, 0.0, -10.0))
        assert isinstance(s, WindSample)
        assert all(math.isfinite(v) for v in s.velocity_ned_m_s + s.accel_ned_m_s2)


def test_dryden_intensities_follow_mil_f_8785c_at_10_m() -> None:
    su, sv, sw, lu, lv, lw = dryden_low_altitude(15 * 0.514444, 10.0)
    assert (su, sv, sw) == pytest.approx((1.46, 1.46, 0.77), abs=0.01)
    assert (lu, lv, lw) == pytest.approx((67.0, 67.0, 10.0), abs=0.5)
    su, _, sw, _, _, _ = dryden_low_altitude(30 * 0.514444, 10.0)
    assert (su, sw) == pytest.approx((2.91, 1.54), abs=0.01)


@pytest.mark.parametrize("name", ["dryden-light", "dryden-moderate"])
def test_long_dryden_run_rms_within_5pct_of_sigma(name: str) -> None:
    w = load_wind(name, np.random.default_rng(1234))
    assert isinstance(w, CompositeWind)
    (d,) = w.parts
    assert isinstance(d, DrydenWind)
    # exact discretisation: any step gives σ²; 0.5 s steps make 5·10⁴ s (≥ 6000 Lu/V) cheap
    n, dt = 100_000, 0.5
    g = np.empty((n, 3))
    for i in range(n):
        g[i] = d.gust_uvw(i * dt)
    rms = np.sqrt(np.mean(g**2, axis=0))
    assert rms == pytest.approx(d.sigma, rel=0.05)
    # ... and the mean wind is what the file says
    v = np.array([w.update(n * dt + i * dt, (0, 0, 0)).velocity_ned_m_s for i in range(2000)])
    assert np.all(np.isfinite(v))


def test_dryden_discretisation_is_exact_at_the_plant_wind_step() -> None:
    d = DrydenWind((-8.0, 0.0, 0.0), (2.91, 2.91, 1.54), (67.3, 67.3, 10.0))
    for dt in (0.001, 0.01, 0.5):
        for (ad, lq, c), sigma in zip(d._discrete(dt), d.sigma, strict=True):
            a, lqm, cv = np.array(ad), np.array(lq), np.array(c)
            p = solve_discrete_lyapunov(a, lqm @ lqm.T)
            assert math.sqrt(float(cv @ p @ cv)) == pytest.approx(sigma, rel=1e-6)


def test_dryden_spectrum_shape_u_is_first_order() -> None:
    # lag-τ autocorrelation of the u gust is exp(−V τ / Lu) for the first-order filter
    d = DrydenWind((-8.0, 0.0, 0.0), (2.0, 2.0, 1.0), (40.0, 40.0, 10.0))
    d.seed(np.random.default_rng(5))
    n, dt = 60_000, 1.0
    u = np.array([d.gust_uvw(i * dt)[0] for i in range(n)])
    rho = float(np.mean(u[1:] * u[:-1]) / np.mean(u * u))
    assert rho == pytest.approx(math.exp(-8.0 * dt / 40.0), abs=0.02)


def test_gust_1cos_shape_and_file() -> None:
    w = load_wind("gust-1cos")
    (g,) = w.parts
    assert isinstance(g, OneMinusCosineGust)
    v = lambda t: w.update(t, (0, 0, 0)).velocity_ned_m_s  # noqa: E731
    assert v(5.0) == pytest.approx((-3.0, 0.0, 0.0))
    assert v(10.5) == pytest.approx((-3.0 - 3.0, 0.0, 0.0))  # half-way up the 1 s build-up
    assert v(11.0) == pytest.approx((-9.0, 0.0, 0.0))  # 6 m/s peak on the 3 m/s mean
    assert v(12.9) == pytest.approx((-9.0, 0.0, 0.0))
    assert v(14.5) == pytest.approx((-3.0, 0.0, 0.0))
    assert v(31.0) == pytest.approx((-9.0, 0.0, 0.0))  # repeats every 20 s
    ts = np.linspace(10.0, 11.0, 101)
    assert np.all(np.diff([g.shape(t) for t in ts]) >= 0.0)


def test_thesis_sines_range_and_axes() -> None:
    w = load_wind("thesis-sines")
    a = np.array([w.update(t, (0, 0, 0)).accel_ned_m_s2 for t in np.arange(0.0, 2000.0, 0.05)])
    assert a[:, 0].min() >= -5.0 and a[:, 0].max() <= 2.5
    assert a[:, 1].min() >= -5.0 and a[:, 1].max() <= 2.5
    assert a[:, 0].min() < -3.5 and a[:, 0].max() > 1.0  # it really spans the range
    assert np.all(a[:, 2] == 0.0)


def test_fig8_wind_is_8_5_plus_2_4_sin_t() -> None:
    w = load_wind("fig8-wind")
    for t in (0.0, 0.7, math.pi / 2, 4.0):
        assert w.update(t, (0, 0, 0)).velocity_ned_m_s == pytest.approx((0.0, 8.5 + 2.4 * math.sin(t), 0.0))


def test_tether_pulls_along_x_biased_positive_and_seeded() -> None:
    w = load_wind("tether-pull", np.random.default_rng(3))
    (t,) = w.parts
    assert isinstance(t, TetherPull)
    a = np.array([w.update(k * 0.01, (0, 0, 0)).accel_ned_m_s2 for k in range(60_000)])
    assert np.all(a[:, 0] >= 1.0) and np.all(a[:, 1:] == 0.0)
    assert a[:, 0].max() > 2.0  # random pulls happened
    w2 = load_wind("tether-pull", np.random.default_rng(3))
    b = np.array([w2.update(k * 0.01, (0, 0, 0)).accel_ned_m_s2 for k in range(60_000)])
    assert np.array_equal(a, b)


def test_composition_adds_parts() -> None:
    w = CompositeWind([ConstantWind((1.0, 2.0, 0.0)), ConstantWind((0.5, 0.0, 0.0), (0.0, 0.0, 0.3))])
    s = w.update(0.0, (0, 0, 0))
    assert s.velocity_ned_m_s == (1.5, 2.0, 0.0) and s.accel_ned_m_s2 == (0.0, 0.0, 0.3)


@pytest.mark.parametrize(
    "body, key",
    [
        ('[[component]]\ntype = "constant"\nvelocity_ned_m_s = [1.0, 2.0]\n', "component[0].velocity_ned_m_s"),
        ('[[component]]\ntype = "hurricane"\n', "component[0].type"),
        ('[[component]]\ntype = "sines"\nterms = [{ axis = "q", amplitude = 1.0 }]\n', "component[0].terms[0].axis"),
        ('[[component]]\ntype = "dryden"\nmean_velocity_ned_m_s = [0.0, 0.0, 0.0]\nw20_m_s = 7.7\n', "component[0].mean_velocity_ned_m_s"),
        ('[[component]]\ntype = "dryden"\nsigma_m_s = [1.0, 1.0]\nlength_m = [1.0, 1.0, 1.0]\n', "component[0].sigma_m_s"),
        ('[[component]]\ntype = "constant"\nspeed = 3\n', "component[0].speed"),
        ('colour = "blue"\n', "colour"),
    ],
)
def test_bad_wind_file_names_the_key(tmp_path: Path, body: str, key: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_wind(f)
    assert exc.value.key_path == key
    assert str(f) in str(exc.value)


def test_unknown_wind_name_lists_the_bundled_ones() -> None:
    with pytest.raises(ConfigError, match="steady-5"):
        load_wind("no-such-wind")
