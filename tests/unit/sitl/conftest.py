"""Shared fixtures of the SITL physics tests."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from sitl.plant import Plant
from sitl.plant_config import PlantConfig, SensorParams
from sitl.wind import Wind, calm

QUIET_SENSORS = SensorParams(
    accel_noise_m_s2=0.0, accel_bias_m_s2=0.0, gyro_noise_rad_s=0.0, gyro_bias_rad_s=0.0,
    bias_walk_per_sqrt_s=0.0, position_noise_m=0.0, velocity_noise_m_s=0.0, position_latency_s=0.0,
)


def make_plant(cfg: PlantConfig | None = None, wind: Wind | None = None, seed: int = 0, **sections: object) -> Plant:
    """A plant with the default config (or ``cfg``), sections replaced by keyword."""
    cfg = cfg or PlantConfig()
    if sections:
        cfg = dataclasses.replace(cfg, **sections)  # type: ignore[arg-type]
    return Plant(cfg, wind if wind is not None else calm(), np.random.default_rng(seed))


@pytest.fixture
def mk() -> Callable[..., Plant]:
    """The :func:`make_plant` factory (tests cannot import conftest under importlib mode)."""
    return make_plant


@pytest.fixture
def quiet_sensors() -> SensorParams:
    """Sensors without noise, bias or latency."""
    return QUIET_SENSORS


@pytest.fixture
def plant() -> Plant:
    """Default plant, calm air, on the ground, disarmed."""
    return make_plant()


@pytest.fixture
def hovering() -> Plant:
    """Armed, level at 10 m, motors at hover thrust, calm air."""
    p = make_plant()
    p.set_armed(True)
    p.reset_state((0.0, 0.0, -10.0))
    return p
