"""30 % loss and 50 ms ± 20 ms jitter both ways (``loss30-jitter``), in lockstep.

Two flights of the same seed, one over a clean link and one through the proxy with the
profile switched on after the take-off: the bench's link-fault flight
(:func:`hexdob_gcs.bench.linkfaults.fly_link`, thesis-sines hover, ``dob``). In lockstep the
plant waits for the link, so what the faults may change is only what the app does with
what arrives: lost targets and lost states must be recovered by the re-send, and
duplicated, re-sent, late and reordered states must never be taken for new ones. So:

- the hover RMS through the faults is within 2x the clean one (it is about 1x);
- the controller runs once per vehicle time, always on a newer state, one lockstep period
  after the one before (dt = 0.01 s every time): no repeated, stale or skipped state;
- the SITL stepped once per state the loop answered (its steps = targets - the stale
  re-sends it refused to step for), and it did refuse some;
- every state the controller ran on carries the position the vehicle sent for that time.

Decisions are made on the vehicle's clock and on counts; the wall time is only reported.
"""

from __future__ import annotations

import asyncio
import dataclasses
from typing import Any

import pytest

from hexdob_gcs.bench.linkfaults import FlightTap, LinkRunResult, fly_link
from hexdob_gcs.bench.runs import LOCKSTEP_PERIOD_S, RunSpec
from hexdob_gcs.bench.scenarios import load_scenario

pytestmark = [pytest.mark.timeout(900)]

SEED = 3
HOVER_S = 2.5  # recorded hover through the faults (vehicle s): a second of it costs ~10 s of wall


@dataclasses.dataclass
class Flight:
    result: LinkRunResult
    states: Any  # conftest.StateTap
    targets: Any  # conftest.TargetTap
    stale_pieces: int | None = None  # pieces the hub dropped as not newer than the one held


async def _fly(profile: str, faults: Any) -> Flight:
    scn = dataclasses.replace(load_scenario("thesis-sines").with_duration(HOVER_S), warmup_s=0.0)
    taps: dict[str, Any] = {}

    def on_ready(tap: FlightTap) -> None:
        taps["states"] = faults.StateTap().attach(tap.link, tap.controller)
        taps["targets"] = faults.TargetTap().attach(tap.link, tap.loop)
        taps["hub"] = tap.link.hub

    res = await fly_link(RunSpec(scn, "dob", SEED), profile, clock="lockstep", faults_from_s=0.0,
                         on_ready=on_ready, timeout_s=700.0)
    return Flight(res, taps["states"], taps["targets"], getattr(taps["hub"], "stale_pieces", None))


@pytest.fixture(scope="module")
def flights(faults: Any) -> dict[str, Flight]:
    async def both() -> dict[str, Flight]:
        return {"clean": await _fly("clean", faults), "loss30-jitter": await _fly("loss30-jitter", faults)}

    out = asyncio.run(both())
    for name, f in out.items():
        r = f.result
        s = r.loop_stats
        print(f"lockstep {name}: rms {r.metrics.rms_xy_m:.4f} m, max {r.metrics.max_xy_m:.4f} m over "
              f"{HOVER_S:g} s; {r.sim_s:.1f} s simulated in {r.wall_s:.1f} s wall; re-sends {s['lockstep_resends']}, "
              f"watchdog holds {s['watchdog_hold_events']}; SITL stale targets "
              f"{r.sitl_counts.get('lockstep_stale_targets')}; proxy dropped up/down "
              f"{r.proxy_stats['uplink']['dropped_total']}/{r.proxy_stats['downlink']['dropped_total']}, "
              f"reordered {r.proxy_stats['downlink']['reordered']}; stale pieces dropped by the hub {f.stale_pieces}; "
              f"mixed states {len(f.states.mixed())}")
    return out


def test_loss30_jitter_hover_within_twice_the_clean_link(flights: dict[str, Flight]) -> None:
    clean, lossy = flights["clean"].result, flights["loss30-jitter"].result
    assert clean.metrics.samples > 0 and lossy.metrics.samples > 0
    ratio = lossy.metrics.rms_xy_m / clean.metrics.rms_xy_m
    print(f"hover rms through loss30-jitter / clean = {ratio:.3f}")
    assert ratio <= 2.0, (lossy.metrics.rms_xy_m, clean.metrics.rms_xy_m)
    # the faults were really there: frames dropped both ways, states overtaking each other
    p = lossy.proxy_stats
    assert p["uplink"]["dropped"]["loss"] > 0 and p["downlink"]["dropped"]["loss"] > 0
    assert p["downlink"]["reordered"] > 0


def test_the_controller_runs_once_per_vehicle_time_one_period_apart(flights: dict[str, Flight]) -> None:
    for name, f in flights.items():
        calls = f.states.calls
        assert len(calls) > 100, name
        assert not f.states.repeated_or_older(), (name, f.states.repeated_or_older()[:5])
        # lockstep: each state is one period after the one answered before, so dt is the
        # period every time; a re-sent or duplicated state would give 0, a skipped one 0.02
        dts = [round(c[1], 9) for c in calls[1:]]
        steps = [round(b[0] - a[0], 6) for a, b in zip(calls, calls[1:], strict=False)]
        assert set(dts) == {LOCKSTEP_PERIOD_S}, (name, sorted(set(dts))[:10])
        assert set(steps) == {LOCKSTEP_PERIOD_S}, (name, sorted(set(steps))[:10])
        # the loop's own telemetry count agrees: no state ran the controller twice
        assert f.result.loop_stats["controller_errors"] == 0 and f.result.loop_stats["bad_states"] == 0


def test_lockstep_through_the_lossy_link_steps_once_per_answered_state(flights: dict[str, Flight]) -> None:
    lossy = flights["loss30-jitter"].result
    c = lossy.sitl_counts
    assert c, "the SITL logged no exit counts"
    stale = int(c["lockstep_stale_targets"])
    steps = int(c["setpoints"]) - stale
    # every step of the SITL answered a distinct state the loop had: never more steps than
    # answered states (+1: the priming target before the first state), so never a double
    # step; a few answered states did not step (the free-running states still in flight when
    # the priming target started lockstep: their echo is stale; and the last, lost at the end)
    f = flights["loss30-jitter"]
    # the states the loop answered: targets echo their state's time (the priming targets
    # sent before the first state carry the link's own clock, no state's time)
    answered = len({t.time_boot_ms for t in f.targets.targets} & set(f.states.positions))
    assert -10 <= steps - answered <= 1, (steps, answered)
    # lost targets and states were recovered by re-sending: many re-sends, refused as steps
    assert lossy.loop_stats["lockstep_resends"] > 50 and stale > 50
    assert int(c.get("lockstep_idle_periods", 0)) == 0  # the plant never ran on its own
    # every target that left the app was a valid one
    for f in flights.values():
        assert not f.targets.bad(), f.targets.bad()[:3]
    clean = flights["clean"].result
    per_s = {k: r.wall_s / max(r.sim_s, 1e-9) for k, r in (("clean", clean), ("lossy", lossy))}
    print(f"wall time per simulated second: clean {per_s['clean']:.2f} s, loss30-jitter {per_s['lossy']:.2f} s "
          f"(the whole flights, {clean.sim_s:.0f} s simulated each, faults on for the last {HOVER_S:g} s)")


def test_every_state_the_controller_used_is_the_vehicles_state_of_that_time(flights: dict[str, Flight]) -> None:
    """A late position of the step before (reordered by the jitter, or re-sent by the SITL)
    must never be combined with this step's attitude and IMU into this step's state: the hub
    drops a piece not newer than the one it holds (before that fix, ~95 of ~400 faulted
    states carried the previous step's position)."""
    for name, f in flights.items():
        mixed = f.states.mixed()
        assert not mixed, f"{name}: {len(mixed)} of {len(f.states.calls)} states mixed pieces of other times, " \
                          f"e.g. (time ms, times whose position it carried) {mixed[:5]}"
