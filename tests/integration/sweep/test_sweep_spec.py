"""Sweep specs: validation with key paths, counts, --dry-run, seeded random samples,
stable flight keys, and a results file that survives an interrupted write."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from hexdob_gcs.cli import main
from hexdob_gcs.schema import ConfigError
from hexdob_gcs.sweep.spec import load_spec, spec_from_dict
from hexdob_gcs.sweep.store import ResultStore

from .conftest import SMALL_SPEC


def _err(tmp_path: Path, text: str, capsys: pytest.CaptureFixture[str]) -> str:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    assert main(["sweep", str(p), "--dry-run"]) == 2
    return capsys.readouterr().err


def test_dry_run_prints_the_count_and_flies_nothing(small_spec: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["sweep", str(small_spec), "--dry-run", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "sweep 'small': 8 flights" in err and "controller.q_tau_s (2): 0.07, 0.12" in err
    assert "dry run: 8 flights would be flown" in err
    assert not out.exists()


def test_the_shipped_specs_validate() -> None:
    root = Path(__file__).resolve().parents[3] / "configs" / "sweeps"
    assert load_spec(root / "tau-delay.toml").count() == 1000
    heavy = load_spec(root / "tune-heavy.toml")
    assert {f.plant_cfg.vehicle.mass_kg for f in heavy.flights()} == {5.5, 6.0}
    assert {f.plant_cfg.attitude.attitude_delay_s for f in heavy.flights()} == {0.17}


@pytest.mark.parametrize(("text", "want"), [
    (SMALL_SPEC.replace("attitude_delay_s =", "attitude_delay ="),
     "grid.plant.attitude.attitude_delay: unknown key; allowed keys here are: attitude_delay_s"),
    (SMALL_SPEC.replace("seeds = 2", "sedes = 2"), "sweep.sedes: unknown key"),
    (SMALL_SPEC + "\n[grd]\n", "grd: unknown table; allowed: sweep, grid, random, tune"),
    (SMALL_SPEC.replace("[0.1, 0.15]", "[0.1, 3.0]"),
     "grid.plant.attitude.attitude_delay_s[1]: 3.0 is out of range; allowed [0.0, 2.0]"),
    (SMALL_SPEC.replace("q_tau_s = [0.07, 0.12]", "q_tau_s = 0.07"),
     "grid.controller.q_tau_s: expected a non-empty array of values"),
    (SMALL_SPEC.replace('controllers = ["dob"]', 'controllers = ["dobb"]'),
     "sweep.controllers[0]: unknown controller 'dobb'"),
    (SMALL_SPEC.replace('scenarios = ["dryden-light"]', 'scenarios = ["dryden-heavy"]'),
     "sweep.scenarios[0]: unknown scenario 'dryden-heavy'"),
    (SMALL_SPEC + "\n[grid.plant.vehicle]\nmass_kg = [12.0]\n", "cannot lift 12.0 kg"),
])
def test_bad_specs_name_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, want: str) -> None:
    err = _err(tmp_path, text, capsys)
    assert want in err, err
    assert "Traceback" not in err


def test_random_samples_are_seeded() -> None:
    raw = {"sweep": {"name": "r", "seeds": 1, "scenarios": ["calm"]},
           "random": {"samples": 20, "seed": 3,
                      "controller": {"q_tau_s": {"low": 0.05, "high": 0.3, "log": True}},
                      "plant": {"vehicle": {"mass_kg": {"low": 3.5, "high": 5.0}},
                                "sensors": {"accel_noise_m_s2": [0.02, 0.05]}}}}
    a, b = spec_from_dict(raw).points(), spec_from_dict(raw).points()
    assert a == b and len(a) == 20
    assert all(0.05 <= p["controller.q_tau_s"] <= 0.3 and 3.5 <= p["plant.vehicle.mass_kg"] <= 5.0 for p in a)
    assert {p["plant.sensors.accel_noise_m_s2"] for p in a} == {0.02, 0.05}
    raw["random"]["seed"] = 4
    assert spec_from_dict(raw).points() != a
    with pytest.raises(ConfigError, match=r"random.controller.q_tau_s.high: .* must be above low"):
        raw["random"]["controller"]["q_tau_s"] = {"low": 0.3, "high": 0.1}
        spec_from_dict(raw)


def test_flight_keys_are_stable_and_say_what_flies(small_spec: Path, tmp_path: Path) -> None:
    keys = [f.key for f in load_spec(small_spec).flights()]
    assert len(set(keys)) == 8
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(small_spec, elsewhere / "copy.toml")
    assert [f.key for f in load_spec(elsewhere / "copy.toml").flights()] == keys
    longer = tmp_path / "longer.toml"
    longer.write_text(SMALL_SPEC.replace("duration_s = 4.0", "duration_s = 5.0"))
    assert not set(keys) & {f.key for f in load_spec(longer).flights()}
    reordered = tmp_path / "reordered.toml"
    reordered.write_text(SMALL_SPEC.replace("[0.07, 0.12]", "[0.12, 0.07]"))
    assert set(keys) == {f.key for f in load_spec(reordered).flights()}


def test_store_drops_a_half_written_line_and_appends_after_it(tmp_path: Path) -> None:
    p = tmp_path / "flights.jsonl"
    p.write_text(json.dumps({"key": "a", "metrics": {"rms_xy_m": 1.0}}) + "\n" + '{"key": "b", "metr')
    st = ResultStore(tmp_path)
    assert "a" in st and "b" not in st and st.dropped_lines == 1
    st.append({"key": "c", "metrics": {"rms_xy_m": float("inf")}})
    st.close()
    again = ResultStore(tmp_path)
    assert set(again.records) == {"a", "c"}
    assert again.records["c"]["metrics"]["rms_xy_m"] is None  # strict JSON: inf -> null
