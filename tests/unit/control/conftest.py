"""Shared fixtures for the control-core tests."""

from __future__ import annotations

import pytest

from hexdob_gcs.config import ControllerConfig, VehicleConfig


@pytest.fixture()
def vehicle() -> VehicleConfig:
    return VehicleConfig()


@pytest.fixture()
def ctrl() -> ControllerConfig:
    return ControllerConfig()
