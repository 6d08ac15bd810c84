"""The Plant API of the team brief, field by field (the MAVLink face is built on it)."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from sitl.plant import Plant, PlantTruth, load_plant_config, load_wind
from sitl.sensors import AttitudeSample, ImuSample, PositionSample

TRUTH_FIELDS = [
    "t_s", "position_ned_m", "velocity_ned_m_s", "q_wxyz", "rates_frd_rad_s", "accel_ned_m_s2",
    "specific_force_frd_m_s2", "wind_velocity_ned_m_s", "wind_force_ned_n", "wind_accel_ned_m_s2",
    "motor_thrust_n", "motor_pwm_us", "on_ground",
]


def test_plant_api_matches_the_contract() -> None:
    assert list(inspect.signature(Plant.__init__).parameters) == ["self", "cfg", "wind", "rng"]
    assert list(inspect.signature(Plant.set_attitude_target).parameters) == ["self", "q_wxyz", "thrust_norm"]
    assert inspect.signature(Plant.step).parameters["n"].default == 1
    p = Plant(load_plant_config(None), load_wind("calm"), np.random.default_rng(0))
    assert p.dt_s == 0.001 and p.t_s == 0.0
    assert p.hover_thrust_norm == pytest.approx(3.99 / 10.8)
    assert p.attitude_delay_s == 0.1
    p.set_armed(True)
    p.set_attitude_target((1.0, 0.0, 0.0, 0.0), 0.5)
    p.step()
    p.step(9)
    assert p.t_s == pytest.approx(0.01)
    tr = p.truth
    assert isinstance(tr, PlantTruth)
    names = [f.name for f in dataclasses.fields(PlantTruth)]
    assert names[: len(TRUTH_FIELDS)] == TRUTH_FIELDS
    with pytest.raises(dataclasses.FrozenInstanceError):
        tr.t_s = 1.0  # type: ignore[misc]
    assert len(tr.motor_thrust_n) == 6 and len(tr.motor_pwm_us) == 6
    for f in TRUTH_FIELDS[1:-1]:
        assert all(isinstance(v, float) for v in getattr(tr, f)), f
    assert isinstance(p.imu(), ImuSample) and p.imu().t_s == p.t_s
    assert isinstance(p.position_estimate(), PositionSample)
    assert isinstance(p.attitude_estimate(), AttitudeSample)
