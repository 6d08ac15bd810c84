"""The in-process engine agrees with the MAVLink lockstep path: same scenario and seed,
RMS error within 2 %, on several winds, for the DOB and the PID cascade.

The MAVLink side is the bench's own :func:`hexdob_gcs.bench.runs.fly` (a fresh SITL
process per run, the pymavlink backend, the app's control loop), shortened for CI: an
8 s take-off and 20 s recorded. Over MAVLink the engage moment moves by a period or two from run to run (the loop's
first state is a free-running one from before the lockstep start, see
``hexdob_gcs.bench.engine.ENGAGE_FIRST_STATE_LAG_S``): the same wind then meets the
flight 10-20 ms later, which alone moves a sharp gust's RMS by a few per cent. The test
finds that shift from the true-disturbance traces of the two flights and flies the
engine at the same engage moment; both figures are printed.

A run whose control loop saw stale telemetry (a stalled
process on a saturated machine: the watchdog levels the vehicle, which changes the
flight) or whose arming outran the engage time is flown again, at most twice, and the
reason is printed.
"""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest

from hexdob_gcs.bench.engine import ENGAGE_FIRST_STATE_LAG_S, EngineOptions, fly_inprocess
from hexdob_gcs.bench.runs import RunResult, RunSpec, fly
from hexdob_gcs.bench.scenarios import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SCENARIOS = ("thesis-sines", "gust-1cos", "dryden-light")  # steady-5: both paths hold it to millimetres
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


def _periods_earlier(mav: RunResult, eng: RunResult, most: int = 3) -> int:
    """How many periods earlier (in plant time) the MAVLink flight's record started."""
    a, b = mav.trace.d_true_m_s2, eng.trace.d_true_m_s2
    n = min(len(a), len(b)) - 2 * most
    best, best_err = 0, float("inf")
    for k in range(-most, most + 1):
        # MAVLink k periods earlier: its sample i is the engine's sample i - k
        err = float(np.mean(np.abs(a[most:most + n] - b[most - k:most - k + n])))
        if err < best_err - 1e-12:
            best, best_err = k, err
    return best


@pytest.mark.timeout(600)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_engine_agrees_with_the_mavlink_lockstep_path(scenario: str) -> None:
    scn = dataclasses.replace(load_scenario(scenario).with_duration(20.0), takeoff_s=8.0)
    for controller in ("dob", "pid"):
        spec = RunSpec(scn, controller, 1)
        mav = _mavlink(spec)
        eng0 = fly_inprocess(spec)
        k = _periods_earlier(mav, eng0)
        eng = eng0 if k == 0 else fly_inprocess(
            spec, options=EngineOptions(engage_lag_s=ENGAGE_FIRST_STATE_LAG_S + 0.01 * k))
        a, b, b0 = mav.metrics.rms_xy_m, eng.metrics.rms_xy_m, eng0.metrics.rms_xy_m
        print(f"{scenario} {controller}: MAVLink {a:.5f} m; in-process at its engage moment "
              f"({k:+d} periods) {b:.5f} m ({100 * (b / a - 1):+.2f} %), at the default one "
              f"{b0:.5f} m ({100 * (b0 / a - 1):+.2f} %)")
        assert b == pytest.approx(a, rel=TOLERANCE), (scenario, controller, a, b)
        assert eng.metrics.max_xy_m == pytest.approx(mav.metrics.max_xy_m, rel=0.05)
        # the same periods (±1 at each end: MAVLink's record time is computed from absolute
        # vehicle time, so a boundary sample can fall on either side in float)
        assert abs(eng.metrics.samples - mav.metrics.samples) <= 2
        # the same wind met at the same moment, and the same recorded flight (to the cm: the
        # procedures' take-off hands over to the hold within a period of the plan's)
        n = min(len(eng.trace), len(mav.trace)) - 1
        rec = mav.trace.t_s[:n] >= 0.0
        assert np.allclose(eng.trace.d_true_m_s2[:n][rec], mav.trace.d_true_m_s2[:n][rec], atol=0.02,
                           equal_nan=True)
        assert np.allclose(eng.trace.position_ned_m[:n][rec], mav.trace.position_ned_m[:n][rec], atol=0.01)
