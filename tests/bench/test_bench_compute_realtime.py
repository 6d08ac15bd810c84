"""``bench --compute`` against the bundled SITL in real time: the case flies the flight
procedures on the telemetry clock and reports its figures (machinery: no timing goal is
asserted, the machine may be loaded; the structural facts are)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from hexdob_gcs.cli import main

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(300)
def test_compute_realtime_case_against_the_bundled_sitl(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "compute.json"
    cpus = sorted(os.sched_getaffinity(0))
    placement = "pinned" if len(cpus) >= 2 else "shared"  # CI's 2-core machine: pinned
    rc = main(["bench", "--compute", "--compute-targets", "sitl", "--rates", "100", "--backends", "pymavlink",
               "--compute-placement", placement, "--compute-s", "2", "--soak-s", "0", "--json", str(out)])
    assert rc == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert doc["schema"] == "hexdob-gcs-bench-compute/4" and doc["skipped"] == []
    (case,) = doc["cases"]
    assert "error" not in case, case
    assert case["placement"] == placement
    if placement == "pinned":  # the simulator on the first CPU, the app on the others
        assert case["pinned"] == {"app": cpus[1:], "sim": cpus[:1]}
    assert case["target"] == "sitl" and case["backend"] == "pymavlink"
    assert case["clock"] == "telemetry"  # auto against a real-time vehicle
    # one controller update per new state, never one state twice (the telemetry clock)
    assert case["states_used_twice"] == 0 and case["states_reused"] == 0
    assert case["updates"] > 50 and case["latency_ms"]["n"] > 50
    assert 0.0 < case["latency_ms"]["p50"] <= case["latency_ms"]["p99"] <= case["latency_ms"]["max"]
    # to the send call, then the call itself: the returned figure is the sum, sample by sample
    assert case["latency_returned_ms"]["n"] == case["latency_ms"]["n"] <= case["send_ms"]["n"]
    assert case["send_ms"]["p50"] > 0.0
    assert case["latency_returned_ms"]["p50"] >= case["latency_ms"]["p50"]
    assert 40.0 < case["state_rate_hz"] < 150.0  # the SITL was asked for 100 Hz
    assert case["altitude_m"] == pytest.approx(5.0, abs=0.5) and case["landed"] is True
    assert case["app_peak_mb"] > 10.0 and case["sitl_peak_mb"] > 10.0
    assert math.isfinite(case["cpu_app"]) and case["cpu_app"] > 0.0
    assert f"| sitl | pymavlink | 100 | telemetry | {placement} |" in capsys.readouterr().out
