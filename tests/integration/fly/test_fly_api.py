"""The Python API as the README shows it, the loop's clock choice, DOB on/off mid-flight."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import pytest

from hexdob_gcs.api import connect
from hexdob_gcs.flight.loop import LoopSample
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.slow]


async def test_fly_api_readme_example(flyh: Any) -> None:
    async with SitlProcess(wind="thesis-sines", seed=1, lockstep=True) as sitl:
        url = sitl.client_url
        # --- as in the README ---
        async with connect(url) as vehicle:
            await vehicle.takeoff(2.0)
            await vehicle.hold(30)
        # ------------------------
        assert vehicle.loop.clock == "lockstep"  # auto found the lockstep SITL
        hold = vehicle.steps[-1]
        assert hold.completed and hold.duration_s == pytest.approx(30.0, abs=0.05)
        assert hold.rms_err_m < 0.4
        assert not vehicle.loop.running
        flyh.record_figure(test="readme", hold_rms_m=hold.rms_err_m)


async def test_fly_api_auto_clock_free_running_is_telemetry() -> None:
    """A free-running vehicle: auto picks the telemetry clock (asked, not timed), one period
    per new state with none used twice, at the vehicle's 50 Hz stream rate."""
    sitl = SitlProcess(wind="calm", seed=1, lockstep=False, speed=1.0)
    async with sitl, connect(sitl.client_url, rate_hz=100.0) as vehicle:
        samples: list[LoopSample] = []
        vehicle.loop.add_sample_listener(samples.append)
        await vehicle.loop.wait_for(lambda s: len(samples) >= 120, 10.0)
        assert vehicle.loop.clock == "telemetry"
        st = vehicle.loop.stats()
        assert st["states_reused"] == 0
        ts = [s.t_s for s in samples if s.target is not None and s.state is not None]
        assert len(ts) == len(set(ts))
        assert st["telemetry_rate_hz"] == pytest.approx(50.0, rel=0.1)
        assert st["controller_period_s"] == pytest.approx(0.02, rel=0.1)


@pytest.mark.parametrize("rate_hz", [100.0, 250.0])
async def test_fly_api_monotonic_clock_keeps_its_deadlines(rate_hz: float) -> None:
    sitl = SitlProcess(wind="calm", seed=1, lockstep=False, speed=1.0)
    async with sitl, connect(sitl.client_url, rate_hz=rate_hz, clock="monotonic") as vehicle:
        await vehicle.loop.wait_for(lambda s: True, 10.0)
        assert vehicle.loop.clock == "monotonic"
        s0 = vehicle.loop.stats()
        t0 = vehicle.loop.last_sample.mono_s  # type: ignore[union-attr]
        last = await vehicle.loop.wait_for(lambda s: s.mono_s >= t0 + 0.5, 5.0)
        s1 = vehicle.loop.stats()
        # Deadlines, not sleep drift: every slot of the absolute grid is flown, or skipped and
        # counted when the machine held the loop up; none is lost to drift (on a loaded
        # machine the sends alone fall short, the grid does not).
        slots = (s1["sent"] - s0["sent"]) + (s1["missed_deadlines"] - s0["missed_deadlines"])
        assert slots == pytest.approx(rate_hz * (last.mono_s - t0), rel=0.1)
        assert s1["sent"] - s0["sent"] >= 0.5 * rate_hz * (last.mono_s - t0)
        assert s1["period_ms"]["median"] == pytest.approx(1e3 / rate_hz, rel=0.25)


async def test_fly_api_dob_toggle_is_bumpless() -> None:
    sitl = SitlProcess(wind="thesis-sines", seed=3, lockstep=True)
    async with sitl, connect(sitl.client_url, clock="lockstep") as vehicle:
        await vehicle.takeoff(1.5, settle_s=3.0)
        samples: list[LoopSample] = []
        vehicle.loop.add_sample_listener(samples.append)
        hold = asyncio.create_task(vehicle.hold(6.0))
        await vehicle.loop.wait_for(lambda s: len(samples) >= 200, 10.0)
        vehicle.set_dob(False)
        await vehicle.loop.wait_for(lambda s: len(samples) >= 400, 10.0)
        vehicle.set_dob(True)
        await hold
    flying = [s for s in samples if s.diag is not None and s.target is not None]
    assert any(not s.diag.dob_enabled for s in flying) and flying[-1].diag.dob_enabled  # type: ignore[union-attr]
    # At each switch the correction d̂ (here 1-4 m/s²) is ramped in/out: the command
    # u never steps by anything like d̂ between two periods.
    jumps = [math.dist(a.diag.u_m_s2, b.diag.u_m_s2) for a, b in zip(flying, flying[1:], strict=False)]  # type: ignore[union-attr]
    switches = [i for i, (a, b) in enumerate(zip(flying, flying[1:], strict=False))
                if a.diag.dob_enabled != b.diag.dob_enabled]  # type: ignore[union-attr]
    assert len(switches) == 2
    for i in switches:
        d_hat = math.hypot(*flying[i].diag.d_hat_m_s2)  # type: ignore[union-attr]
        assert d_hat > 1.0
        near = max(jumps[max(0, i - 5): i + 60])
        assert near < 0.25 * d_hat, (near, d_hat)
