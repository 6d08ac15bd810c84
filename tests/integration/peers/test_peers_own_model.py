"""The vehicle's own model on ArduPilot's own SITL (hexa), as ``fly`` flies a new user's
first flight: no model given, an empty store: the cascade alone holds (DOB held off), the
identify step in a steady 5 m/s wind fits the attitude loop, the DOB flies the fit with
no guard event and the model is stored under ArduPilot's uid2; the next connection to the
same vehicle flies it from the store. Skipped, saying why, without the SITL."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import connect
from hexdob_gcs.control.stability import DEFAULT_DELAY_VARIATION, tau_recommended_delay
from hexdob_gcs.flight import ownmodel
from hexdob_gcs.flight.loop import LoopSample
from hexdob_gcs.identify.store import ModelStore

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(300)]


async def test_ardupilot_is_identified_from_the_defaults_then_flown_from_the_store(
        ardupilot_factory: Any, tmp_path: Path) -> None:
    ap = await ardupilot_factory(speedup=5.0, wind="steady-5", params={"GUID_OPTIONS": 8.0})
    store = ModelStore(tmp_path / "store")
    errors: list[tuple[float, float]] = []
    opts: dict[str, Any] = {"autopilot": "ardupilot", "on_exit": "land", "failsafe": "configure",
                            "connect_timeout_s": 30.0, "model": "auto", "model_store": store}
    async with connect(ap.client_url, "pymavlink", "dob", **opts) as vehicle:
        choice = vehicle.model_choice
        assert choice.source == "identify" and vehicle.dob_inhibited, choice.text
        assert choice.identity is not None and not choice.identity.weak  # ArduPilot reports uid2
        assert choice.fingerprint.known and "ATC_RAT_RLL_P" in choice.fingerprint.values

        def on_sample(s: LoopSample) -> None:
            if s.diag is not None and s.state is not None and s.engaged:
                p, sp = s.state.position_ned_m, s.setpoint.position_ned_m
                errors.append((s.t_s, math.hypot(p[0] - sp[0], p[1] - sp[1])))

        vehicle.loop.add_sample_listener(on_sample)
        await vehicle.takeoff(3.0, climb_speed_m_s=1.0, settle_s=1.0)
        last = vehicle.loop.last_sample
        assert last is not None
        ap.start_wind(epoch_boot_s=last.t_s)
        run = await ownmodel.identify_now(vehicle)
        assert run.applied, run.lines()
        _assert_ardupilots_loop(vehicle, run)
        assert not vehicle.dob_inhibited and choice.source == "identified"
        assert choice.stored_path == store.path_of(choice.identity.key) and choice.stored_path.is_file()
        t_dob = vehicle.loop.last_sample.t_s
        await vehicle.hold(10.0)
        tail = [e for t, e in errors if t >= t_dob + 3.0]
        rms = math.sqrt(sum(e * e for e in tail) / len(tail))
        assert rms < 0.05, rms  # the cascade alone: about 0.014 m in this wind (bench --peer ardupilot)
        assert not [e.text for e in vehicle.events if e.text.startswith("model guard: ")]
        assert vehicle.loop.stats()["invalid_targets"] == 0
        await vehicle.land()
        assert not vehicle.link.snapshot.status.armed
    async with connect(ap.client_url, "pymavlink", "dob", **opts) as again:
        assert again.model_choice.source == "stored", again.model_choice.text
        assert again.model_choice.path == choice.stored_path and not again.dob_inhibited


def _assert_ardupilots_loop(vehicle: Any, run: Any) -> None:
    """ArduPilot's loop (input shaping ATC_INPUT_TC 0.15 s + its rate loop): second order,
    5-9 rad/s, critically damped, 15-80 ms of delay (40-60 ms seen at speed-up 5), a
    narrow interval; and a τ that budgets the delay's variation in flight (not the fit's
    interval alone, which once chose τ = 0.020 s and diverged in a sine wind)."""
    for ax, m in run.models.items():
        assert m["kind"] == "second-order" and 0.015 <= m["delay_s"] <= 0.08, (ax, m)
        assert 4.0 < m["params"]["omega_rad_s"] < 10.0 and 0.6 < m["params"]["zeta"] < 1.3, (ax, m)
        lo, hi = m["intervals"]["delay_s"]
        assert lo <= m["delay_s"] <= hi and hi - lo < 0.030, (ax, m)
    delay = max(m["delay_s"] for m in run.models.values())
    ctl = vehicle.loop.controller
    after = run.controller_after
    assert after["kind"] == "second-order"
    assert ctl.model_delay_s == pytest.approx(after["model_delay_s"], abs=1e-3)
    assert after["analysis_delay_s"] >= DEFAULT_DELAY_VARIATION * ctl.model_delay_s - 1e-6
    assert ctl.q_tau_s >= tau_recommended_delay(DEFAULT_DELAY_VARIATION * ctl.model_delay_s) - 1e-3
    assert ctl.q_tau_s < 0.25 and ctl.model_delay_s <= delay + 1e-3  # not the thesis form's slow filter
