"""Both link backends against the real SITL over loopback UDP."""

from __future__ import annotations

import asyncio
import math
import statistics
import time
from typing import Any

import numpy as np
import pytest

from hexdob_gcs import frames
from hexdob_gcs.link import CommandDenied, ConnectTimeout, open_link
from hexdob_gcs.link.flavours import ThrustSemantics
from hexdob_gcs.types import AttitudeTarget, Autopilot, FlightMode, WindTruth
from sitl.launcher import SitlProcess, free_udp_port

LEVEL = AttitudeTarget((1.0, 0.0, 0.0, 0.0), 0.3, 0.0, 0.0, 0.0)


async def _stream(link, target: AttitudeTarget, duration_s: float, rate_hz: float = 50.0) -> None:  # type: ignore[no-untyped-def]
    loop = asyncio.get_running_loop()
    t_end = loop.time() + duration_s
    next_t = loop.time()
    while loop.time() < t_end:
        await link.send_attitude_target(target)
        next_t += 1.0 / rate_hz
        await asyncio.sleep(max(0.0, next_t - loop.time()))


async def test_telemetry_state_accel_and_truth(px4_sitl: SitlProcess, backend: str, open_to: Any) -> None:
    link = await open_to(px4_sitl, backend)
    try:
        assert link.autopilot is Autopilot.PX4
        s1 = await link.next_state(after_t_s=-1.0, timeout_s=2.0)
        s2 = await link.next_state(after_t_s=s1.t_s, timeout_s=2.0)
        assert 0.0 < s2.t_s - s1.t_s < 0.1  # 50 Hz on the vehicle's clock
        assert abs(np.linalg.norm(s2.q_wxyz) - 1.0) < 1e-6
        # on the ground at rest: the inertial acceleration is ~0 (IMU reads -g on z)
        assert np.linalg.norm(s2.accel_ned_m_s2) < 1.0
        got_truth = asyncio.Event()
        remove = link.add_listener(lambda ev: got_truth.set() if isinstance(ev, WindTruth) else None)
        try:
            if link.snapshot.truth is None:
                await asyncio.wait_for(got_truth.wait(), 2.0)  # DEBUG_VECT "WIND_TRUE" at 50 Hz
        finally:
            remove()
        truth = link.snapshot.truth
        assert truth is not None and all(math.isfinite(v) for v in truth.accel_ned_m_s2)
        st = link.link_status
        assert st.connected and st.heartbeat_age_s < 1.5 and st.messages_received > 10
    finally:
        await link.close()


async def test_arm_offboard_attitude_targets_and_hold(px4_sitl: SitlProcess, backend: str, open_to: Any) -> None:
    link = await open_to(px4_sitl, backend)
    try:
        await link.arm()
        assert link.snapshot.status.armed
        await _stream(link, LEVEL, 0.3)
        streaming = asyncio.create_task(_stream(link, LEVEL, 2.0))
        await link.set_mode(FlightMode.OFFBOARD)
        assert link.snapshot.status.mode is FlightMode.OFFBOARD
        # tilt it: the vehicle follows the attitude target
        q = frames.quat_from_euler(math.radians(8.0), 0.0, 0.0)
        tilted = AttitudeTarget(tuple(float(v) for v in q), 0.55, math.radians(8.0), 0.0, 0.0)  # type: ignore[arg-type]
        streaming.cancel()
        await asyncio.gather(streaming, return_exceptions=True)
        await _stream(link, tilted, 1.0)
        st = link.snapshot.state
        assert st is not None
        roll, _, _ = frames.euler_from_quat(st.q_wxyz)
        assert math.degrees(roll) == pytest.approx(8.0, abs=2.5)
        await link.stop_setpoints()
        await link.set_mode(FlightMode.HOLD)
        assert link.snapshot.status.mode is FlightMode.HOLD
    finally:
        await link.close()


async def test_denied_mode_surfaces_the_vehicles_reason(px4_sitl: SitlProcess, backend: str, open_to: Any) -> None:
    link = await open_to(px4_sitl, backend)
    try:
        with pytest.raises(CommandDenied) as info:
            await link.set_mode(FlightMode.POSCTL)  # the SITL has no RC: PX4 refuses
        assert info.value.result == 2
        # the reason is the vehicle's STATUSTEXT, not just "denied"
        assert "Switching to Position is currently not available" in info.value.reason
    finally:
        await link.close()


async def test_offboard_without_setpoints_is_refused_with_a_reason(px4_sitl: SitlProcess, backend: str, open_to: Any) -> None:
    link = await open_to(px4_sitl, backend)
    try:
        await link.arm()
        with pytest.raises(CommandDenied) as info:
            await link.set_mode(FlightMode.OFFBOARD)
        if backend == "pymavlink":
            # the vehicle itself refuses: no setpoint stream
            assert "Offboard is currently not available" in info.value.reason
        else:
            # MAVSDK refuses before asking the vehicle
            assert "send an attitude target before" in info.value.reason
        assert link.snapshot.status.mode is not FlightMode.OFFBOARD
    finally:
        await link.close()


async def test_connect_timeout_says_url_and_what_was_heard(backend: str, open_to: Any) -> None:
    port = free_udp_port()
    url = f"udpin:127.0.0.1:{port}" if backend == "pymavlink" else f"udpin://127.0.0.1:{port}"
    link = open_link(url, backend)
    await link.open()
    try:
        t0 = time.monotonic()
        with pytest.raises(ConnectTimeout) as info:
            await link.wait_vehicle(timeout_s=1.0)
        assert time.monotonic() - t0 < 3.0
        assert str(port) in str(info.value) and "nothing" in str(info.value)
    finally:
        await link.close()


async def test_wrong_target_system_times_out_naming_who_was_heard(px4_sitl: SitlProcess, backend: str, open_to: Any) -> None:
    url = px4_sitl.client_url if backend == "pymavlink" else px4_sitl.mavsdk_url
    link = open_link(url, backend, target_system=42)
    await link.open()
    try:
        with pytest.raises(ConnectTimeout, match=r"1/1|system id 1\b") as info:
            await link.wait_vehicle(timeout_s=1.5)
        assert "system 42" in str(info.value) and "wrong system" in str(info.value)
    finally:
        await link.close()


async def test_ardupilot_flavour_guided_nogps_normalized_thrust(backend: str, open_to: Any) -> None:
    async with SitlProcess(autopilot="ardupilot", wind="calm", seed=1, gcs=False) as sitl:
        link = await open_to(sitl, backend)
        try:
            assert link.autopilot is Autopilot.ARDUPILOT
            # ArduPilot streams nothing until asked: the link asks
            s = await link.next_state(after_t_s=-1.0, timeout_s=5.0)
            assert math.isfinite(s.t_s)
            await link.arm()
            await _stream(link, LEVEL, 0.2)
            await link.set_mode(FlightMode.OFFBOARD)
            assert link.snapshot.status.mode is FlightMode.OFFBOARD
            assert link.heartbeat is not None and link.heartbeat.custom_mode == 20
            assert link.thrust_semantics is ThrustSemantics.NORMALIZED  # type: ignore[attr-defined]
            await link.set_mode(FlightMode.HOLD)
            assert link.heartbeat is not None and link.heartbeat.custom_mode == 5
        finally:
            await link.close()


async def test_lockstep_round_trip_latency(backend: str, open_to: Any) -> None:
    """Send a target, wait for the state it produced: the figure per backend (printed)."""
    async with SitlProcess(lockstep=True, wind="calm", seed=2, gcs=False) as sitl:
        link = await open_to(sitl, backend)
        try:
            st = await link.next_state(-1.0, 5.0)
            rtts: list[float] = []
            for _ in range(300):
                t0 = time.perf_counter()
                await link.send_attitude_target(LEVEL)
                st = await link.next_state(st.t_s, 2.0)
                rtts.append(time.perf_counter() - t0)
            rtts_ms = sorted(1e3 * r for r in rtts[20:])
            med = statistics.median(rtts_ms)
            p99 = rtts_ms[int(0.99 * (len(rtts_ms) - 1))]
            print(f"\n[{backend}] lockstep send->next state: median {med:.2f} ms, p99 {p99:.2f} ms, max {rtts_ms[-1]:.2f} ms")
            assert med < 50.0
        finally:
            await link.close()


async def test_stop_setpoints_lets_the_vehicles_offboard_loss_failsafe_act(
    px4_sitl: SitlProcess, backend: str, open_to: Any
) -> None:
    """After stop_setpoints nothing is sent any more (MAVSDK's 20 Hz resend included), so
    the SITL leaves OFFBOARD by itself after COM_OF_LOSS_T (1 s) and says so."""
    link = await open_to(px4_sitl, backend)
    try:
        await link.arm()
        await _stream(link, LEVEL, 0.3)
        streaming = asyncio.create_task(_stream(link, LEVEL, 1.0))
        await link.set_mode(FlightMode.OFFBOARD)
        await streaming
        if backend == "mavsdk":
            # we stopped calling set_attitude, MAVSDK did not: still OFFBOARD 1.5 s later
            left = await link.hub.wait_heartbeat_where(  # type: ignore[attr-defined]
                lambda hb: hb.mode is not FlightMode.OFFBOARD, 1.5
            )
            assert not left, "MAVSDK's resend should have kept OFFBOARD alive"
        t_stop = time.monotonic()
        await link.stop_setpoints()
        left = await link.hub.wait_heartbeat_where(  # type: ignore[attr-defined]
            lambda hb: hb.mode is not FlightMode.OFFBOARD, 3.0
        )
        assert left, "the vehicle stayed in OFFBOARD: setpoints are still being sent"
        assert 0.7 < time.monotonic() - t_stop < 2.5
        assert link.snapshot.status.mode is FlightMode.HOLD  # the SITL's fallback, not our command
    finally:
        await link.close()


async def test_telemetry_to_send_latency(px4_sitl: SitlProcess, backend: str, open_to: Any) -> None:
    """From the arrival of the message completing a state (pymavlink: the datagram; MAVSDK:
    its callback thread) to our setpoint having been handed to the socket/MAVSDK."""
    link = await open_to(px4_sitl, backend)
    try:
        st = await link.next_state(-1.0, 5.0)
        lat_ms: list[float] = []
        for _ in range(150):  # 3 s at 50 Hz
            st = await link.next_state(st.t_s, 1.0)
            await link.send_attitude_target(LEVEL)
            lat_ms.append(1e3 * (time.monotonic() - link.snapshot.t_mono_s))
        lat_ms.sort()
        med = statistics.median(lat_ms)
        p99 = lat_ms[int(0.99 * (len(lat_ms) - 1))]
        print(f"\n[{backend}] telemetry->send: median {med:.3f} ms, p99 {p99:.3f} ms, max {lat_ms[-1]:.3f} ms")
        assert med < 10.0
    finally:
        await link.close()


async def test_packet_tap_gives_parseable_mavlink_both_ways(px4_sitl: SitlProcess, backend: str, open_to: Any) -> None:
    from hexdob_gcs.link.codec import MavCodec

    link = await open_to(px4_sitl, backend)
    seen: dict[str, set[str]] = {"in": set(), "out": set()}
    rx = MavCodec()
    got_all = asyncio.Event()

    def tap(direction: str, data: bytes) -> None:
        for m in rx.feed(data):
            seen[direction].add(m.get_type())
        if {"HIGHRES_IMU", "DEBUG_VECT", "LOCAL_POSITION_NED", "HEARTBEAT"} <= seen["in"] and seen["out"]:
            got_all.set()

    link.add_packet_listener(tap)
    try:
        await _stream(link, LEVEL, 0.2)
        await asyncio.wait_for(got_all.wait(), 3.0)
        assert "SET_ATTITUDE_TARGET" in seen["out"]
        assert rx.stats.bad_packets == 0
    finally:
        await link.close()
