"""The model guard in flight on the bundled SITL (lockstep, loopback): a DOB whose model
misses the vehicle's attitude delay is caught and calmed within bounded vehicle time;
the right model in the thesis's sines wind is left alone."""

from __future__ import annotations

import math
from typing import Any

import pytest

from hexdob_gcs.api import connect
from hexdob_gcs.flight.loop import LoopSample
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(180)]
DELAY = "0.2"  # s: extra attitude delay of the SITL


class _Record:
    """Per period (vehicle time s): horizontal error (m), DOB on, τ (s)."""

    def __init__(self, vehicle: Any) -> None:
        self.ctrl = vehicle.loop.controller
        self.rows: list[tuple[float, float, bool, float]] = []
        self.remove = vehicle.loop.add_sample_listener(self.on_sample)

    def on_sample(self, s: LoopSample) -> None:
        if s.diag is not None and s.state is not None and s.engaged:
            p, sp = s.state.position_ned_m, s.setpoint.position_ned_m
            self.rows.append((s.t_s, math.hypot(p[0] - sp[0], p[1] - sp[1]), s.diag.dob_enabled,
                              float(self.ctrl.q_tau_s)))

    def rms(self, t_from: float) -> float:
        e = [r[1] for r in self.rows if r[0] >= t_from]
        return math.sqrt(sum(x * x for x in e) / len(e))


def _guard_events(vehicle: Any) -> list[str]:
    return [e.text for e in vehicle.events if e.text.startswith("model guard: ")]


async def test_a_model_that_misses_the_delay_is_caught_and_the_hold_calms() -> None:
    # the SITL's attitude path has 0.2 s of extra delay; the DOB's model (the thesis's,
    # delay_s = 0.1 for its tau) believes 0.1 s: at its tau of 0.096 s the loop rings
    sitl = SitlProcess(wind="steady-5", seed=3, lockstep=True, extra_args=["--attitude-delay-s", DELAY])
    async with sitl, connect(sitl.client_url, clock="lockstep", on_exit="land", failsafe="configure") as vehicle:
        rec = _Record(vehicle)
        tau0 = vehicle.loop.controller.q_tau_s
        await vehicle.takeoff(2.0, settle_s=1.0)
        await vehicle.hold(12.0)
        t_engage = rec.rows[0][0]
        events = _guard_events(vehicle)
        assert events, f"the guard did not act; hold RMS {rec.rms(t_engage):.3f} m"
        changed = next(r[0] for r in rec.rows if r[3] != tau0 or not r[2])
        assert changed - t_engage <= 8.0, events  # vehicle time from the engage
        assert events[0].startswith("model guard: tau ") and "re-identify" in events[0]
        # calm afterwards: the hold over the last 6 s (tau raised, or the cascade alone)
        t_end = rec.rows[-1][0]
        assert rec.rms(t_end - 6.0) < 0.1, (events, rec.rms(t_end - 6.0))
        assert vehicle.loop.stats()["invalid_targets"] == 0
        await vehicle.land()


async def test_the_right_model_in_the_sines_wind_is_left_alone() -> None:
    sitl = SitlProcess(wind="thesis-sines", seed=5, lockstep=True)
    async with sitl, connect(sitl.client_url, clock="lockstep", on_exit="land", failsafe="configure") as vehicle:
        rec = _Record(vehicle)
        tau0 = vehicle.loop.controller.q_tau_s
        await vehicle.takeoff(2.0, settle_s=1.0)
        await vehicle.hold(20.0)
        await vehicle.land()
        assert _guard_events(vehicle) == []
        assert all(r[2] and r[3] == tau0 for r in rec.rows if r[0] < rec.rows[-1][0] - 3.0)  # before the landing
