"""The vehicle's own model with ``hexdob-gcs fly`` as a new user runs it (no model file, no
flag), against the bundled SITL over loopback: its default airframe flies the model
shipped for it; an airframe unlike it (another attitude delay: its parameters say so) is
identified on its first flight with the cascade alone holding, the DOB then flies the fit
and it is stored, the next flight flies it from the store with no identify step, and
``--no-identify`` flies the cascade alone. A store file that is not TOML is reported by
name and the flight goes on without it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from sitl.plant_config import airframe_uid, load_plant_config

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

#: The airframe "unlike the shipped model": the default one with 0.17 s of attitude delay
#: (SIM_ATT_DELAY, in the fingerprint) instead of 0.1 s.
UNLIKE = ("--sitl-arg=--attitude-delay-s", "--sitl-arg=0.17")
ARGS = ("ci_hover", "--sitl", "dryden-light", "--seed", "4")


def _steps(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {s["name"]: s for s in summary["steps"]}


def test_the_default_airframe_flies_the_shipped_model(flyh: Any, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HEXDOB_MODEL_STORE", str(tmp_path / "store"))
    code, s, err = flyh.fly_cli(*ARGS)
    assert code == 0, (s.get("error"), err[-2000:])
    assert s["model"]["source"] == "shipped" and s["model"]["path"].endswith(".toml"), s["model"]
    assert "configs/models" in s["model"]["path"]
    assert set(_steps(s)) == {"takeoff", "hold", "land"} and all(st["dob"] for st in s["steps"])
    assert not (tmp_path / "store").exists()  # nothing identified, nothing stored


def test_an_unlike_airframe_is_identified_first_then_flown_from_the_store(
        flyh: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    store = tmp_path / "store"
    monkeypatch.setenv("HEXDOB_MODEL_STORE", str(store))
    key = f"px4-uid-{airframe_uid(load_plant_config(None)):016x}"
    store.mkdir()
    (store / f"{key}.toml").write_text("this is [not toml\n", encoding="utf-8")

    # first flight: the corrupt file is named, the cascade alone holds, the fit is flown and stored
    code, first, err = flyh.fly_cli(*ARGS, *UNLIKE)
    assert code == 0, (first.get("error"), err[-3000:])
    model = first["model"]
    assert model["source"] == "identified" and model["stored_path"] == str(store / f"{key}.toml"), model
    assert any(str(store / f"{key}.toml") in n and "not valid TOML" in n for n in model["notes"]), model
    steps = _steps(first)
    assert not steps["takeoff"]["dob"] and not steps["identify (auto)"]["dob"]
    assert steps["identify (auto)"]["completed"] and steps["hold"]["dob"]
    # checked against the cascade alone before it was stored: the probe hold before the fit
    verdict = model["verdict"]
    assert verdict["kept"] and verdict["dob_rms_m"] <= verdict["limit_m"], verdict
    assert steps["verify (auto)"]["dob"] and steps["verify (auto)"]["completed"]
    assert verdict["cascade_rms_m"] == pytest.approx(steps["identify probe"]["rms_horizontal_error_m"])
    (run,) = first["identify"]
    assert run["status"] == "applied", run["lines"]
    # the 0.17 s the airframe has, not the shipped model's 0.1 s
    assert all(0.14 <= m["delay_s"] <= 0.20 for m in run["models"].values()), run["models"]
    assert steps["hold"]["rms_horizontal_error_m"] < 0.15

    # second flight: from the store, no identify step, the DOB on from the start
    code, second, err = flyh.fly_cli(*ARGS, *UNLIKE)
    assert code == 0, (second.get("error"), err[-2000:])
    assert second["model"]["source"] == "stored" and second["model"]["path"] == str(store / f"{key}.toml")
    assert set(_steps(second)) == {"takeoff", "hold", "land"} and all(st["dob"] for st in second["steps"])
    assert not second.get("identify")
    assert _steps(second)["hold"]["rms_horizontal_error_m"] < 0.15

    # --no-identify on a vehicle the store does not know: the cascade alone, said so
    (store / f"{key}.toml").unlink()
    code, third, err = flyh.fly_cli(*ARGS, *UNLIKE, "--no-identify")
    assert code == 0, (third.get("error"), err[-2000:])
    assert third["model"]["source"] == "cascade" and "--no-identify" in third["model"]["text"]
    assert not any(st["dob"] for st in third["steps"]) and not third.get("identify")
    assert not (store / f"{key}.toml").exists()
