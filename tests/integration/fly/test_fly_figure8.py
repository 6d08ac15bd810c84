"""A figure-8 mission (the shipped configs/missions/figure8.toml) completes in wind."""

from __future__ import annotations

from typing import Any

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_fly_figure8_completes(flyh: Any) -> None:
    rc, summary, err = flyh.fly_cli("figure8", "--sitl", "fig8-wind", "--seed", "4", timeout_s=150)
    assert rc == 0, f"{summary.get('error')}\n{err[-2000:]}"
    names = [s["name"] for s in summary["steps"]]
    assert names == ["takeoff", "path:figure8", "goto", "land"]
    assert all(s["completed"] for s in summary["steps"])
    path = flyh.step(summary, "path:figure8")
    assert path["duration_s"] == pytest.approx(14.0 * 2.5, abs=0.1)  # 2 laps + ease in/out
    assert path["rms_horizontal_error_m"] < 0.5, path
    assert summary["failsafes"] == []
    flyh.record_figure(test="figure8", rms_m=path["rms_horizontal_error_m"], max_m=path["max_horizontal_error_m"],
                       wall_s=summary["_wall_s"])
