"""Safe when the app is gone, proven on ArduPilot's own SITL in a steady 5 m/s wind (PX4: test_apploss_px4.py).

``hexdob-gcs fly`` runs as a subprocess against ArduPilot's and PX4's own SITL
(:mod:`hexdob_gcs.bench.apploss`), and during its hold it is killed (SIGKILL), its link is
cut for good (the fault proxy's endless blackout), or it gets Ctrl-C (SIGINT); a second
MAVLink port watches what the vehicle does on its own. The goals are issue 22's
(:func:`hexdob_gcs.bench.apploss.goals`); windows are short here, the full 60 s figures are
``hexdob-gcs bench --app-loss`` (docs/app-loss.md).

ArduPilot flies the DOB with the model identified from its own data: with the thesis
model its loop oscillates on that vehicle (issue 18), and the last target it leaves behind
is a snapshot of that oscillation (10-19 m before the failsafe's stop, measured).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.bench.apploss import APP_MODE, _skeleton, goals, run_case, table

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(240)]

ROOT = Path(__file__).resolve().parents[3]
IDENTIFIED = ["--controller-config", str(ROOT / "configs/controller.toml"),
              "--controller-config", str(ROOT / "configs/bench/models/ardupilot-identified.toml")]
EVENT_AFTER_S = 8.0
OBSERVE_S = 12.0
TRUTH_HZ = 20.0  # ArduPilotSitl's SIM_STATE rate


def _goals_met(r: dict[str, Any]) -> None:
    print(table([r]))
    assert r["status"] == "ok", (r["error"], r["app_stderr_tail"][-2000:])
    gs = goals(r)
    assert gs and all(g["met"] for g in gs), (gs, r["modes"], r["track"][:12])


async def _ardupilot(case: str, observe_s: float = OBSERVE_S) -> dict[str, Any]:
    return await run_case("ardupilot", case, wind="steady-5", event_after_s=EVENT_AFTER_S, observe_s=observe_s,
                          app_args=["--configure-failsafe", *IDENTIFIED], speedup=5.0)


async def test_ardupilot_app_killed_its_gcs_failsafe_takes_over(ardupilot_binary: Path) -> None:
    r = await _ardupilot("kill")
    _goals_met(r)
    # the check configured the vehicle: FS_GCS_ENABLE 0 -> 1, FS_GCS_TIMEOUT 5 -> 2
    assert r["failsafe_params_before"]["FS_GCS_ENABLE"] == 0.0
    assert r["failsafe_params_after"]["FS_GCS_ENABLE"] == 1.0 and r["failsafe_params_after"]["FS_GCS_TIMEOUT"] == 2.0
    assert "changed FS_GCS_ENABLE: 0 -> 1" in r["app_stderr_tail"]
    assert r["mode_after"] in ("RTL", "LAND") and 1.5 <= r["mode_change_s"] <= 3.0
    # the harness's result is complete, plain JSON and consistent with itself
    keys = _skeleton("ardupilot", "kill", "steady-5", EVENT_AFTER_S, OBSERVE_S, 5.0, [], {}).keys()
    assert set(keys) <= set(r) and json.loads(json.dumps(r, allow_nan=False)) == r
    assert r["app_start_s"] < r["hold_start_s"] < r["event_s"]
    assert r["event_s"] - r["hold_start_s"] == pytest.approx(EVENT_AFTER_S, abs=0.5)
    assert r["mode_at_event"] == APP_MODE["ardupilot"] and r["armed_at_event"] is True
    assert r["position_source"] == "truth" and r["observed_s"] >= OBSERVE_S - 0.2
    assert r["n_position_samples"] >= 0.8 * OBSERVE_S * TRUTH_HZ
    assert r["app_exit_signal"] == "SIGKILL" and 0.0 <= r["app_exit_s"] < 2.0
    assert 0.0 <= r["max_dist_until_own_mode_m"] <= r["max_dist_m"]
    assert r["final_dist_from_event_m"] <= r["max_dist_m"] + 1e-6


async def test_ardupilot_link_cut_for_good_its_gcs_failsafe_takes_over(ardupilot_binary: Path) -> None:
    r = await _ardupilot("blackout")
    _goals_met(r)
    assert r["mode_after"] in ("RTL", "LAND")
    assert r["app_alive_at_end"] or r["app_exit_code"] == 5  # the app itself did not die


async def test_ardupilot_ctrl_c_hands_over_to_brake_before_the_app_exits(ardupilot_binary: Path) -> None:
    r = await _ardupilot("sigint", observe_s=8.0)
    _goals_met(r)
    assert r["mode_after"] == "BRAKE" and r["app_exit_code"] == 130
    assert "vehicle handed back: the vehicle is in its own BRAKE" in r["app_stderr_tail"]
    assert r["height_lost_until_own_mode_m"] < 0.5  # not LOITER's descent on a stick at minimum


async def test_ardupilot_with_its_defaults_take_off_is_refused_naming_the_fix(ardupilot_binary: Path) -> None:
    r = await run_case("ardupilot", "kill", wind="steady-5", event_after_s=EVENT_AFTER_S, observe_s=OBSERVE_S,
                       app_args=IDENTIFIED, speedup=5.0)
    assert r["status"] == "refused" and r["refused"], r["error"]
    assert r["app_exit_code"] == 4 and "FS_GCS_ENABLE=1 FS_GCS_TIMEOUT=2" in r["refusal"]
    assert r["armed_at_event"] is None  # it never flew
