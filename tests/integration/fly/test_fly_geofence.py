"""The geofence on the bundled SITL: at the fence the app stops pushing outwards, holds,
then lands; the breach is in the summary and in the log."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from sitl.launcher import REPO_ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow]

MISSION = """
[mission]
name = "fence-test"
speed_m_s = 2.0
climb_speed_m_s = 1.0

[geofence]
radius_m = 4.0
max_alt_m = 3.0
land_after_s = 2.0

[[step]]
type = "takeoff"
alt_m = 1.5
settle_s = 1.0

[[step]]
type = "goto"
position_ned_m = [15.0, 0.0, -1.5]
timeout_s = 60.0

[[step]]
type = "hold"
duration_s = 5.0

[[step]]
type = "land"
"""


def _fly(tmp_path: Path, *extra: str) -> tuple[int, dict, Path]:
    mission = tmp_path / "fence.toml"
    mission.write_text(MISSION)
    log = tmp_path / "fence.tlog"
    r = subprocess.run([sys.executable, "-m", "hexdob_gcs.cli", "fly", str(mission), "--sitl", "calm",
                        "--controller", "pid", "--log", str(log), "--json", *extra],
                       capture_output=True, text=True, timeout=150, cwd=str(REPO_ROOT), check=False)
    return r.returncode, json.loads(r.stdout), log


def test_fly_goto_beyond_the_fence_holds_at_it_then_lands(tmp_path: Path) -> None:
    code, summary, log = _fly(tmp_path)
    assert code == 5, summary["error"]  # aborted in flight (by the fence), safely landed
    assert "geofence" in summary["error"] and "then landed" in summary["error"]
    gf = summary["geofence"]
    assert gf["radius_m"] == 4.0 and gf["breaches"] and "setpoint held inside the fence" in gf["breaches"][0]
    names = [s["name"] for s in summary["steps"]]
    assert names[:2] == ["takeoff", "goto"] and names[-2:] == ["fence hold", "land"]
    fence_hold, land = summary["steps"][-2:]
    assert fence_hold["completed"] and fence_hold["duration_s"] == pytest.approx(2.0, abs=0.1)
    assert land["completed"]
    # the vehicle never went beyond the fence: read its positions back from the log
    conn = mavutil.mavlink_connection(str(log))
    r_max, marker, text = 0.0, False, False
    while (m := conn.recv_match(blocking=False)) is not None:
        t = m.get_type()
        if t == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1:
            r_max = max(r_max, math.hypot(m.x, m.y))
        elif t == "NAMED_VALUE_FLOAT" and m.name.rstrip("\x00") == "FENCE":
            marker = True
        elif t == "STATUSTEXT" and "geofence" in m.text:
            text = True
    assert marker and text
    assert 3.0 < r_max < 4.0  # it went to the fence (margin 0.5 m) and stopped there


def test_fly_command_line_fence_wins_over_the_mission(tmp_path: Path) -> None:
    code, summary, _ = _fly(tmp_path, "--fence-radius-m", "20", "--fence-max-alt-m", "5")
    assert code == 0, summary["error"]  # the 15 m goto is inside a 20 m fence
    assert summary["geofence"]["radius_m"] == 20.0 and summary["geofence"]["breaches"] == []
