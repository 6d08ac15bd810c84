"""Sensors (noise, bias, latency) and the plant config loader."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from hexdob_gcs.frames import GRAVITY_M_S2
from hexdob_gcs.schema import ConfigError
from sitl.plant import Plant
from sitl.plant_config import PlantConfig, SensorParams, load_plant_config
from sitl.sensors import Sensors


def test_imu_noise_and_bias_statistics() -> None:
    sp = SensorParams(accel_noise_m_s2=0.05, accel_bias_m_s2=0.02, gyro_noise_rad_s=0.005, bias_walk_per_sqrt_s=0.0)
    s = Sensors(sp, np.random.default_rng(0), 0.004)

    def ticked(i: int) -> Sensors:
        s.tick(i * 0.004, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        return s

    f = np.array([ticked(i).imu(0.0, (0.0, 0.0, -GRAVITY_M_S2), (0.0, 0.0, 0.0)).specific_force_frd_m_s2 for i in range(20000)])
    assert f.mean(axis=0) == pytest.approx(np.array(s.accel_bias) + [0, 0, -GRAVITY_M_S2], abs=0.003)
    assert f.std(axis=0) == pytest.approx([0.05] * 3, rel=0.05)
    g = np.array([ticked(i).imu(0.0, (0.0, 0.0, 0.0), (0.1, 0.0, 0.0)).gyro_frd_rad_s for i in range(20000)])
    # between ticks the noise is held: reads do not draw
    assert s.imu(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) == s.imu(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert g.std(axis=0) == pytest.approx([0.005] * 3, rel=0.05)
    assert g.mean(axis=0)[0] == pytest.approx(0.1 + s.gyro_bias[0], abs=3e-4)


def test_bias_walks_with_the_stated_rate() -> None:
    sp = SensorParams(accel_bias_m_s2=0.0, gyro_bias_rad_s=0.0, bias_walk_per_sqrt_s=0.01)
    runs = []
    for seed in range(200):
        s = Sensors(sp, np.random.default_rng(seed), 0.01)
        for k in range(100):  # 1 s
            s.tick(k * 0.01, (0, 0, 0), (0, 0, 0))
        runs.append(s.accel_bias[0])
    assert float(np.std(runs)) == pytest.approx(0.01, rel=0.2)


def test_position_estimate_lags_by_the_latency(mk: Callable[..., Plant]) -> None:
    sp = SensorParams(position_noise_m=0.0, velocity_noise_m_s=0.0, position_latency_s=0.05)
    p = mk(sensors=sp)
    p.reset_state((0.0, 0.0, -100.0))  # disarmed: free fall
    p.step(950)
    then = p.truth
    p.step(50)
    est = p.position_estimate()
    assert est.t_s == pytest.approx(p.t_s - 0.05)
    assert est.t_s == pytest.approx(then.t_s)
    # the truth of 50 ms ago (history at 250 Hz, linearly interpolated)
    assert est.position_ned_m == pytest.approx(then.position_ned_m, abs=1e-3)
    assert est.velocity_ned_m_s == pytest.approx(then.velocity_ned_m_s, abs=1e-3)
    assert p.truth.position_ned_m[2] - then.position_ned_m[2] > 0.4


def test_attitude_estimate_is_truth_with_noise(mk: Callable[..., Plant]) -> None:
    p = mk(sensors=SensorParams(attitude_noise_rad=0.01))
    a = p.attitude_estimate()
    assert a.t_s == p.t_s
    assert np.linalg.norm(a.q_wxyz) == pytest.approx(1.0)
    assert a.q_wxyz[0] > 0.999


def test_imu_at_rest_reads_minus_g(mk: Callable[..., Plant]) -> None:
    p = mk()

    def read() -> tuple[float, float, float]:
        p.step(4)
        return p.imu().specific_force_frd_m_s2

    f = np.array([read() for _ in range(2000)]).mean(axis=0)
    assert f == pytest.approx([0.0, 0.0, -GRAVITY_M_S2], abs=0.1)


def test_default_config_file_matches_the_dataclass_defaults() -> None:
    cfg = load_plant_config()
    assert cfg == PlantConfig() or dataclasses.asdict(cfg) == pytest.approx(dataclasses.asdict(PlantConfig()))
    assert cfg.vehicle.mass_kg == 3.99 and cfg.attitude.attitude_delay_s == 0.1
    assert cfg.attitude.roll_pitch.p == 8.46 and cfg.attitude.roll_pitch.i == 28.2 and cfg.attitude.roll_pitch.d == 0.846


@pytest.mark.parametrize(
    "body, key",
    [
        ("[vehicle]\nmass_kg = -1.0\n", "vehicle.mass_kg"),
        ("[vehicle]\nmass_kg = 20.0\n", "vehicle.max_motor_thrust_n"),
        ('[attitude]\nmode = "magic"\n', "attitude.mode"),
        ("[sim]\ndt_s = 0.5\n", "sim.dt_s"),
        ("[aero]\nbody_cda_frd_m2 = [0.1, 0.1]\n", "aero.body_cda_frd_m2"),
        ("[sensors]\nnoise = 1\n", "sensors.noise"),
    ],
)
def test_bad_plant_config_names_the_key(tmp_path: Path, body: str, key: str) -> None:
    f = tmp_path / "sitl.toml"
    f.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_plant_config(f)
    assert exc.value.key_path == key


def test_reading_sensors_consumes_no_randomness(mk: Callable[..., Plant]) -> None:
    # the MAVLink face reads on wall-clock schedules: a seeded run must not depend on them
    from sitl.wind import load_wind

    a, b = mk(wind=load_wind("dryden-light"), seed=4), mk(wind=load_wind("dryden-light"), seed=4)
    for p in (a, b):
        p.set_armed(True)
        p.reset_state((0.0, 0.0, -10.0))
    for i in range(500):
        for p in (a, b):
            p.set_attitude_target((1.0, 0.0, 0.0, 0.0), p.hover_thrust_norm)
            p.step(3)
        for _ in range(i % 4):
            a.imu()
            a.position_estimate()
            a.attitude_estimate()
    assert a.truth == b.truth
    assert a.imu() == b.imu() and a.position_estimate() == b.position_estimate()
    assert a.attitude_estimate() == b.attitude_estimate()
