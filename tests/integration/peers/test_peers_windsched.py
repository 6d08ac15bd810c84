"""Wind file → ArduPilot SIM_WIND_* translation, without a binary (pure functions)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hexdob_gcs.schema import ConfigError
from sitl.peers.windsched import (
    ArduPilotWindSchedule,
    SimWind,
    WindNotExpressible,
    air_velocity_to_sim_wind,
    dryden_turb_m_s,
    sim_wind_to_air_velocity,
    wind_changed,
)
from sitl.wind import CompositeWind, ConstantWind, load_wind


@pytest.mark.parametrize(("v_ned", "speed", "from_deg"), [
    ((-5.0, 0.0), 5.0, 0.0),      # air moving south: wind FROM the north
    ((5.0, 0.0), 5.0, 180.0),     # air moving north: from the south
    ((0.0, -3.0), 3.0, 90.0),     # air moving west: from the east
    ((0.0, 8.5), 8.5, 270.0),     # air moving east: from the west (fig8-wind)
    ((-1.0, -1.0), math.sqrt(2.0), 45.0),
])
def test_speed_and_from_direction_in_degrees(v_ned: tuple[float, float], speed: float, from_deg: float) -> None:
    s, d = air_velocity_to_sim_wind(*v_ned)
    assert s == pytest.approx(speed)
    assert d == pytest.approx(from_deg)
    assert 0.0 <= d < 360.0
    # and back, as ArduPilot's simulator makes the air velocity from SPD and DIR
    vn, ve, vd = sim_wind_to_air_velocity(s, d)
    assert (vn, ve, vd) == pytest.approx((v_ned[0], v_ned[1], 0.0), abs=1e-12)


def test_round_trip_over_all_directions() -> None:
    rng = np.random.default_rng(3)
    for vn, ve in rng.uniform(-10, 10, (200, 2)):
        s, d = air_velocity_to_sim_wind(float(vn), float(ve))
        assert sim_wind_to_air_velocity(s, d)[:2] == pytest.approx((vn, ve), abs=1e-9)


def test_direction_unwraps_across_north_and_holds_in_calm() -> None:
    # a wind veering from 350° to 10° goes on to 370°, never back through south
    _, d = air_velocity_to_sim_wind(*sim_wind_to_air_velocity(5.0, 10.0)[:2], previous_from_deg=350.0)
    assert d == pytest.approx(370.0)
    _, d = air_velocity_to_sim_wind(*sim_wind_to_air_velocity(5.0, 350.0)[:2], previous_from_deg=5.0)
    assert d == pytest.approx(-10.0)
    # no wind: no direction to point, keep the last one (ArduPilot smooths DIR too)
    s, d = air_velocity_to_sim_wind(0.0, 0.0, previous_from_deg=123.0)
    assert (s, d) == (0.0, 123.0)


def test_dryden_maps_horizontal_variance_onto_turb() -> None:
    assert dryden_turb_m_s((1.456, 1.456, 0.772)) == pytest.approx(1.456 * math.sqrt(2.0))
    assert dryden_turb_m_s((3.0, 4.0, 1.0)) == pytest.approx(5.0)
    light = ArduPilotWindSchedule.load("dryden-light")
    w = light.sim_wind(12.0)
    assert (w.speed_m_s, w.from_dir_deg) == pytest.approx((5.0, 0.0))  # the mean: 5 m/s from the north
    assert w.turb_m_s == pytest.approx(2.059, abs=1e-3)
    assert light.steady  # the mean does not move; the turbulence is ArduPilot's own
    moderate = ArduPilotWindSchedule.load("dryden-moderate").sim_wind(0.0)
    assert (moderate.speed_m_s, moderate.turb_m_s) == pytest.approx((8.0, 2.912 * math.sqrt(2.0)))


def test_bundled_steady_gust_and_sines() -> None:
    steady = ArduPilotWindSchedule.load("steady-5")
    assert steady.steady and steady.sim_wind(100.0) == SimWind(5.0, 0.0, 0.0)
    gust = ArduPilotWindSchedule.load("gust-1cos")  # 3 m/s from the north, +6 at 10 s for 1+2+1 s, every 20 s
    assert not gust.steady
    assert gust.sim_wind(5.0).speed_m_s == pytest.approx(3.0)
    assert gust.sim_wind(10.5).speed_m_s == pytest.approx(3.0 + 6.0 * 0.5)  # half-way up the 1-cos
    assert gust.sim_wind(12.0).speed_m_s == pytest.approx(9.0)
    assert gust.sim_wind(15.0).speed_m_s == pytest.approx(3.0)
    assert gust.sim_wind(32.0).speed_m_s == pytest.approx(9.0)  # the repeat
    assert gust.sim_wind(12.0).from_dir_deg == pytest.approx(0.0)
    fig8 = ArduPilotWindSchedule.load("fig8-wind")  # 8.5 + 2.4 sin(t) toward the east
    for t in (0.0, math.pi / 2, 3 * math.pi / 2):
        w = fig8.sim_wind(t)
        assert w.speed_m_s == pytest.approx(8.5 + 2.4 * math.sin(t))
        assert w.from_dir_deg == pytest.approx(270.0)
    calm = ArduPilotWindSchedule.load("calm")
    assert calm.sim_wind(3.0) == SimWind(0.0, 0.0, 0.0)


def test_velocity_sines_from_a_file(tmp_path: Path) -> None:
    f = tmp_path / "sine-5-3.toml"
    f.write_text('name = "sine-5-3"\n[[component]]\ntype = "sines"\nquantity = "velocity"\n'
                 'offset = [-5.0, 0.0, 0.0]\n'
                 'terms = [{ axis = "x", amplitude = -3.0, freq_hz = 0.125, phase_rad = 0.0 }]\n', encoding="utf-8")
    s = ArduPilotWindSchedule.load(f)
    for t in np.linspace(0.0, 16.0, 33):
        w = s.sim_wind(float(t))
        assert w.speed_m_s == pytest.approx(5.0 + 3.0 * math.sin(2 * math.pi * t / 8.0))
        assert w.from_dir_deg == pytest.approx(0.0)
        assert s.air_velocity_ned_m_s(float(t)) == pytest.approx((-w.speed_m_s, 0.0, 0.0))


@pytest.mark.parametrize(("name", "words"), [
    ("thesis-sines", ['thesis-sines[0] (sines, quantity = "accel")', "equivalent acceleration"]),
    ("tether-pull", ["tether-pull[0] (tether)", "equivalent acceleration"]),
])
def test_refused_winds_name_the_component_and_why(name: str, words: list[str]) -> None:
    with pytest.raises(WindNotExpressible) as e:
        ArduPilotWindSchedule.load(name)
    for w in words:
        assert w in str(e.value)
    assert e.value.wind_name == name


def test_vertical_and_acceleration_parts_are_refused(tmp_path: Path) -> None:
    with pytest.raises(WindNotExpressible, match="vertical"):
        ArduPilotWindSchedule(CompositeWind([ConstantWind((-5.0, 0.0, 1.0))], name="updraft"))
    with pytest.raises(WindNotExpressible, match="equivalent acceleration"):
        ArduPilotWindSchedule(CompositeWind([ConstantWind((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))], name="push"))
    f = tmp_path / "zsine.toml"
    f.write_text('[[component]]\ntype = "sines"\nquantity = "velocity"\n'
                 'terms = [{ axis = "z", amplitude = 1.0, freq_hz = 0.2 }]\n', encoding="utf-8")
    with pytest.raises(WindNotExpressible, match=r"zsine\[0\] \(sines\).*vertical"):
        ArduPilotWindSchedule(load_wind(f))
    g = tmp_path / "zgust.toml"
    g.write_text('[[component]]\ntype = "gust-1cos"\nmean_velocity_ned_m_s = [-3.0, 0.0, 0.0]\n'
                 'direction_ned = [0.0, 0.0, 1.0]\n', encoding="utf-8")
    with pytest.raises(WindNotExpressible, match="gust-1cos"):
        ArduPilotWindSchedule(load_wind(g))


def test_composite_parts_add_and_turbulences_add_in_variance(tmp_path: Path) -> None:
    f = tmp_path / "mix.toml"
    f.write_text('[[component]]\ntype = "constant"\nvelocity_ned_m_s = [0.0, -3.0, 0.0]\n'
                 '[[component]]\ntype = "dryden"\nmean_velocity_ned_m_s = [-4.0, 0.0, 0.0]\n'
                 'sigma_m_s = [1.0, 1.0, 0.5]\nlength_m = [50.0, 50.0, 10.0]\n'
                 '[[component]]\ntype = "dryden"\nmean_velocity_ned_m_s = [0.0, 0.0, 0.0]\n'
                 'sigma_m_s = [1.0, 1.0, 0.5]\nlength_m = [50.0, 50.0, 10.0]\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="0.1 m/s"):  # the wind module itself needs a Dryden mean
        load_wind(f)
    f.write_text(f.read_text().replace("mean_velocity_ned_m_s = [0.0, 0.0, 0.0]", "mean_velocity_ned_m_s = [0.0, 1.0, 0.0]"))
    w = ArduPilotWindSchedule.load(f).sim_wind(0.0)
    assert w.speed_m_s == pytest.approx(math.hypot(4.0, 2.0))  # (-4, -3 + 1)
    assert w.turb_m_s == pytest.approx(2.0)  # √(2·(√2)²)


def test_only_real_changes_are_sent() -> None:
    a = SimWind(5.0, 0.0, 0.0)
    assert wind_changed(None, a) == (True, True, True)
    assert wind_changed(a, SimWind(5.01, 0.3, 0.005)) == (False, False, False)
    assert wind_changed(a, SimWind(5.05, 0.0, 0.0)) == (True, False, False)
    assert wind_changed(a, SimWind(5.0, 1.0, 0.0)) == (False, True, False)
    assert wind_changed(a, SimWind(5.0, 360.0, 0.0)) == (False, False, False)  # the same direction
    assert wind_changed(SimWind(0.0, 0.0, 0.0), SimWind(0.01, 90.0, 0.0)) == (False, False, False)  # calm: no direction
    assert wind_changed(a, SimWind(5.0, 0.0, 1.0)) == (False, False, True)
