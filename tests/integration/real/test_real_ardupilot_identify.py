"""Identify ArduPilot's own attitude loop in flight (its ArduCopter SITL, hexa, calm) and
switch the DOB to it: a mission's identify step, the fit in a worker process, the checks,
the bumpless switch, and a τ that budgets the delay's variation (not the fit's interval
alone, which chose τ = 0.020 s and diverged in a sine wind)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import connect, run_mission
from hexdob_gcs.control.stability import DEFAULT_DELAY_VARIATION, tau_recommended_delay
from hexdob_gcs.flight import autoid
from hexdob_gcs.flight.mission import load_mission

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(300)]

MISSION = """
[mission]
name = "identify-ardupilot"
dob = true
climb_speed_m_s = 1.0

[[step]]
type = "takeoff"
alt_m = 2.0
settle_s = 3.0

[[step]]
type = "identify"
axes = "pitch"
repetitions = 4
apply = true
draws = 60

[[step]]
type = "hold"
duration_s = 8.0

[[step]]
type = "land"
"""


async def test_ardupilot_attitude_loop_identified_in_flight_and_applied(ardupilot_factory: Any,
                                                                         tmp_path: Path) -> None:
    ap = await ardupilot_factory(speedup=2.0, wind="calm")
    path = tmp_path / "identify.toml"
    path.write_text(MISSION, encoding="utf-8")
    mission = load_mission(path)
    cfg = ["configs/controller.toml", "configs/bench/models/ardupilot-model.toml"]
    async with connect(ap.client_url, controller="dob", controller_config=cfg,
                       failsafe="configure") as vehicle:
        steps = await run_mission(vehicle, mission)
        assert all(s.completed for s in steps), [(s.name, s.error) for s in steps]
        (r,) = autoid.results(vehicle)
        assert r.status == "applied", (r.reason, r.checks)
        m = r.models["pitch"]
        # ArduPilot's loop (input shaping ATC_INPUT_TC 0.15 s + rate loop): second order,
        # 5-9 rad/s, critically damped, 20-80 ms of delay at speed-up 2 (seen 28-43 ms)
        assert m["kind"] == "second-order", m
        assert 4.0 < m["params"]["omega_rad_s"] < 10.0 and 0.6 < m["params"]["zeta"] < 1.3, m
        assert 0.020 < m["delay_s"] < 0.080, m
        lo, hi = m["intervals"]["delay_s"]
        assert lo <= m["delay_s"] <= hi and hi - lo < 0.030
        after = r.controller_after
        assert after["kind"] == "second-order"
        assert vehicle.loop.controller.model_delay_s == pytest.approx(m["delay_s"], abs=1e-3)
        # tau budgets the delay varying in flight: at least the margin's tau for
        # DEFAULT_DELAY_VARIATION x the fitted delay left unmodelled
        tau = vehicle.loop.controller.q_tau_s
        assert after["analysis_delay_s"] >= DEFAULT_DELAY_VARIATION * m["delay_s"]
        assert tau >= tau_recommended_delay(DEFAULT_DELAY_VARIATION * m["delay_s"]) - 1e-3
        assert tau < 0.25  # and not the thesis form's slow filter
        hold = steps[2]
        assert hold.rms_err_m < 0.3  # calm air, the identified model flying
        assert not vehicle.link.snapshot.status.armed
