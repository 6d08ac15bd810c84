"""The control loop's clock, watchdog and validation rules, on an in-memory link."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import pytest

from hexdob_gcs.flight.clocks import StreamRate
from hexdob_gcs.flight.loop import ControlLoop, LoopSample, Watchdog, level_target, target_problem
from hexdob_gcs.flight.loopstats import LoopCounters
from hexdob_gcs.types import AttitudeTarget, Setpoint


async def _run_until(loop: ControlLoop, pred, timeout_s: float = 5.0) -> LoopSample:  # type: ignore[no-untyped-def]
    task = asyncio.create_task(loop.run())
    try:
        return await loop.wait_for(pred, timeout_s)
    finally:
        loop.stop()
        await asyncio.wait_for(task, 2.0)


def test_app_target_problem() -> None:
    ok = level_target(0.4)
    assert target_problem(ok, tilt_max_deg=30) is None
    assert "non-finite" in (target_problem(AttitudeTarget((math.nan, 0, 0, 0), 0.4, 0, 0, 0), tilt_max_deg=30) or "")
    assert "norm" in (target_problem(AttitudeTarget((2.0, 0, 0, 0), 0.4, 0, 0, 0), tilt_max_deg=30) or "")
    assert "thrust" in (target_problem(level_target(1.2), tilt_max_deg=30) or "")
    tilted = AttitudeTarget((math.cos(math.radians(20)), math.sin(math.radians(20)), 0.0, 0.0), 0.4, 0, 0, 0)
    assert "tilt" in (target_problem(tilted, tilt_max_deg=30) or "")  # 40° tilt


async def test_app_lockstep_vehicle_clock_one_target_per_period(fakes) -> None:  # type: ignore[no-untyped-def]
    FakeLink, FakeController = fakes.FakeLink, fakes.FakeController
    link, ctl = FakeLink(lockstep=True), FakeController()
    loop = ControlLoop(link, ctl, rate_hz=100.0, clock="auto")
    loop.engage()
    samples: list[LoopSample] = []
    loop.add_sample_listener(samples.append)
    await _run_until(loop, lambda s: s.t_s >= 2.0)
    assert loop.clock == "lockstep"
    active = [s for s in samples if s.diag is not None]
    assert len(active) >= 190
    dts = [b.t_s - a.t_s for a, b in zip(active, active[1:], strict=False)]
    assert all(abs(d - 0.01) < 1e-6 for d in dts)  # every period is one plant step
    assert all(abs(dt - 0.01) < 1e-6 for dt in ctl.updates[1:])
    assert ctl.resets == 1
    st = loop.stats()
    assert st["watchdog_hold_events"] == 0 and st["invalid_targets"] == 0
    assert st["latency_ms"]["n"] > 100 and st["latency_ms"]["median"] < 5.0


async def test_app_latency_ends_when_the_link_handed_the_target_on(fakes) -> None:  # type: ignore[no-untyped-def]
    """A link that says when it handed the target to the operating system ends the
    telemetry → target latency there; the rest of its call is ``send_s``, beside it."""
    link, ctl = fakes.FakeLink(lockstep=True), fakes.FakeController()
    link.reports_handoff = True
    loop = ControlLoop(link, ctl, rate_hz=100.0, clock="auto")
    loop.engage()
    samples: list[LoopSample] = []
    loop.add_sample_listener(samples.append)
    await _run_until(loop, lambda s: s.t_s >= 1.0)
    handed = {id(target): t for t, target in link.sent}
    flown = [s for s in samples if s.diag is not None and s.target is not None and math.isfinite(s.latency_s)]
    assert len(flown) >= 90
    for s in flown:
        arrival = s.mono_s - s.telemetry_age_s
        assert s.latency_s == pytest.approx(handed[id(s.target)] - arrival, abs=1e-9)
        assert s.send_s >= 0.0 and arrival + s.latency_s + s.send_s <= s.mono_s + 1e-9
    st = loop.stats()
    assert st["send_ms"]["n"] >= st["latency_ms"]["n"] >= 90


async def test_app_telemetry_clock_flies_each_state_inside_the_links_hook(fakes) -> None:  # type: ignore[no-untyped-def]
    """With a state hook the period runs the moment the link completes a state, before any
    task wakes; each state is flown once, by the hook or (when the loop task was busy) by
    the task, never twice and never skipped."""
    link, ctl = fakes.FakeLink(lockstep=False, free_rate_hz=100.0), fakes.FakeController()
    link.hookable = True
    await link.open()
    try:
        loop = ControlLoop(link, ctl, rate_hz=100.0, clock="telemetry")
        loop.engage()
        samples: list[LoopSample] = []
        loop.add_sample_listener(samples.append)
        await _run_until(loop, lambda s: s.t_s >= 1.0)
    finally:
        await link.close()
    assert link._hook is None  # removed when the loop ended
    flown = [s.t_s for s in samples if s.target is not None]
    assert len(flown) >= 90 and len(set(flown)) == len(flown)  # no state twice
    assert flown == sorted(flown) and all(b - a < 0.015 for a, b in zip(flown, flown[1:], strict=False))
    assert len(ctl.updates) == len(flown)
    # the free-running fake publishes one state per event-loop turn, so the task is always
    # back in next_state by the next one: all but the first states go through the hook
    assert sum(link.sent_in_hook) >= 0.9 * len(flown) and max(link.sent_in_hook) == 1
    assert loop.stats()["states_reused"] == 0


async def test_app_monotonic_clock_deadlines(fakes) -> None:  # type: ignore[no-untyped-def]
    FakeLink, FakeController = fakes.FakeLink, fakes.FakeController
    link, ctl = FakeLink(lockstep=False, free_rate_hz=50.0), FakeController()
    await link.open()
    try:
        loop = ControlLoop(link, ctl, rate_hz=100.0, clock="monotonic")
        loop.engage()
        await _run_until(loop, lambda s: loop.stats()["sent"] >= 80)
        st = loop.stats()
        # absolute deadlines: the median period is the nominal one, not period + overhead
        assert st["period_ms"]["median"] == pytest.approx(10.0, abs=1.5)
        # 100 Hz on 50 Hz telemetry: states are used twice, and counted
        assert st["states_reused"] > 0
    finally:
        await link.close()


async def test_app_auto_picks_telemetry_clock_one_period_per_state(fakes) -> None:  # type: ignore[no-untyped-def]
    """A free-running vehicle: one period per new state, none used twice, and the loop follows
    the vehicle's 50 Hz instead of its configured 100 Hz."""
    FakeLink, FakeController = fakes.FakeLink, fakes.FakeController
    link, ctl = FakeLink(lockstep=False, free_rate_hz=50.0), FakeController()
    await link.open()
    try:
        loop = ControlLoop(link, ctl, rate_hz=100.0, clock="auto")
        loop.engage()
        samples: list[LoopSample] = []
        loop.add_sample_listener(samples.append)
        await _run_until(loop, lambda s: len(ctl.updates) >= 120)
        assert loop.clock == "telemetry"
        used = [s.t_s for s in samples if s.diag is not None]
        assert len(used) == len(set(used))  # no state used twice
        assert all(b > a for a, b in zip(used, used[1:], strict=False))
        st = loop.stats()
        assert st["states_reused"] == 0
        assert st["telemetry_rate_hz"] == pytest.approx(50.0, rel=0.05)
        assert ctl.periods_set and ctl.periods_set[0] == pytest.approx(0.02, rel=0.05)
        assert st["controller_period_s"] == pytest.approx(0.02, rel=0.05)
    finally:
        await link.close()


async def test_app_watchdog_hold_then_stop_latched(fakes) -> None:  # type: ignore[no-untyped-def]
    FakeLink, FakeController = fakes.FakeLink, fakes.FakeController
    link, ctl = FakeLink(lockstep=True), FakeController()
    loop = ControlLoop(link, ctl, rate_hz=100.0, clock="vehicle", watchdog_hold_s=0.3, watchdog_stop_s=1.0)
    loop.engage()
    samples: list[LoopSample] = []
    loop.add_sample_listener(samples.append)
    task = asyncio.create_task(loop.run())
    try:
        await loop.wait_for(lambda s: s.t_s >= 0.5, 5.0)
        link.cut = True
        hold = await loop.wait_for(lambda s: s.watchdog is Watchdog.HOLD, 2.0)
        assert 0.28 <= hold.telemetry_age_s <= 0.45
        assert hold.target is not None and hold.target.thrust_norm == 0.37  # controller.hold_level
        assert ctl.frozen_calls == [True]
        stop = await loop.wait_for(lambda s: s.watchdog is Watchdog.STOPPED, 2.0)
        assert 0.98 <= stop.telemetry_age_s <= 1.2
        assert link.stop_calls == 1
        n_sent = len(link.sent)
        # Telemetry comes back: the stop stays latched, nothing is sent.
        link.cut = False
        link.t_s += 0.01
        await link._publish()
        await loop.wait_for(lambda s: s.watchdog is Watchdog.STOPPED and s.telemetry_age_s < 0.2, 2.0)
        assert len(link.sent) == n_sent
        loop.resume()
        link.t_s += 0.01
        await link._publish()
        ok = await loop.wait_for(lambda s: s.watchdog is Watchdog.OK and s.diag is not None, 2.0)
        assert ok.target is not None
    finally:
        loop.stop()
        await asyncio.wait_for(task, 2.0)
    st = loop.stats()
    assert st["watchdog_hold_events"] == 1 and st["watchdog_stop_events"] == 1


async def test_app_invalid_targets_never_sent(fakes) -> None:  # type: ignore[no-untyped-def]
    FakeLink, FakeController = fakes.FakeLink, fakes.FakeController
    link, ctl = FakeLink(lockstep=True), FakeController()
    loop = ControlLoop(link, ctl, rate_hz=100.0, clock="vehicle", tilt_max_deg=30.0)
    loop.engage()
    ctl.emit_nan = True
    await _run_until(loop, lambda s: s.t_s >= 0.2)
    ctl.emit_nan = False
    ctl.emit_tilt_deg = 50.0
    loop2 = ControlLoop(link, ctl, rate_hz=100.0, clock="vehicle", tilt_max_deg=30.0)
    loop2.engage()
    await _run_until(loop2, lambda s: s.t_s >= 0.4)
    for _, t in link.sent:
        assert target_problem(t, tilt_max_deg=30.0) is None
    assert loop.stats()["invalid_targets"] >= 19 and loop2.stats()["invalid_targets"] >= 19


async def test_app_not_engaged_streams_idle_and_dob_toggle(fakes) -> None:  # type: ignore[no-untyped-def]
    FakeLink, FakeController = fakes.FakeLink, fakes.FakeController
    link, ctl = FakeLink(lockstep=True), FakeController()
    loop = ControlLoop(link, ctl, rate_hz=100.0, clock="vehicle")
    samples: list[LoopSample] = []
    loop.add_sample_listener(samples.append)
    task = asyncio.create_task(loop.run())
    try:
        await loop.wait_for(lambda s: s.t_s >= 0.1, 2.0)
        assert not ctl.updates
        assert all(t.thrust_norm == 0.0 for _, t in link.sent)
        loop.engage()
        loop.set_dob(False)
        await loop.wait_for(lambda s: s.diag is not None, 2.0)
        assert ctl.dob_calls == [False] and ctl.resets == 1
        loop.setpoint = Setpoint((1.0, 0.0, -2.0))
        s = await loop.wait_for(lambda s: s.setpoint.position_ned_m[0] == 1.0, 2.0)
        assert s.engaged
        with pytest.raises(ValueError, match="non-finite"):
            loop.setpoint = Setpoint((math.nan, 0.0, 0.0))
    finally:
        loop.stop()
        await asyncio.wait_for(task, 2.0)


def test_app_loop_argument_checks(fakes) -> None:  # type: ignore[no-untyped-def]
    FakeLink, FakeController = fakes.FakeLink, fakes.FakeController
    link, ctl = FakeLink(), FakeController()
    with pytest.raises(ValueError, match="rate_hz"):
        ControlLoop(link, ctl, rate_hz=400.0)
    with pytest.raises(ValueError, match="clock"):
        ControlLoop(link, ctl, clock="gps")
    with pytest.raises(ValueError, match="hold < stop"):
        ControlLoop(link, ctl, watchdog_hold_s=1.0, watchdog_stop_s=0.5)


async def test_app_stalled_loop_stops_the_stream(fakes) -> None:  # type: ignore[no-untyped-def]
    link, ctl = fakes.FakeLink(lockstep=True), fakes.FakeController()
    loop = ControlLoop(link, ctl, rate_hz=100.0, clock="vehicle", watchdog_stop_s=0.5, watchdog_hold_s=0.2)
    loop.engage()
    link.hang_after = 50
    task = asyncio.create_task(loop.run())
    try:
        await asyncio.wait_for(link.stopped.wait(), 3.0)
        assert link.stop_calls == 1
        assert loop.watchdog is Watchdog.STOPPED
        assert loop.stats()["loop_stalls"] == 1
    finally:
        loop.stop()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def test_app_resume_after_a_hand_over_is_not_a_stall(fakes) -> None:  # type: ignore[no-untyped-def]
    """No send while handed over (a reboot, the pilot) is not the loop stuck: once the
    operator resumes, the stall watchdog counts from the resume, not from the last target
    sent before the hand-over, else it stops the stream the resumed loop is about to send
    (CI: "Switching to Offboard is currently not available" after resume())."""
    link, ctl = fakes.FakeLink(lockstep=True), fakes.FakeController()
    loop = ControlLoop(link, ctl, rate_hz=100.0, clock="vehicle", watchdog_stop_s=0.5, watchdog_hold_s=0.2)
    sent_mono = time.monotonic() - 10.0  # the last target, long before
    loop._last_send_mono = sent_mono
    assert loop._quiet_s(sent_mono + 10.0) == pytest.approx(10.0)  # sending was its job: a stall
    loop.hand_over("the vehicle rebooted")
    assert loop._quiet_s(sent_mono + 10.0) is None  # not its job while handed over
    loop.resume()
    resumed = loop._resumed_mono
    assert resumed >= sent_mono + 10.0 - 1e-3
    assert loop._quiet_s(resumed) == pytest.approx(0.0)
    assert loop._quiet_s(resumed + 0.4) < loop.watchdog_stop_s
    assert loop._quiet_s(resumed + 0.6) > loop.watchdog_stop_s  # and still a stall if it never sends
    await asyncio.gather(*loop._background)  # the hand-over's stop_setpoints


async def test_app_lockstep_late_answer_draws_no_second_target(fakes) -> None:  # type: ignore[no-untyped-def]
    """A plant that answers one target 0.4 s late (a CPU stall) must not get a second one:
    two targets in flight would add a period of delay to the loop for good."""
    link, ctl = fakes.FakeLink(lockstep=True), fakes.FakeController()
    link.stall_at_send, link.stall_s = 60, 0.4
    loop = ControlLoop(link, ctl, rate_hz=100.0, clock="lockstep")
    loop.engage()
    await _run_until(loop, lambda s: s.t_s >= 1.5)
    st = loop.stats()
    assert st["clock"] == "lockstep"
    assert st["watchdog_hold_events"] >= 1 and st["lockstep_resends_suppressed"] >= 1
    assert link.sends_while_pending == 0  # nothing sent while the plant owed an answer


async def test_app_stream_rate_is_the_mean_interval_of_a_jittery_sender(fakes) -> None:  # type: ignore[no-untyped-def]
    """12, 12, 6 ms... (seen from the bundled SITL in real time): the median says 83 Hz, the
    stream is 100 Hz; the controller's period must stay 10 ms. A gap is not part of the rate."""
    ctl = fakes.FakeController()
    rate = StreamRate(ctl, 100.0, LoopCounters(), lambda text: None)  # the telemetry clock's measure
    pattern = [0.012, 0.012, 0.006]
    for i in range(149):
        rate.note(pattern[i % 3])
    rate.note(0.5)  # one gap in the window
    assert rate.rate_hz == pytest.approx(100.0, rel=0.02)
    assert not ctl.periods_set  # within tolerance of the configured 10 ms: no re-discretisation
