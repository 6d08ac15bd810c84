"""The edge factory ``hexdob_gcs.named_controllers``: configs (and the vehicle's own values) in,
plain values for the core out."""

from __future__ import annotations

import dataclasses
import math

import pytest

from hexdob_gcs.config import ControllerConfig, TauConfigError, VehicleConfig
from hexdob_gcs.control.stability import TauBelowBound
from hexdob_gcs.frames import tilt_rad
from hexdob_gcs.named_controllers import CONTROLLER_NAMES, make_controller, nominal_from_config
from hexdob_gcs.schema import ConfigError
from hexdob_gcs.types import Setpoint, VehicleState

DT = 0.01
DERIVED = 3.99 / 10.8


def _state(x: float = 0.0) -> VehicleState:
    return VehicleState(0.0, (x, 0.0, -10.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_hover_thrust_config_wins_then_the_vehicles_parameter_then_derived() -> None:
    ctrl = ControllerConfig()
    assert make_controller("dob", VehicleConfig(), ctrl, DT).hover_thrust_norm == pytest.approx(DERIVED)
    c = make_controller("dob", VehicleConfig(), ctrl, DT, hover_thrust_norm=0.3)
    assert c.hover_thrust_norm == 0.3
    t, _ = c.update(DT, _state(), Setpoint((0.0, 0.0, -10.0)))
    assert t.thrust_norm == pytest.approx(0.3)  # the vehicle's hover is what it flies
    assert c.hold_level(None).thrust_norm == 0.3
    fixed = dataclasses.replace(VehicleConfig(), hover_thrust_norm=0.45)
    assert make_controller("pid", fixed, ctrl, DT, hover_thrust_norm=0.3).hover_thrust_norm == 0.45
    with pytest.raises(ValueError, match="hover thrust"):
        make_controller("dob", VehicleConfig(), ctrl, DT, hover_thrust_norm=1.5)


@pytest.mark.parametrize("vehicle_tilt, want", [(None, 35.0), (45.0, 35.0), (20.0, 20.0)])
def test_the_vehicles_tilt_limit_caps_the_commanded_one(vehicle_tilt: float | None,
                                                        want: float) -> None:
    c = make_controller("pid", VehicleConfig(), ControllerConfig(), DT, tilt_max_deg=vehicle_tilt)
    assert c.tilt_max_deg == want
    for _ in range(5):  # 50 m off: the cascade asks for far more than the limit
        t, diag = c.update(DT, _state(x=-50.0), Setpoint((0.0, 0.0, -10.0)))
    assert diag.tilt_saturated
    assert math.degrees(tilt_rad(t.q_wxyz)) == pytest.approx(want, abs=1e-6)
    airframe = dataclasses.replace(VehicleConfig(), tilt_max_deg=25.0)
    assert make_controller("pid", airframe, ControllerConfig(), DT, tilt_max_deg=30.0).tilt_max_deg == 25.0
    for bad in (0.0, -5.0, float("nan")):
        with pytest.raises(ValueError, match="tilt limit"):
            make_controller("pid", VehicleConfig(), ControllerConfig(), DT, tilt_max_deg=bad)


@pytest.mark.parametrize("kw, kind", [({}, "pid"),
                                      ({"nominal_model": "lag", "lag_time_constant_s": 0.24}, "lag"),
                                      ({"nominal_model": "second-order"}, "second-order")])
def test_the_configured_model_and_delays_reach_the_core(kw: dict[str, object], kind: str) -> None:
    ctrl = dataclasses.replace(ControllerConfig(), model_delay_s=0.08, delay_s=0.02, **kw)
    for name in CONTROLLER_NAMES:
        c = make_controller(name, VehicleConfig(), ctrl, DT)
        assert c.nominal == nominal_from_config(VehicleConfig(), ctrl) and c.nominal.kind == kind
        assert c.model_delay_s == 0.08 and c.analysis_delay_s == 0.02
        assert c.new_observer().model_delay_s == 0.08


def test_factory_errors_are_config_errors() -> None:
    low = dataclasses.replace(ControllerConfig(), q_tau_s=0.03)  # below the bound, no override
    with pytest.raises(TauConfigError) as exc:
        make_controller("dob", VehicleConfig(), low, DT)
    assert isinstance(exc.value, ConfigError) and isinstance(exc.value, TauBelowBound)
    assert "controller.q_tau_s" in str(exc.value) and exc.value.bound_s == pytest.approx(0.0418, abs=5e-4)
    short = dataclasses.replace(ControllerConfig(), q_tau_s=0.02, delay_s=0.0)
    with pytest.raises(ConfigError, match=r"controller\.q_tau_s.*control period"):
        make_controller("dob", VehicleConfig(), short, 0.05)
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("lqr", VehicleConfig(), ControllerConfig(), DT)
