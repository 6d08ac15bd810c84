"""Blackouts of both directions in flight, through the fault proxy (bundled SITL, lockstep).

The vehicle's own offboard-loss timeout is set to 3 s (PX4 face ``COM_OF_LOSS_T``, over
the SITL's GCS link, which the proxy does not touch) before the app connects, and the
app's watchdog stop follows it (:func:`hexdob_gcs.api.watchdog_stop_for`).

- 2 s: the watchdog levels (hover thrust, no tilt), freezes d̂, never stops the stream,
  and once telemetry is back the controller resumes from the frozen d̂ without a jump in
  d̂ or in the command; the vehicle stays in OFFBOARD and the step completes.
- 5 s: the app stops its stream at 3 s; the vehicle's own failsafe takes it to HOLD; when
  the link returns the app reports the take-over and does not fight it: no target and no
  mode command after the link is back, the mode stays what the failsafe made it.

The blackout starts from a control-loop sample (a vehicle time), so it falls at the same
point of the flight on any machine. In lockstep the plant waits 0.5 s (``--idle-s``)
for a target, then flies on its own, as a real vehicle would during a link outage.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import pytest

from hexdob_gcs import frames
from hexdob_gcs.api import FlightAborted, TakenOver, Vehicle, connect
from hexdob_gcs.flight.loop import LoopSample, Watchdog
from hexdob_gcs.link import open_link
from hexdob_gcs.proxy import FaultProxy
from hexdob_gcs.types import FlightMode, Heartbeat, StatusText
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.timeout(240)]

OFFBOARD_LOSS_S = 3.0


@dataclass
class Rig:
    sitl: SitlProcess
    proxy: FaultProxy
    gcs: Any
    vehicle: Vehicle
    targets: Any  # conftest.TargetTap


@contextlib.asynccontextmanager
async def rig(faults: Any, wind: str, seed: int) -> AsyncIterator[Rig]:
    sitl = SitlProcess(wind=wind, seed=seed, lockstep=True)
    async with sitl, FaultProxy("udpin:127.0.0.1:0", sitl.client_url, "clean", seed=seed,
                                stats_interval_s=0) as proxy:
        assert sitl.gcs_url is not None
        async with open_link(sitl.gcs_url, source_system=255) as gcs:
            await gcs.wait_vehicle(10.0)
            assert await gcs.set_param("COM_OF_LOSS_T", OFFBOARD_LOSS_S) == pytest.approx(OFFBOARD_LOSS_S)
            async with connect(proxy.app_url, clock="lockstep", on_exit="land") as vehicle:
                # the app's stop follows the vehicle's own timeout
                assert vehicle.loop.watchdog_stop_s == pytest.approx(OFFBOARD_LOSS_S)
                targets = faults.TargetTap().attach(vehicle.link, vehicle.loop)
                yield Rig(sitl, proxy, gcs, vehicle, targets)


class Recorder:
    """Every loop sample with the controller's d̂ at that moment; starts a blackout at a
    vehicle time, from inside the sample callback (deterministic on the vehicle clock)."""

    def __init__(self, vehicle: Vehicle, proxy: FaultProxy) -> None:
        self.vehicle = vehicle
        self.proxy = proxy
        self.rows: list[tuple[LoopSample, tuple[float, float]]] = []
        self.blackout_at_t: float | None = None
        self.blackout_s = 0.0
        self.blackout_index: int | None = None
        vehicle.loop.add_sample_listener(self.on_sample)

    def arm(self, at_t_s: float, duration_s: float) -> None:
        self.blackout_at_t, self.blackout_s = at_t_s, duration_s

    def on_sample(self, s: LoopSample) -> None:
        self.rows.append((s, self.vehicle.loop.controller.d_hat_m_s2))
        if (self.blackout_index is None and self.blackout_at_t is not None and math.isfinite(s.t_s)
                and s.t_s >= self.blackout_at_t):
            self.blackout_index = len(self.rows)
            self.proxy.blackout(self.blackout_s, "both")


def _tilt_deg(s: LoopSample) -> float:
    assert s.target is not None
    return math.degrees(frames.tilt_rad(s.target.q_wxyz))


async def test_a_2s_blackout_is_ridden_out_level_with_dhat_frozen_and_resumes_without_a_jump(faults: Any) -> None:
    async with rig(faults, "steady-5", 11) as r:
        v = r.vehicle
        modes: list[FlightMode] = []
        r.gcs.add_listener(lambda ev: modes.append(ev.mode) if isinstance(ev, Heartbeat) else None)
        rec = Recorder(v, r.proxy)
        await v.takeoff(2.0, settle_s=2.0)
        t0 = v.loop.last_sample.t_s  # type: ignore[union-attr]
        rec.arm(t0 + 3.0, 2.0)
        hold = await v.hold(8.0)  # vehicle time: the blackout falls 3 s into it
        assert hold.completed and rec.blackout_index is not None
        rows = rec.rows[rec.blackout_index:]
        levels = [s.watchdog for s, _ in rows]
        first_hold = levels.index(Watchdog.HOLD)
        back = first_hold + levels[first_hold:].index(Watchdog.OK)
        assert Watchdog.STOPPED not in levels
        before = [(s, d) for s, d in rec.rows[:rec.blackout_index + first_hold] if s.diag is not None]
        s_before, d_before = before[-1]
        held = rows[first_hold:back]
        after = [(s, d) for s, d in rows[back:] if s.diag is not None]
        s_after, d_after = after[0]
        # level hover while held: no tilt, the controller's hover thrust; d̂ frozen all along
        hover = v.loop.controller.hover_thrust_norm
        sent = [s for s, _ in held if s.target is not None]
        assert sent, "the watchdog sent no level target while the link was out"
        for s in sent:
            assert _tilt_deg(s) < 1e-6 and s.target is not None and s.target.thrust_norm == pytest.approx(hover)
        assert {d for _, d in held} == {d_before}, "d_hat moved while frozen"
        assert all(s.diag is None for s, _ in held)  # the controller did not run on old data
        # resumed: d̂ continues from the frozen value, the command from where it was
        dd = math.dist(s_after.diag.d_hat_m_s2, d_before)  # type: ignore[union-attr]
        d_step = max(math.dist(a.diag.d_hat_m_s2, b.diag.d_hat_m_s2)  # type: ignore[union-attr]
                     for (a, _), (b, _) in zip(before[-100:], before[-99:], strict=False))
        tilt_jump = abs(_tilt_deg(s_after) - _tilt_deg(s_before))
        print(f"2 s blackout: held {len(held)} periods ({held[-1][0].telemetry_age_s:.2f} s of telemetry age), "
              f"|d_hat after - before| {dd:.4f} m/s2 (largest step per period before {d_step:.4f}), "
              f"tilt {_tilt_deg(s_before):.2f} -> {_tilt_deg(s_after):.2f} deg; "
              f"d_hat {d_before} m/s2; proxy dropped up {r.proxy.stats()['uplink']['dropped']['blackout']} "
              f"down {r.proxy.stats()['downlink']['dropped']['blackout']}")
        assert dd <= max(0.1, 5.0 * d_step), (dd, d_step)
        # the command picks up from where the vehicle drifted to (the position loop's answer
        # to 1.5 s of open-loop flight, not a step of d̂): unsaturated, and as smooth from
        # the first period on as before the blackout
        assert s_after.diag is not None and not s_after.diag.tilt_saturated and _tilt_deg(s_after) < 15.0
        tilts_before = [_tilt_deg(s) for s, _ in before[-100:]]
        tilts_after = [_tilt_deg(s) for s, _ in after[:20]]
        rate_before = max(abs(b - a) for a, b in zip(tilts_before, tilts_before[1:], strict=False))
        rate_after = max(abs(b - a) for a, b in zip(tilts_after, tilts_after[1:], strict=False))
        print(f"   tilt change per period: before <= {rate_before:.3f} deg, after <= {rate_after:.3f} deg; "
              f"position error at resume {math.dist(s_after.state.position_ned_m[:2], s_after.setpoint.position_ned_m[:2]):.3f} m")  # type: ignore[union-attr]
        assert rate_after <= max(1.0, 3.0 * rate_before), (rate_after, rate_before)
        assert tilt_jump < 10.0, tilt_jump
        # the vehicle stayed in OFFBOARD (its own timeout was not reached) and flies on
        assert FlightMode.OFFBOARD in modes and set(modes[modes.index(FlightMode.OFFBOARD):]) == {FlightMode.OFFBOARD}
        st = v.loop.stats()
        assert st["watchdog_hold_events"] >= 1 and st["watchdog_stop_events"] == 0  # (a loaded machine adds holds)
        assert not v.taken_over
        assert not r.targets.bad()
        await v.land()


async def test_a_5s_blackout_leaves_the_vehicle_to_its_failsafe_and_the_app_does_not_fight_it(faults: Any) -> None:
    async with rig(faults, "calm", 12) as r:
        v = r.vehicle
        texts: list[str] = []
        r.gcs.add_listener(lambda ev: texts.append(ev.text) if isinstance(ev, StatusText) else None)
        rec = Recorder(v, r.proxy)
        await v.takeoff(2.0, settle_s=1.0)
        t0 = v.loop.last_sample.t_s  # type: ignore[union-attr]
        rec.arm(t0 + 2.0, 5.0)
        with pytest.raises(FlightAborted, match="telemetry lost"):
            await v.hold(60.0)
        assert v.loop.watchdog is Watchdog.STOPPED
        n_stopped = r.targets.count
        # the vehicle's own failsafe (seen on the GCS link, which the blackout does not touch)
        await faults.wait_mode(r.gcs, (FlightMode.HOLD, FlightMode.LAND), 20.0)
        # the link comes back: the app sees the failsafe's mode and reports a take-over
        mode = await faults.wait_mode(v.link, (FlightMode.HOLD, FlightMode.LAND), 20.0)
        assert "not asked by the app" in v.taken_over and mode.value in v.taken_over
        # (the app's hand-back asked for HOLD into the dead link when it gave up, one short
        # try; from the take-over on it asks for nothing)
        assert v.handed_back is not None and not v.handed_back.confirmed, v.handed_back
        n_cmds = len(r.targets.commands)
        t_back = await faults.vehicle_seconds(v.link, 2.0)  # two seconds of vehicle time with the link up
        assert r.targets.count == n_stopped, "the app sent targets after stopping its stream"
        assert not r.targets.mode_commands_since(n_cmds), "the app changed the mode after the take-over"
        assert r.gcs.snapshot.status.mode in (FlightMode.HOLD, FlightMode.LAND)
        # the report: the app's watchdog, the mode change and the vehicle's own words
        kinds = [(e.kind, e.text) for e in v.failsafes()]
        assert any(k == "watchdog" and "HOLD -> STOPPED" in t for k, t in kinds), kinds
        assert any(k == "takeover" for k, _ in kinds), kinds
        assert any("offboard lost" in t.lower() for t in texts), texts
        with pytest.raises(TakenOver):
            await v.hold(1.0)  # nothing flies until the operator takes it back
        assert r.targets.count == n_stopped
        print(f"5 s blackout: app stopped after {v.loop.watchdog_stop_s:g} s of telemetry age, vehicle in "
              f"{mode.value}; {r.targets.count - n_stopped} targets after the stop; link back by t = {t_back:.1f} s")
    # leaving connect() (on_exit = land) did not touch the failsafe's mode either
    assert not r.targets.mode_commands_since(n_cmds)
