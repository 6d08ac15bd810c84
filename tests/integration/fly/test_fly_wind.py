"""The wind in m/s on the bundled SITL (steady-5): ``fly windfit`` learns the drag from
its circle, and the hold's estimate is near the truth (DEBUG_VECT WIND_VEL); the summary
has the per-step figures and the .tlog the WIND_SPD / WIND_DIR values at 5 Hz."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.tlog import debug_vect_name, iter_tlog

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(120)]


def test_fly_windfit_steady_5_estimates_the_wind(flyh: Any, tmp_path: Path) -> None:
    log = tmp_path / "wind.tlog"
    code, summary, err = flyh.fly_cli("windfit", "--sitl", "steady-5", "--seed", "3", "--log", str(log))
    assert code == 0, (summary.get("error"), err[-2000:])
    wind = summary["wind"]
    hold = next(s for s in wind["steps"] if s["name"] == "hold")
    truth = hold["truth"]
    assert truth["mean_speed_m_s"] == pytest.approx(5.0, abs=0.05)  # the SITL's WIND_VEL arrived
    ours = hold["ours_vs_truth"]
    # measured 0.10 m/s and 3.0° (bench.windcheck, seed 1); generous bounds
    assert ours["speed_rms_error_m_s"] < 0.8, hold
    assert ours["dir_rms_error_deg"] < 12.0, hold
    assert hold["autopilot"] is None  # the bundled SITL has no estimate of its own
    est = wind["estimate"]  # the circle taught it the drag: the SITL's secant at 5 m/s is 0.175 1/s
    assert 0.12 < est["drag_linear_per_s"] + 5.0 * est["drag_quadratic_per_m"] < 0.25, est
    t = [r.msg.time_boot_ms * 1e-3 for r in iter_tlog(log, ("NAMED_VALUE_FLOAT",))
         if debug_vect_name(r.msg) == "WIND_SPD"]
    assert len(t) > 10
    span = t[-1] - t[0]
    assert 5.0 <= (len(t) - 1) / span <= 10.0  # 5-10 Hz of vehicle time
    flyh.record_figure(test="windfit", speed_rms=ours["speed_rms_error_m_s"], dir_rms=ours["dir_rms_error_deg"],
                       wall_s=summary["_wall_s"])
