"""The wind in m/s on ArduPilot's own SITL (hexa, steady-5): its EKF3 WIND message (drag
fusion on, EK3_DRAG_* as its simulator suggests) is decoded, and our estimate from d̂ is
within generous bounds of what the SITL was told. Skipped, saying why, without the SITL."""

from __future__ import annotations

from typing import Any

import pytest

from hexdob_gcs.bench.windcheck import fly_ardupilot

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(200)]


async def test_ardupilot_wind_is_decoded_and_ours_is_near_the_truth(ardupilot_binary: Any) -> None:
    r = await fly_ardupilot("steady-5", speedup=5.0, hold_s=10.0)
    st = r["stats"]
    assert st["truth"]["mean_speed_m_s"] == pytest.approx(5.0, abs=0.1)
    assert st["autopilot"] is not None and st["autopilot"]["n"] > 100, "no WIND message decoded"
    assert st["autopilot_vs_truth"] is not None
    ours = st["ours_vs_truth"]
    assert ours["speed_rms_error_m_s"] < 2.5, st
    assert ours["dir_rms_error_deg"] < 20.0, st
