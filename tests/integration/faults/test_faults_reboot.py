"""The vehicle reboots mid-flight: the bundled SITL process is stopped and a new one starts
on the same ports (``SitlProcess(api_port=..., gcs_port=...)``), as an autopilot that
resets comes back on the same radio.

The app must notice (its clock went back: a reboot event and a take-over), keep the link
(UDP: the new process's source port is learned from its first datagram; the app asks it
who it is again), and refuse to fly again until the operator says so: no target reaches
the new vehicle before :meth:`Vehicle.resume`, and ``hexdob-gcs fly`` exits 5.

Over TCP the vehicle's reboot closes the connection: ArduPilot's real SITL (the process
stopped and started again on the same instance, so the same SERIAL0 port), which the app
reaches with ``tcp:`` and must reconnect to by itself, with backoff.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from typing import Any

import pytest

from hexdob_gcs.api import FlightAborted, TakenOver, connect
from hexdob_gcs.link import open_link
from hexdob_gcs.types import FlightMode, Heartbeat, VehicleInfo, VehicleRebooted
from sitl.launcher import REPO_ROOT, SitlProcess

pytestmark = [pytest.mark.timeout(180)]


async def _fly_and_reboot(faults: Any, resume: bool) -> None:
    first = SitlProcess(wind="calm", seed=7, lockstep=True)
    second = faults.restarted(first)
    assert (second.api_port, second.gcs_port) == (first.api_port, first.gcs_port)
    try:
        await first.start()
        async with connect(first.client_url, clock="lockstep", on_exit="land") as v:
            link: Any = v.link
            targets = faults.TargetTap().attach(link, v.loop)
            await v.takeoff(1.5, settle_s=1.0)
            hold = asyncio.create_task(v.hold(120.0))
            t_before = await faults.vehicle_seconds(link, 2.0)
            rebooted: asyncio.Future[VehicleRebooted] = asyncio.get_running_loop().create_future()
            link.add_listener(lambda ev: rebooted.set_result(ev) if isinstance(ev, VehicleRebooted)
                              and not rebooted.done() else None)
            await first.stop()  # the autopilot resets ...
            await second.start()  # ... and comes back on the same ports
            reboot = await asyncio.wait_for(rebooted, 30.0)
            n_reboot = targets.count
            assert reboot.previous_t_s >= t_before - 0.5 and reboot.new_t_s < reboot.previous_t_s - 1.0
            # the hold ends: the watchdog may have stopped the stream first (no telemetry
            # while the vehicle booted); either way it is a take-over by the reboot now
            with pytest.raises(FlightAborted):
                await asyncio.wait_for(hold, 10.0)
            # the take-over is named by whatever the new vehicle said first: its clock going
            # back ("rebooted") or its heartbeat in its boot mode ("left OFFBOARD for HOLD");
            # the reboot is reported either way
            assert v.taken_over
            assert any(e.kind == "reboot" and "rebooted" in e.text for e in v.events)
            assert any(e.kind == "takeover" for e in v.events)
            assert v.loop.handed_over
            # the link is up with the new vehicle: fresh heartbeats, it was asked who it is
            await faults.wait_event(link, lambda ev: isinstance(ev, Heartbeat), 10.0, "a heartbeat after the reboot")
            if link.vehicle_info is None:
                await faults.wait_event(link, lambda ev: isinstance(ev, VehicleInfo), 10.0, "AUTOPILOT_VERSION again")
            assert link.snapshot.status.mode is not FlightMode.OFFBOARD and not link.snapshot.status.armed
            # nothing flies it: not a target in two seconds of the new vehicle's time ...
            await faults.vehicle_seconds(link, 2.0)
            assert targets.count == n_reboot
            # ... nor when a script asks, until the operator takes it back
            with pytest.raises(TakenOver):
                await v.takeoff(1.0)
            assert targets.count == n_reboot
            print(f"reboot: clock {reboot.previous_t_s:.1f} s -> {reboot.new_t_s:.1f} s; {n_reboot} targets before, "
                  "0 between the reboot and resume()")
            if resume:
                v.resume()
                await v.takeoff(1.0, settle_s=0.5)
                await v.land()
                assert targets.count - n_reboot > 100
        n_after = targets.count - n_reboot  # every target the app sent after the reboot
        assert not targets.bad()
    finally:
        await first.stop()
        await second.stop()
    counts = second.exit_counts()
    assert counts, f"the new SITL logged no exit counts: {second.stderr_text()[-500:]}"
    # the new vehicle heard the app (the link re-learned its address); nothing armed it or
    # reached it armed before resume(); after it, the resumed flight's targets. At most two
    # blind level holds from the telemetry loss (one per LOCKSTEP_LOST_S, 2 s, before the
    # app heard the new vehicle) may have reached its socket on a slow machine.
    assert counts["api_rx_messages"] > 0
    if resume:
        assert counts["arms"] == 1 and 0 < counts["setpoints_armed"] <= counts["setpoints"] <= n_after + 2, counts
    else:
        assert counts["arms"] == 0 and counts["setpoints_armed"] == 0 and counts["setpoints"] <= 2, counts


async def test_a_reboot_in_flight_is_a_take_over_and_nothing_flies_until_the_operator_resumes(faults: Any) -> None:
    await _fly_and_reboot(faults, resume=False)


async def test_after_a_reboot_the_operator_can_resume_and_fly_again(faults: Any) -> None:
    """resume() after checking the rebooted vehicle: the loop follows the new vehicle's
    clock (it starts again from zero) and the app flies it again."""
    await _fly_and_reboot(faults, resume=True)


async def test_fly_exits_5_when_the_vehicle_reboots_in_flight(faults: Any) -> None:
    first = SitlProcess(wind="calm", seed=8, lockstep=True)
    second = faults.restarted(first)
    proc = None
    try:
        await first.start()
        assert first.gcs_url is not None
        async with open_link(first.gcs_url, source_system=255) as gcs:
            await gcs.wait_vehicle(10.0)
            # the app's stop follows this (5 s): room for the new process to boot before it
            assert await gcs.set_param("COM_OF_LOSS_T", 5.0) == pytest.approx(5.0)
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "hexdob_gcs.cli", "fly", "hover", "--connect", first.client_url, "--json",
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=str(REPO_ROOT))

            def flying() -> bool:
                st = gcs.snapshot
                return (st.status.armed and st.status.mode is FlightMode.OFFBOARD and st.state is not None
                        and st.state.position_ned_m[2] < -1.5)

            while not flying():
                await gcs.next_state(gcs.snapshot.state.t_s if gcs.snapshot.state else -1.0, 60.0)
        await first.stop()
        await second.start()
        out, err = await asyncio.wait_for(proc.communicate(), 90.0)
    finally:
        if proc is not None and proc.returncode is None:
            proc.kill()
            await proc.wait()
        await first.stop()
        await second.stop()
    assert proc.returncode == 5, err.decode()[-2000:]
    summary = json.loads(out)
    texts = [f["text"] for f in summary["failsafes"]]
    if any("STOPPED" in t for t in texts) and not any("rebooted" in t for t in texts):
        # the new process took longer to boot than the app's 5 s watchdog: the flight ended
        # as a telemetry loss before the reboot could be seen (a busy machine)
        assert "telemetry lost" in summary["error"], summary["error"]
        print("fly: the watchdog stopped before the rebooted vehicle spoke (slow boot)")
    else:
        # named by whatever the new vehicle said first: its boot mode (a heartbeat) or its
        # clock going back (three position messages on the new timeline)
        assert summary.get("taken_over"), summary.get("error")
        assert any("rebooted" in t or "not asked by the app" in t for t in texts), texts
    counts = second.exit_counts()
    # Nothing flew the rebooted vehicle: it was never armed, and no target reached it armed.
    assert counts and counts["arms"] == 0 and counts["setpoints_armed"] == 0, counts
    # While the telemetry was lost the app sent its level hold blind, in lockstep one every
    # LOCKSTEP_LOST_S (2 s) until its watchdog stop at 5 s: on a slow machine one or two of
    # those can reach the new process between its socket opening and the app hearing it.
    # Once the app has heard it, nothing more (a stream would be many).
    assert counts["setpoints"] <= 2, counts


async def test_ardupilot_reboot_over_tcp_reconnects_with_backoff_and_is_a_take_over(
        ardupilot_factory: Any, faults: Any) -> None:
    first = await ardupilot_factory(speedup=5.0)
    instance = first.instance
    async with connect(first.client_url, controller="pid", on_exit="land", failsafe="configure") as v:
        link: Any = v.link
        targets = faults.TargetTap().attach(link, v.loop)
        await v.takeoff(1.5, settle_s=1.0)
        hold = asyncio.create_task(v.hold(300.0))
        t_before = await faults.vehicle_seconds(link, 1.0)
        rebooted: asyncio.Future[VehicleRebooted] = asyncio.get_running_loop().create_future()
        link.add_listener(lambda ev: rebooted.set_result(ev) if isinstance(ev, VehicleRebooted)
                          and not rebooted.done() else None)
        await first.stop()  # the TCP server goes away with the process ...
        with pytest.raises(FlightAborted):
            await asyncio.wait_for(hold, 30.0)  # telemetry lost, or the reboot: either way it ends
        n_down = targets.count
        await ardupilot_factory(speedup=5.0, instance=instance)  # ... and comes back on the same port
        reboot = await asyncio.wait_for(rebooted, 120.0)
        assert reboot.previous_t_s >= t_before - 0.5 and reboot.new_t_s < reboot.previous_t_s
        assert link._transport.reconnects >= 1  # it reconnected by itself
        assert any(e.kind == "reboot" for e in v.events)
        assert v.taken_over or v.loop.watchdog.name == "STOPPED"
        await faults.wait_event(link, lambda ev: isinstance(ev, Heartbeat), 30.0, "a heartbeat after the reboot")
        await faults.vehicle_seconds(link, 2.0, timeout_s=60.0)
        assert targets.count == n_down, "targets went to the rebooted vehicle"
        assert not link.snapshot.status.armed
        print(f"ArduPilot reboot over TCP: clock {reboot.previous_t_s:.1f} -> {reboot.new_t_s:.1f} s, "
              f"{link._transport.reconnects} reconnect(s), take-over {v.taken_over[:60]!r}")
