"""The vehicle's own parameters the app flies with: hover, tilt limit, position gains."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from hexdob_gcs.api import VehicleLimits, read_vehicle_limits
from hexdob_gcs.config import ConfigError, ControllerConfig, VehicleConfig, load_controller_config
from hexdob_gcs.named_controllers import make_controller
from hexdob_gcs.types import Autopilot


class FakeLink:
    """Answers PARAM_REQUEST_READ from a dict; an unknown name is never answered."""

    def __init__(self, autopilot: Autopilot, params: dict[str, float]) -> None:
        self.autopilot = autopilot
        self.params = params
        self.asked: list[str] = []

    async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
        self.asked.append(name)
        return self.params.get(name)


AP_NEW = {"MOT_THST_HOVER": 0.39, "ATC_ANGLE_MAX": 30.0, "GUID_TIMEOUT": 3.0,
          "PSC_NE_POS_P": 1.0, "PSC_NE_VEL_P": 2.0, "PSC_NE_VEL_I": 1.0, "PSC_NE_VEL_D": 0.25}


def read(link: Any, **kw: Any) -> VehicleLimits:
    return asyncio.run(read_vehicle_limits(link, **kw))


def test_ardupilot_current_names_give_its_position_gains() -> None:
    own = read(FakeLink(Autopilot.ARDUPILOT, AP_NEW))
    assert own.xy_gains == (1.0, 2.0, 1.0, 0.25)
    assert own.xy_gains_from.startswith("PSC_NE_POS_P")
    assert own.hover_thrust_norm == pytest.approx(0.39) and own.tilt_max_deg == 30.0


def test_ardupilot_older_names_are_read_when_the_new_ones_are_absent() -> None:
    old = {k: v for k, v in AP_NEW.items() if not k.startswith("PSC_NE")}
    old.update({"PSC_POSXY_P": 1.2, "PSC_VELXY_P": 2.5, "PSC_VELXY_I": 0.5, "PSC_VELXY_D": 0.1})
    own = read(FakeLink(Autopilot.ARDUPILOT, old))
    assert own.xy_gains == (1.2, 2.5, 0.5, 0.1)
    assert "PSC_VELXY_P" in own.xy_gains_from


def test_px4_gains_and_none_without_them_or_when_not_asked() -> None:
    px4 = {"MPC_XY_P": 0.95, "MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_I_ACC": 0.4, "MPC_XY_VEL_D_ACC": 0.2}
    assert read(FakeLink(Autopilot.PX4, px4)).xy_gains == (0.95, 1.8, 0.4, 0.2)
    assert read(FakeLink(Autopilot.PX4, {})).xy_gains is None
    link = FakeLink(Autopilot.PX4, px4)
    assert read(link, gains=False).xy_gains is None
    assert not any(n.startswith("MPC_XY") for n in link.asked)


def test_an_incomplete_or_insane_set_is_ignored_whole() -> None:
    missing = dict(AP_NEW)
    del missing["PSC_NE_VEL_I"]
    assert read(FakeLink(Autopilot.ARDUPILOT, missing)).xy_gains is None
    for bad in ({"PSC_NE_VEL_P": 0.0}, {"PSC_NE_POS_P": 99.0}, {"PSC_NE_VEL_D": -1.0}):
        assert read(FakeLink(Autopilot.ARDUPILOT, {**AP_NEW, **bad})).xy_gains is None, bad


def test_vehicle_gains_replace_the_configs_horizontal_ones_only() -> None:
    cfg = ControllerConfig()
    ctl = make_controller("dob", VehicleConfig(), cfg, 0.01, xy_gains=(1.0, 2.0, 1.0, 0.25))
    g = ctl.gains
    assert (g.xy_p, g.xy_vel_p, g.xy_vel_i, g.xy_vel_d) == (1.0, 2.0, 1.0, 0.25)
    assert (g.z_p, g.z_vel_p) == (cfg.mpc_z_p, cfg.mpc_z_vel_p)
    g0 = make_controller("dob", VehicleConfig(), cfg, 0.01).gains
    assert (g0.xy_p, g0.xy_vel_p) == (cfg.mpc_xy_p, cfg.mpc_xy_vel_p)


def test_position_gains_key_is_validated(tmp_path: Any) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[controller]\nposition_gains = "autopilot"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="position_gains"):
        load_controller_config(f)
    f.write_text('[controller]\nposition_gains = "config"\n', encoding="utf-8")
    assert load_controller_config(f).position_gains == "config"
    assert ControllerConfig().position_gains == "vehicle"
