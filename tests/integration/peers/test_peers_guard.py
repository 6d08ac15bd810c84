"""The model guard on ArduPilot's own SITL (hexa): the thesis vehicle's model, given by
hand, does not fit it (the loop rings at the tilt limit); the guard acts within 5 s of
the wind's start (vehicle time) and the hold calms. Skipped, saying why, without the SITL."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import connect
from hexdob_gcs.flight.loop import LoopSample

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(300)]

THESIS_MODEL = Path(__file__).resolve().parents[3] / "configs" / "controller.toml"  # the thesis's F550 hexa


async def test_thesis_model_on_ardupilot_is_caught_within_5_s_of_the_wind(ardupilot_factory: Any) -> None:
    ap = await ardupilot_factory(speedup=5.0, wind="steady-5", params={"GUID_OPTIONS": 8.0})
    rows: list[tuple[float, float, bool, float]] = []  # vehicle time s, error m, DOB on, tau s
    async with connect(ap.client_url, controller="dob", autopilot="ardupilot",
                       controller_config=str(THESIS_MODEL), on_exit="land", failsafe="configure",
                       connect_timeout_s=30.0) as vehicle:
        ctrl = vehicle.loop.controller
        tau0 = ctrl.q_tau_s

        def on_sample(s: LoopSample) -> None:
            if s.diag is not None and s.state is not None and s.engaged:
                p, sp = s.state.position_ned_m, s.setpoint.position_ned_m
                rows.append((s.t_s, math.hypot(p[0] - sp[0], p[1] - sp[1]), s.diag.dob_enabled, ctrl.q_tau_s))

        vehicle.loop.add_sample_listener(on_sample)
        await vehicle.takeoff(3.0, climb_speed_m_s=1.0, settle_s=1.0)
        last = vehicle.loop.last_sample
        assert last is not None
        t_wind = last.t_s
        ap.start_wind(epoch_boot_s=t_wind)
        await vehicle.hold(12.0)
        events = [e.text for e in vehicle.events if e.text.startswith("model guard: ")]
        acted = next((r[0] for r in rows if r[3] != tau0 or not r[2]), math.inf)
        assert acted - t_wind <= 5.0, f"guard acted at {acted - t_wind:+.1f} s from the wind start: {events}"
        assert events and "re-identify" in events[0]
        tail = [r[1] for r in rows if r[0] >= t_wind + 7.0]
        rms = math.sqrt(sum(e * e for e in tail) / len(tail))
        # the cascade alone holds this wind to about 0.014 m (bench --peer ardupilot); the
        # thesis model without the guard swings 0.48 m RMS with the tilt at its limit
        assert rms < 0.05, (rms, events)
        assert vehicle.loop.stats()["invalid_targets"] == 0
        await vehicle.land()
