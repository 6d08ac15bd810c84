"""The in-process engine agrees with the MAVLink lockstep path: same scenario and seed,
RMS error within 2 %, on several winds, for the DOB and the PID cascade.

The MAVLink side is the bench's own :func:`hexdob_gcs.bench.runs.fly` (a fresh SITL
process per run, the pymavlink backend, the app's control loop), shortened for CI: an
8 s take-off and 20 s recorded. A run whose control loop saw stale telemetry (a stalled
process on a saturated machine: the watchdog levels the vehicle, which changes the
flight) or whose arming outran the engage time is flown again, at most twice, and the
reason is printed.
"""

from __future__ import annotations

import asyncio
import dataclasses

import pytest

from hexdob_gcs.bench.engine import fly_inprocess
from hexdob_gcs.bench.runs import RunResult, RunSpec, fly
from hexdob_gcs.bench.scenarios import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SCENARIOS = ("steady-5", "thesis-sines", "gust-1cos", "dryden-light")
TOLERANCE = 0.02


def _mavlink(spec: RunSpec) -> RunResult:
    last = ""
    for _ in range(3):
        try:
            res = asyncio.run(fly(spec))
        except RuntimeError as exc:  # arming/OFFBOARD outran ENGAGE_AT_S on a loaded machine
            last = str(exc)
            print(f"flown again: {exc}")
            continue
        stats = res.loop_stats or {}
        if stats.get("watchdog_hold_events"):
            last = f"watchdog hold in the MAVLink flight: {stats}"
            print(f"flown again: {last}")
            continue
        return res
    pytest.fail(f"no clean MAVLink flight of {spec.scenario.name}/{spec.controller} in 3 tries: {last}")


@pytest.mark.timeout(600)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_engine_agrees_with_the_mavlink_lockstep_path(scenario: str) -> None:
    scn = dataclasses.replace(load_scenario(scenario).with_duration(20.0), takeoff_s=8.0)
    for controller in ("dob", "pid"):
        spec = RunSpec(scn, controller, 1)
        mav = _mavlink(spec)
        eng = fly_inprocess(spec)
        a, b = mav.metrics.rms_xy_m, eng.metrics.rms_xy_m
        print(f"{scenario} {controller}: MAVLink {a:.5f} m, in-process {b:.5f} m ({100 * (b / a - 1):+.2f} %)")
        assert b == pytest.approx(a, rel=TOLERANCE), (scenario, controller, a, b)
        assert eng.metrics.max_xy_m == pytest.approx(mav.metrics.max_xy_m, rel=0.05)
        # the same periods (±1 at the ends: absolute vs relative vehicle time in float)
        assert abs(eng.metrics.samples - mav.metrics.samples) <= 1
