"""Short bench runs against the real SITL in lockstep, flown with the app's flight
procedures (connect, takeoff, hold / follow, land): valid JSON, finite ratios, the DOB
beats the cascade without integrator on the thesis's sines (machinery, not goals), the
engage moment is the same simulated time in every run, the figure-8 starts at record
time 0, every run lands and disarms."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hexdob_gcs.bench.runs import ENGAGE_AT_S, LOCKSTEP_PERIOD_S, RunSpec, fly
from hexdob_gcs.bench.scenarios import load_scenario
from hexdob_gcs.cli import main

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(300)
def test_short_bench_run_writes_valid_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scn = tmp_path / "short-sines.toml"
    scn.write_text(
        'name = "thesis-sines"\nwind = "thesis-sines"\nduration_s = 8.0\nwarmup_s = 2.0\ntakeoff_s = 11.0\n'
    )
    out = tmp_path / "bench.json"
    rc = main(["bench", "--scenario", str(scn), "--controller", "dob,pid,pid-noi,oracle",
               "--json", str(out)])
    assert rc == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())  # strict JSON: json.loads would accept NaN, so check below
    assert doc["schema"] == "hexdob-gcs-bench/1"
    assert {r["controller"] for r in doc["runs"]} == {"dob", "pid", "pid-noi", "oracle"}
    for r in doc["runs"]:
        assert r["ok"], r["error"]
        for k in ("scenario", "controller", "seed", "rms_xy_m", "max_xy_m", "dhat_rms_err_m_s2",
                  "settle_s", "tilt_max_deg", "saturated"):
            assert k in r
        assert r["seed"] == 0 and r["scenario"] == "thesis-sines"
        assert math.isfinite(r["rms_xy_m"]) and 0.0 < r["rms_xy_m"] < r["max_xy_m"] + 1e-9
        assert r["samples"] >= 590  # 6 s after warm-up at 100 Hz
        assert r["landed"] is True  # the landing procedure after the record disarmed it
    by = {s["controller"]: s for s in doc["summary"]}
    for s in by.values():
        assert math.isfinite(s["ratio_to_pid"]) and math.isfinite(s["ratio_to_oracle"])
    assert by["pid"]["ratio_to_pid"] == pytest.approx(1.0)
    assert by["dob"]["dhat_rms_err_m_s2"] is not None and by["pid"]["dhat_rms_err_m_s2"] is None
    # the machinery works: the DOB beats the same loop without integrator in this wind
    assert by["dob"]["rms_xy_m"] < by["pid-noi"]["rms_xy_m"]
    assert "NaN" not in out.read_text() and "Infinity" not in out.read_text()
    table = capsys.readouterr().out
    assert "thesis-sines" in table and "×pid" in table


@pytest.mark.timeout(300)
def test_a_run_is_the_flight_procedures_engaged_at_a_fixed_simulated_time() -> None:
    scn = dataclasses.replace(load_scenario("steady-5").with_duration(3.0), takeoff_s=10.0, warmup_s=1.0)
    res = asyncio.run(fly(RunSpec(scn, "dob", 2)))
    assert [s["name"] for s in res.steps] == ["takeoff", "hold", "land"]
    assert all(s["completed"] for s in res.steps), res.steps
    assert res.landed is True and res.land_error == ""
    # the controller's first update is one period after the first lockstep state at or
    # past ENGAGE_AT_S after the first state the loop saw (the trigger period), however
    # long arming took in wall time. That first state may be a free-running one from
    # just before the lockstep start, off the lockstep grid: up to one period more.
    assert ENGAGE_AT_S + LOCKSTEP_PERIOD_S - 1e-6 <= res.engage_after_first_s <= ENGAGE_AT_S + 2 * LOCKSTEP_PERIOD_S + 1e-6
    tr = res.trace
    assert tr.t_s[0] == pytest.approx(-scn.takeoff_s, abs=1e-6)
    assert tr.t_s[-1] == pytest.approx(scn.duration_s, abs=0.011)
    assert np.allclose(np.diff(tr.t_s), LOCKSTEP_PERIOD_S, atol=1e-6)
    # Vehicle.takeoff climbed straight up 10 m from where it engaged and holds the top
    start, top = tr.setpoint_ned_m[0], tr.setpoint_ned_m[-1]
    assert top == pytest.approx((start[0], start[1], start[2] - 10.0), abs=1e-9)
    assert abs(start[0]) < 0.05 and abs(start[1]) < 0.05
    assert abs(tr.position_ned_m[-1, 2] - top[2]) < 0.1


@pytest.mark.timeout(300)
def test_a_figure8_run_starts_its_path_at_record_time_zero(tmp_path: Path) -> None:
    f = tmp_path / "fig8-short.toml"
    f.write_text('name = "fig8-short"\nwind = "calm"\npath = "figure8"\nduration_s = 2.0\nwarmup_s = 0.5\n'
                 'takeoff_s = 10.5\n[figure8]\ncenter_ned_m = [0.0, 0.0, -5.0]\n')
    scn = load_scenario(str(f))
    res = asyncio.run(fly(RunSpec(scn, "pid", 0)))
    assert [s["name"] for s in res.steps] == ["takeoff", "path:figure8", "land"] and res.landed
    tr = res.trace
    i0 = int(np.argmin(np.abs(tr.t_s)))
    top = tuple(tr.setpoint_ned_m[i0 - 1])
    for i in range(i0 - 1, len(tr), 25):
        t = float(tr.t_s[i])
        want = scn.path_setpoint(t, top)  # type: ignore[arg-type]
        assert tuple(tr.setpoint_ned_m[i]) == pytest.approx(want.position_ned_m, abs=1e-9), t
    assert tr.setpoint_ned_m[-1, 0] - top[0] == pytest.approx(1.25 * math.sin(tr.t_s[-1]), abs=1e-6)


def test_unknown_controller_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["bench", "--scenario", "calm", "--controller", "dob,pidd"])
    assert rc == 2
    assert "unknown controller 'pidd'" in capsys.readouterr().err
