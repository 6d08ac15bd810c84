"""``bench --peer ardupilot`` on ArduPilot's real SITL, one short scenario: the app's DOB
row (the flight procedures on the telemetry clock) and ArduPilot's own GUIDED position
hold, same wind, errors from the EKF and from the simulator's truth, both landed.
Machinery only: the accuracy goals are the benchmark's, not the test's."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hexdob_gcs.bench.peer import APP_COLUMNS
from hexdob_gcs.cli import main
from sitl.peers import find_ardupilot

pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.skipif(find_ardupilot() is None,
                       reason="no ArduPilot SITL binary: set HEXDOB_ARDUPILOT_SITL or install "
                              "../shared/peers/ardupilot/arducopter"),
]


@pytest.mark.timeout(600)
def test_peer_bench_flies_the_app_and_ardupilots_own_hold(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scn = tmp_path / "sine-short.toml"
    scn.write_text('name = "sine-short"\nwind = "sine-5-3"\nduration_s = 6.0\nwarmup_s = 1.0\n'
                   '[hover]\nposition_ned_m = [0.0, 0.0, -4.0]\n')
    out, md = tmp_path / "peer.json", tmp_path / "peer.md"
    rc = main(["bench", "--peer", "ardupilot", "--scenario", str(scn), "--controller", "dob,ardupilot",
               "--peer-speedup", "4", "--json", str(out), "--md", str(md), "--traces", str(tmp_path / "tr")])
    err = capsys.readouterr()
    doc = json.loads(out.read_text())
    assert rc == 0, (err.err[-3000:], [r["error"] for r in doc["runs"]])
    assert doc["schema"] == "hexdob-gcs-bench-peer/1" and doc["config"]["seeded"] is False
    by = {r["controller"]: r for r in doc["runs"]}
    assert set(by) == {"dob", "ardupilot"}
    for row, r in by.items():
        assert r["ok"], (row, r["error"])
        assert r["samples"] > 100 and r["truth_samples"] > 20, r
        for k in ("rms_xy_m", "max_xy_m", "truth_rms_xy_m", "truth_max_xy_m"):
            assert math.isfinite(r[k]) and r[k] >= 0.0, (row, k, r[k])
        assert r["rms_xy_m"] <= r["max_xy_m"] + 1e-9
        # the EKF and the simulator agree on where the vehicle was to within a metre
        assert abs(r["rms_xy_m"] - r["truth_rms_xy_m"]) < 1.0, r
        hold = r["hold_ned_m"]
        assert hold[2] == pytest.approx(-4.0, abs=0.5) and math.hypot(hold[0], hold[1]) < 1.0
        assert r["landed"] is True, r["land_error"]
        assert r["wind_commands"] > 10  # the sine was driven on simulated time
    assert by["dob"]["loop"]["clock"] == "telemetry"
    assert by["dob"]["loop"]["states_reused"] == 0
    # the cascade flew ArduPilot's own tuned gains (PSC_NE_POS_P, PSC_NE_VEL_*), not the config's PX4 ones
    assert by["dob"]["loop"]["xy_gains"] == [1.0, 2.0, 1.0, 0.25]
    for row in by:  # --traces: each run's series
        tr = np.load(tmp_path / "tr" / f"sine-short_{row}_0.npz")
        assert tr["ekf"].shape[1] == 2 and len(tr["ekf"]) > 100 and len(tr["truth"]) > 20
        assert tr["app"].shape == ((len(tr["app"]), len(APP_COLUMNS)) if row == "dob" else (0, len(APP_COLUMNS)))
    app = np.load(tmp_path / "tr" / "sine-short_dob_0.npz")["app"]
    assert np.all(np.isfinite(app[:, APP_COLUMNS.index("d_hat_n_m_s2")]))
    assert np.max(np.abs(app[:, APP_COLUMNS.index("d_hat_n_m_s2")])) > 0.3  # the sine's equivalent acceleration
    assert by["ardupilot"]["rms_xy_m"] < 1.0  # its own position hold in 5 +- 3 m/s
    (s,) = [x for x in doc["summary"] if x["controller"] == "dob"]
    assert s["ratio_to_ardupilot"] is not None and math.isfinite(s["ratio_to_ardupilot"])
    assert "| sine-short | RMS |" in md.read_text()


def test_peer_bench_refuses_a_wind_ardupilot_cannot_fly(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["bench", "--peer", "ardupilot", "--scenario", "thesis-sines"])
    assert rc == 2
    assert "thesis-sines: ArduPilot cannot fly its wind" in capsys.readouterr().err
