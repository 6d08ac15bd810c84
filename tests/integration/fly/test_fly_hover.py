"""Hover in the thesis's sines wind: the DOB beats the PID by at least 2x, per backend;
the flight's .tlog is read back with pymavlink and holds d̂."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SEED = "7"


@pytest.fixture(scope="module")
def pymavlink_flights(tmp_path_factory: pytest.TempPathFactory, flyh: Any) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("hover")
    out: dict[str, Any] = {}
    for ctl in ("dob", "pid"):
        log = d / f"{ctl}.tlog"
        out[ctl] = (*flyh.fly_cli("ci_hover", "--sitl", "thesis-sines", "--seed", SEED, "--controller", ctl,
                             "--log", str(log)), log)
    return out


def _check_pair(flyh: Any, flights: dict[str, Any], backend: str) -> None:
    step, record_figure = flyh.step, flyh.record_figure
    rms = {}
    for ctl in ("dob", "pid"):
        rc, summary, err = flights[ctl][:3]
        assert rc == 0, f"{ctl}: exit {rc}: {summary.get('error')}\n{err[-2000:]}"
        assert all(s["completed"] for s in summary["steps"]), summary["steps"]
        assert summary["failsafes"] == [], summary["failsafes"]
        assert summary["loop"]["invalid_targets"] == 0
        rms[ctl] = step(summary, "hold")["rms_horizontal_error_m"]
        record_figure(test="hover", backend=backend, controller=ctl, seed=SEED,
                      hold_rms_m=rms[ctl], hold_max_m=step(summary, "hold")["max_horizontal_error_m"],
                      wall_s=summary["_wall_s"], vehicle_s=summary["loop"]["elapsed_vehicle_s"],
                      latency_ms=summary["loop"]["latency_ms"], jitter_ms=summary["loop"]["jitter_ms"])
    loops = {ctl: {k: flights[ctl][1]["loop"].get(k) for k in (
        "clock", "telemetry_rate_hz", "controller_period_s", "rate_changes", "deadline_fallbacks",
        "burst_states", "missed_deadlines", "watchdog_hold_events", "latency_ms")} for ctl in ("dob", "pid")}
    assert rms["dob"] * 2.0 <= rms["pid"], (f"{backend}: DOB {rms['dob']:.3f} m vs PID {rms['pid']:.3f} m; "
                                           f"loops {loops}; DOB stderr: {flights['dob'][2][-1500:]}")


def test_fly_hover_dob_beats_pid_pymavlink(pymavlink_flights: dict[str, Any], flyh: Any) -> None:
    _check_pair(flyh, pymavlink_flights, "pymavlink")
    dob = pymavlink_flights["dob"][1]
    assert dob["sitl"]["lockstep"] is True and dob["loop"]["clock"] == "lockstep"
    # the DOB's estimate tracks the true disturbance of the SITL
    assert flyh.step(dob, "hold")["dhat_rms_error_vs_truth_m_s2"] < 0.5


def test_fly_hover_tlog_read_back_with_pymavlink(pymavlink_flights: dict[str, Any], flyh: Any) -> None:
    rc, summary, _, log = pymavlink_flights["dob"]
    assert rc == 0
    path = Path(log)
    conn = mavutil.mavlink_connection(str(path))
    dhat, wind, targets, imu = [], [], 0, 0
    while True:
        m = conn.recv_match(blocking=False)
        if m is None:
            break
        t = m.get_type()
        if t == "DEBUG_VECT":
            name = m.name.rstrip("\x00") if isinstance(m.name, str) else m.name.decode().rstrip("\x00")
            if name == "DHAT":
                dhat.append(m)
            elif name == "WIND_TRUE":
                wind.append(m)
        elif t == "SET_ATTITUDE_TARGET":
            targets += 1
            assert m.get_srcSystem() == 245
        elif t == "HIGHRES_IMU":
            imu += 1
            assert m.get_srcSystem() == 1
    assert len(dhat) > 2000 and targets > 2000 and imu > 2000 and wind
    # stamped with vehicle time: the DHAT times span the flight's vehicle time
    span = (dhat[-1].time_usec - dhat[0].time_usec) / 1e6
    steps = summary["steps"]
    # engaged (d̂ logged) from the take-off to the touchdown; then minimum thrust until disarmed
    flown = steps[-1]["touchdown_t_s"] - steps[0]["t_start_s"]
    assert steps[-1]["t_start_s"] + steps[-1]["duration_s"] > steps[-1]["touchdown_t_s"]
    assert span == pytest.approx(flown, abs=0.1)
    assert dhat[0].time_usec / 1e6 == pytest.approx(steps[0]["t_start_s"], abs=0.05)
    # d̂ in the log is the estimate the summary saw
    hold = flyh.step(summary, "hold")
    assert max((m.x ** 2 + m.y ** 2) ** 0.5 for m in dhat) == pytest.approx(
        max(s["dhat_max_m_s2"] for s in summary["steps"]), rel=1e-3)
    assert hold["dhat_max_m_s2"] > 1.0  # the wind is there, and d̂ saw it


def test_fly_hover_dob_beats_pid_mavsdk(flyh: Any) -> None:
    flights = {ctl: flyh.fly_cli("ci_hover", "--sitl", "thesis-sines", "--seed", SEED, "--controller", ctl,
                            "--backend", "mavsdk", timeout_s=110.0) for ctl in ("dob", "pid")}
    _check_pair(flyh, flights, "mavsdk")
    assert flights["dob"][1]["sitl"]["lockstep"] is False


def test_fly_hover_log_csv_export(pymavlink_flights: dict[str, Any], tmp_path: Path) -> None:
    import csv

    from hexdob_gcs.cli import main

    log = pymavlink_flights["dob"][3]
    out = tmp_path / "hover.csv"
    assert main(["log", "csv", str(log), "-o", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) > 2000
    flying = [r for r in rows if r["wind_true_n_m_s2"]]
    assert flying and all(r["dhat_n_m_s2"] for r in rows)
