"""A short bench run against the real SITL in lockstep: valid JSON, finite ratios, and
the DOB beats the cascade without integrator on the thesis's sines (machinery, not goals)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hexdob_gcs.cli import main

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(300)
def test_short_bench_run_writes_valid_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scn = tmp_path / "short-sines.toml"
    scn.write_text(
        'name = "thesis-sines"\nwind = "thesis-sines"\nduration_s = 8.0\nwarmup_s = 2.0\ntakeoff_s = 8.0\n'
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


def test_unknown_controller_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["bench", "--scenario", "calm", "--controller", "dob,pidd"])
    assert rc == 2
    assert "unknown controller 'pidd'" in capsys.readouterr().err
