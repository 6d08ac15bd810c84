"""Vehicle/controller TOML: defaults, key paths in errors, the τ stability check."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

from hexdob_gcs.config import (
    DEFAULT_CONTROLLER_TOML,
    DEFAULT_VEHICLE_TOML,
    ControllerConfig,
    TauConfigError,
    VehicleConfig,
    load_controller_config,
    load_vehicle_config,
)
from hexdob_gcs.control.stability import TauBelowBound
from hexdob_gcs.schema import ConfigError


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_shipped_files_are_the_thesis_vehicle_and_px4_defaults() -> None:
    assert DEFAULT_VEHICLE_TOML.exists() and DEFAULT_CONTROLLER_TOML.exists()
    v = load_vehicle_config()
    assert v == VehicleConfig()
    assert v.mass_kg == 3.99 and v.motor_count == 6 and v.max_motor_thrust_kgf == 1.8
    assert v.hover_thrust_norm is None  # absent: derived from mass and motor thrust
    assert v.effective_hover_thrust_norm() == pytest.approx(3.99 / 10.8)
    c = load_controller_config()
    assert c == ControllerConfig()
    assert (c.mpc_xy_p, c.mpc_xy_vel_p, c.mpc_xy_vel_i, c.mpc_xy_vel_d) == (0.95, 1.8, 0.4, 0.2)
    assert (c.mpc_z_p, c.mpc_z_vel_p, c.mpc_z_vel_i) == (1.0, 4.0, 2.0)
    assert c.loop_rate_hz == 100.0 and c.q_tau_s is None
    assert c.effective_q_tau_s() == pytest.approx(0.096)


def test_unknown_key_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"controller\.q_tau\b.*unknown key"):
        load_controller_config(_write(tmp_path, "[controller]\nq_tau = 0.1\n"))
    with pytest.raises(ConfigError, match=r"vehicle\.mass\b.*unknown key"):
        load_vehicle_config(_write(tmp_path, "[vehicle]\nmass = 3\n"))


def test_out_of_range_names_the_path_and_the_range(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"controller\.tilt_max_deg: 95.0 is out of range; allowed \[1.0, 80.0\]"):
        load_controller_config(_write(tmp_path, "[controller]\ntilt_max_deg = 95.0\n"))
    with pytest.raises(ConfigError, match=r"vehicle\.inertia_kg_m2\[1\]"):
        load_vehicle_config(_write(tmp_path, "[vehicle]\ninertia_kg_m2 = [0.03, -1.0, 0.03]\n"))
    with pytest.raises(ConfigError, match=r"controller\.vel_deriv_lpf_hz.*Nyquist"):
        load_controller_config(_write(tmp_path, "[controller]\nloop_rate_hz = 20.0\nvel_deriv_lpf_hz = 12.0\n"))
    with pytest.raises(ConfigError, match=r"controller\.discretization.*not one of"):
        load_controller_config(_write(tmp_path, "[controller]\ndiscretization = 'euler'\n"))


def test_tau_below_bound_is_refused_with_key_and_bound(tmp_path: Path) -> None:
    p = _write(tmp_path, "[controller]\nq_tau_s = 0.03\ndelay_s = 0.1\n")
    with pytest.raises(TauBelowBound) as exc:
        load_controller_config(p)
    msg = str(exc.value)
    assert "controller.q_tau_s" in msg and "0.0418" in msg and str(p) in msg
    assert exc.value.bound_s == pytest.approx(0.0418, abs=5e-4)
    # A longer delay raises the bound: 0.06 s is fine at 0.1 s but not at 0.2 s.
    load_controller_config(_write(tmp_path, "[controller]\nq_tau_s = 0.06\n"))
    with pytest.raises(TauBelowBound):
        load_controller_config(_write(tmp_path, "[controller]\nq_tau_s = 0.06\ndelay_s = 0.2\n"))


def test_override_accepts_and_prints_a_warning(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    c = load_controller_config(_write(tmp_path, "[controller]\nq_tau_s = 0.03\n"), override_tau=True)
    assert c.q_tau_s == 0.03 and c.q_tau_override
    assert "warning" in capsys.readouterr().err
    c2 = load_controller_config(_write(tmp_path, "[controller]\nq_tau_s = 0.03\nq_tau_override = true\n"))
    assert c2.q_tau_s == 0.03
    assert "below the robust-stability bound" in capsys.readouterr().err


def test_modelled_delay_is_not_added_to_the_analysis_delay(tmp_path: Path) -> None:
    c = load_controller_config(_write(
        tmp_path, "[controller]\nnominal_model = 'lag'\nmodel_delay_s = 0.1\ndelay_s = 0.02\n"))
    assert c.model_delay_s == 0.1 and c.analysis_delay_s == 0.02
    assert c.tau_min_s() == pytest.approx(0.2 * ControllerConfig().tau_min_s(), rel=1e-3)
    with pytest.raises(ConfigError, match=r"controller\.lag_delay_s.*unknown key"):
        load_controller_config(_write(tmp_path, "[controller]\nlag_delay_s = 0.1\n"))


def test_several_files_merge_key_by_key_later_wins(tmp_path: Path) -> None:
    user = tmp_path / "user.toml"
    user.write_text("[controller]\nmpc_xy_p = 1.2\nq_tau_s = 0.1\ndelay_s = 0.1\n", encoding="utf-8")
    model = tmp_path / "model.toml"  # what `identify --write` writes
    model.write_text("[controller]\nnominal_model = 'lag'\nlag_time_constant_s = 0.24\n"
                     "model_delay_s = 0.1\ndelay_s = 0.01\nq_tau_s = 0.03\n", encoding="utf-8")
    c = load_controller_config([user, model])
    assert (c.mpc_xy_p, c.nominal_model, c.lag_time_constant_s) == (1.2, "lag", 0.24)
    assert (c.q_tau_s, c.model_delay_s, c.delay_s) == (0.03, 0.1, 0.01)
    c2 = load_controller_config([model, user])
    assert (c2.q_tau_s, c2.delay_s, c2.nominal_model) == (0.1, 0.1, "lag")
    assert load_controller_config([]) == load_controller_config() == ControllerConfig()
    assert load_controller_config([str(user)]) == load_controller_config(str(user))


def test_merged_errors_name_the_file_that_set_the_key(tmp_path: Path) -> None:
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text("[controller]\nbogus = 1\n", encoding="utf-8")
    b.write_text("[controller]\ntilt_max_deg = 30.0\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"a\.toml: controller\.bogus.*unknown key") as exc:
        load_controller_config([b, a])
    assert str(b) not in str(exc.value)
    a.write_text("[controller]\nloop_rate_hz = 100.0\n", encoding="utf-8")
    b.write_text("[controller]\nsecond_order_zeta = -1.0\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"b\.toml: controller\.second_order_zeta: -1\.0 is out of range"):
        load_controller_config([a, b])
    b.write_text("[controller]\nnot toml at all\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"b\.toml: not valid TOML"):
        load_controller_config([a, b])
    b.write_text("controller = 3\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"b\.toml: controller: expected a table"):
        load_controller_config([a, b])
    with pytest.raises(ConfigError, match="no such file"):
        load_controller_config([a, tmp_path / "missing.toml"])


def test_the_tau_check_sees_the_merged_config(tmp_path: Path) -> None:
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text("[controller]\nq_tau_s = 0.03\n", encoding="utf-8")  # below 0.0418 at Td 0.1
    with pytest.raises(TauBelowBound):
        load_controller_config(a)
    b.write_text("[controller]\nmodel_delay_s = 0.09\ndelay_s = 0.01\n", encoding="utf-8")
    assert load_controller_config([a, b]).q_tau_s == 0.03  # Td modelled: only 0.01 s left
    a.write_text("[controller]\nq_tau_s = 0.06\n", encoding="utf-8")
    b.write_text("[controller]\ndelay_s = 0.2\n", encoding="utf-8")
    with pytest.raises(TauConfigError) as exc:
        load_controller_config([a, b])
    msg = str(exc.value)
    assert "controller.q_tau_s" in msg and str(a) in msg and "delay_s = 0.2" in msg
    assert isinstance(exc.value, ConfigError) and isinstance(exc.value, TauBelowBound)
    assert exc.value.key_path == "controller.q_tau_s" and exc.value.source == str(a)
    again = pickle.loads(pickle.dumps(exc.value))
    assert str(again) == msg and again.bound_s == exc.value.bound_s


def test_nominal_model_keys(tmp_path: Path) -> None:
    c = load_controller_config(_write(
        tmp_path, "[controller]\nnominal_model = 'second-order'\nsecond_order_omega_rad_s = 12.0\n"
                  "second_order_zeta = 0.7\n"))
    assert (c.nominal_model, c.second_order_omega_rad_s, c.second_order_zeta) == ("second-order", 12.0, 0.7)
    with pytest.raises(ConfigError, match=r"controller\.nominal_model: 'pid2' is not one of pid, lag, second-order"):
        load_controller_config(_write(tmp_path, "[controller]\nnominal_model = 'pid2'\n"))
    with pytest.raises(ConfigError, match=r"controller\.second_order_omega_rad_s.*Nyquist"):
        load_controller_config(_write(
            tmp_path, "[controller]\nloop_rate_hz = 20.0\nvel_deriv_lpf_hz = 2.0\n"
                      "nominal_model = 'second-order'\nsecond_order_omega_rad_s = 70.0\n"))
    with pytest.raises(ConfigError, match=r"controller\.model_delay_s: -0\.1 is out of range"):
        load_controller_config(_write(tmp_path, "[controller]\nmodel_delay_s = -0.1\n"))


def test_vehicle_hover_thrust_key(tmp_path: Path) -> None:
    p = tmp_path / "v.toml"
    p.write_text("[vehicle]\nhover_thrust_norm = 0.42\n", encoding="utf-8")
    v = load_vehicle_config(p)
    assert v.hover_thrust_norm == 0.42
    assert v.effective_hover_thrust_norm() == 0.42
    assert v.effective_hover_thrust_norm(0.3) == 0.42  # fixed in the config: wins
    d = VehicleConfig()
    assert d.effective_hover_thrust_norm(0.3) == 0.3  # absent: the vehicle's own parameter
    assert d.effective_hover_thrust_norm() == pytest.approx(3.99 / 10.8)  # else derived
    for bad in (0.0, 1.0, float("nan"), -0.2):
        with pytest.raises(ValueError, match="hover thrust"):
            d.effective_hover_thrust_norm(bad)
    p.write_text("[vehicle]\nhover_thrust_norm = 0.99\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"vehicle\.hover_thrust_norm: 0\.99 is out of range"):
        load_vehicle_config(p)
    # A fixed hover lets an airframe whose motor data would say "cannot hover" load.
    p.write_text("[vehicle]\nmass_kg = 10.0\nhover_thrust_norm = 0.5\n", encoding="utf-8")
    assert load_vehicle_config(p).effective_hover_thrust_norm() == 0.5
