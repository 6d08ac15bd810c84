"""``hexdob-gcs link probe`` against ArduPilot's own SITL (hexa, loopback TCP): ArduPilot
answers TIMESYNC and the round trip is small and finite. The SITL runs at speedup 10 (its
start-up is 40 s of simulated time): its clock runs 10x the wall clock, which the meter
sees and reports one-way ages unavailable, the RTT (ground clock) still valid. Skipped,
saying why, without the SITL (in the "peers" xdist group, see tests/conftest.py)."""

from __future__ import annotations

import asyncio
import json
import os
import sys
from pathlib import Path
from typing import Any

import pytest

from sitl.peers.common import REPO_ROOT

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


async def test_probe_on_ardupilot_gets_timesync_answers_and_a_small_rtt(ardupilot_factory: Any,
                                                                        tmp_path: Path) -> None:
    ap = await ardupilot_factory(speedup=10.0)
    out = tmp_path / "probe.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])}
    p = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "hexdob_gcs", "link", "probe", "--connect", ap.client_url, "--duration", "5",
        "--timeout", "30", "--json", str(out), cwd=str(REPO_ROOT), env=env,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    so, se = await asyncio.wait_for(p.communicate(), 90.0)
    assert p.returncode == 0, se.decode()
    rep = json.loads(out.read_text())
    q = rep["quality"]
    print(f"ArduPilot probe: rtt {q['rtt_s']}, p95 {q['rtt_p95_s']}, down {q['downlink_s']}, up {q['uplink_s']}, "
          f"jitter {q['jitter_s']}, clock rate {q['vehicle_clock_rate']}, source {q['source']}, "
          f"loss {q['loss_link']}, rates {q['rates_hz']}, note {q['note']!r}, counts {rep['counts']}")
    assert rep["autopilot"] == "ardupilot"
    assert rep["timesync_answered"] and q["timesync_answered"] >= 3
    assert q["rtt_s"] is not None and 0.0 <= q["rtt_s"] < 0.1
    assert q["rtt_p95_s"] is not None and q["rtt_p95_s"] < 0.5
    assert "round trip (TIMESYNC)" in so.decode()
    # its clock runs at the speedup: no one-way ages, and the note says why
    assert q["source"] == "rtt-only" and "x the wall clock" in q["note"], q
    assert q["vehicle_clock_rate"] is not None and q["vehicle_clock_rate"] > 3.0
