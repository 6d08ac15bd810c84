"""The pymavlink backend against a real MAVLink peer over loopback UDP."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
import pytest

from hexdob_gcs import frames
from hexdob_gcs.link import CommandDenied, ConnectTimeout, TelemetryTimeout, open_link
from hexdob_gcs.link.flavours import ThrustSemantics
from hexdob_gcs.link.pymavlink_link import PymavlinkLink
from hexdob_gcs.types import AttitudeTarget, Autopilot, FlightMode, VehicleState, WindTruth

G = frames.GRAVITY_M_S2


async def _connected(peer_factory: Any, **peer_kw: Any) -> tuple[PymavlinkLink, Any]:
    peer = await peer_factory(**peer_kw)
    link = open_link("udpin:127.0.0.1:0")
    assert isinstance(link, PymavlinkLink)
    await link.open()
    peer.gcs_addr = link.local_address
    peer.heartbeat()
    await link.wait_vehicle(timeout_s=2.0)
    return link, peer


async def test_connects_detects_px4_and_sends_gcs_heartbeats(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    try:
        assert link.autopilot is Autopilot.PX4
        hb = await peer.wait_for("HEARTBEAT", timeout_s=2.5)
        assert (hb.type, hb.get_srcSystem(), hb.get_srcComponent()) == (6, 245, 190)
        assert link.link_status.connected
        assert link.link_status.heartbeat_age_s < 1.0
    finally:
        await link.close()


async def test_state_on_vehicle_clock_with_inertial_accel_and_truth(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    events: list[Any] = []
    link.add_listener(events.append)
    try:
        roll = math.radians(20.0)
        # hovering at 20° roll: the IMU reads the thrust only, -T along body z
        f_frd = (0.0, 0.0, -G / math.cos(roll))
        peer.telemetry(1.25, roll_rad=roll, accel_frd=f_frd)
        st = await link.next_state(after_t_s=-1.0, timeout_s=1.0)
        assert st.t_s == pytest.approx(1.25)
        assert st.position_ned_m == (1.0, 2.0, -3.0)
        assert st.velocity_ned_m_s == pytest.approx((0.1, 0.2, 0.3))
        expected = frames.inertial_accel_from_imu(st.q_wxyz, f_frd)
        assert np.allclose(st.accel_ned_m_s2, expected, atol=1e-5)
        # tilted thrust accelerates the vehicle sideways (east, positive roll), not vertically
        assert st.accel_ned_m_s2[1] == pytest.approx(G * math.tan(roll), rel=1e-4)
        assert abs(st.accel_ned_m_s2[2]) < 1e-4
        peer.telemetry(1.26)
        st2 = await link.next_state(after_t_s=st.t_s, timeout_s=1.0)
        assert st2.t_s == pytest.approx(1.26)
        snap = link.snapshot
        assert snap.truth is not None and snap.truth.accel_ned_m_s2 == (0.5, -0.25, 0.0)
        assert any(isinstance(e, VehicleState) for e in events)
        assert any(isinstance(e, WindTruth) for e in events)
        with pytest.raises(TelemetryTimeout, match="no new vehicle state after t=1.260"):
            await link.next_state(after_t_s=st2.t_s, timeout_s=0.2)
    finally:
        await link.close()


async def test_only_the_target_system_is_used(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    intruder = await peer_factory(system=2)
    intruder.gcs_addr = link.local_address
    try:
        peer.telemetry(1.0)
        await link.next_state(-1.0, 1.0)
        intruder.telemetry(5.0)
        intruder.heartbeat()
        with pytest.raises(TelemetryTimeout):
            await link.next_state(after_t_s=1.0, timeout_s=0.3)
        assert link.snapshot.state is not None and link.snapshot.state.t_s == pytest.approx(1.0)
    finally:
        await link.close()


async def test_connect_timeout_says_what_was_heard(peer_factory: Any) -> None:
    link = open_link("udpin:127.0.0.1:0", target_system=7)
    await link.open()
    try:
        with pytest.raises(ConnectTimeout, match="nothing was received"):
            await link.wait_vehicle(timeout_s=0.3)
        peer = await peer_factory(system=1)
        peer.gcs_addr = link.local_address  # type: ignore[attr-defined]
        peer.heartbeat()
        with pytest.raises(ConnectTimeout) as info:
            await link.wait_vehicle(timeout_s=0.3)
        msg = str(info.value)
        assert "system 7 component 1" in msg and "udpin:127.0.0.1:0" in msg
        assert "from 1/1" in msg and "wrong system id? pass --system-id" in msg
    finally:
        await link.close()


async def test_arm_and_mode_change_and_denial_with_reason(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    try:
        await link.arm()
        assert link.snapshot.status.armed
        await link.set_mode(FlightMode.HOLD)
        assert link.snapshot.status.mode is FlightMode.HOLD
        peer.deny_modes[0x00060000] = "Offboard: no setpoints streaming"
        with pytest.raises(CommandDenied) as info:
            await link.set_mode(FlightMode.OFFBOARD)
        assert info.value.result == 2
        assert "Offboard: no setpoints streaming" in str(info.value)
        cmd = await peer.wait_for("COMMAND_LONG", pred=lambda m: m.command == 176 and int(m.param2) == 6)
        assert cmd.param1 == 129.0  # custom mode + armed
        await link.disarm(force=True)
        d = await peer.wait_for("COMMAND_LONG", pred=lambda m: m.command == 400 and m.param1 == 0)
        assert d.param2 == 21196.0
        assert not link.snapshot.status.armed
    finally:
        await link.close()


async def test_unanswered_command_retries_four_times_then_says_so(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    peer.ack_commands = False
    try:
        with pytest.raises(CommandDenied, match="no COMMAND_ACK after 4 tries"):
            await link.arm()
        tries = [m for m in peer.received if m.get_type() == "COMMAND_LONG" and m.command == 400]
        assert [m.confirmation for m in tries] == [0, 1, 2, 3]
    finally:
        await link.close()


async def test_attitude_target_is_sent_clean_and_nan_is_refused(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    try:
        q = frames.quat_from_euler(0.1, -0.05, 0.3)
        await link.send_attitude_target(AttitudeTarget(tuple(2.0 * q), 1.4, 0.1, -0.05, 0.3))  # type: ignore[arg-type]
        m = await peer.wait_for("SET_ATTITUDE_TARGET")
        assert m.type_mask == 7 and (m.target_system, m.target_component) == (1, 1)
        assert np.allclose(m.q, q, atol=1e-6)  # normalized
        assert m.thrust == 1.0  # clipped to [0, 1]
        with pytest.raises(ValueError, match="non-finite"):
            await link.send_attitude_target(AttitudeTarget((1.0, 0.0, 0.0, 0.0), float("nan"), 0, 0, 0))
    finally:
        await link.close()


async def test_sequence_gaps_and_junk_show_in_link_status(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    try:
        peer.mav.seq = (peer.mav.seq + 5) % 256  # five packets "lost" on the way
        peer.send_raw(b"\x01\x02garbage\x03")
        peer.telemetry(2.0)
        await link.next_state(-1.0, 1.0)
        st = link.link_status
        assert st.packets_lost == 5
        assert st.messages_received >= 4
        assert link.codec.stats.garbage_bytes > 0  # type: ignore[attr-defined]
    finally:
        await link.close()


async def test_ardupilot_flavour_streams_and_normalized_thrust(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory, autopilot=3)
    try:
        assert link.autopilot is Autopilot.ARDUPILOT
        req = await peer.wait_for("COMMAND_LONG", pred=lambda m: m.command == 511 and int(m.param1) == 105)
        assert req.param2 == pytest.approx(10000.0)  # 100 Hz, the default loop rate
        await peer.wait_for("PARAM_REQUEST_READ", pred=lambda m: m.param_id == "GUID_OPTIONS")
        await link.set_mode(FlightMode.OFFBOARD)
        assert peer.params["GUID_OPTIONS"] == 8.0
        assert peer.custom_mode == 20  # GUIDED_NOGPS
        assert link.snapshot.status.mode is FlightMode.OFFBOARD
        assert link.thrust_semantics is ThrustSemantics.NORMALIZED
        await link.set_mode(FlightMode.HOLD)
        assert peer.custom_mode == 5  # LOITER
    finally:
        await link.close()


async def test_ardupilot_refuses_offboard_when_told_not_to_touch_params(peer_factory: Any) -> None:
    peer = await peer_factory(autopilot=3)
    link = open_link("udpin:127.0.0.1:0", set_guid_options=False)
    await link.open()
    peer.gcs_addr = link.local_address  # type: ignore[attr-defined]
    peer.heartbeat()
    try:
        await link.wait_vehicle(2.0)
        with pytest.raises(CommandDenied, match="climb rate"):
            await link.set_mode(FlightMode.OFFBOARD)
        assert peer.custom_mode == 0
    finally:
        await link.close()


async def test_packet_listener_sees_both_directions(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    seen: list[tuple[str, bytes]] = []
    link.add_packet_listener(lambda d, b: seen.append((d, b)))
    try:
        peer.telemetry(3.0)
        await link.next_state(-1.0, 1.0)
        await link.send_attitude_target(AttitudeTarget((1.0, 0.0, 0.0, 0.0), 0.5, 0, 0, 0))
        assert {d for d, _ in seen} == {"in", "out"}
        assert all(b[0] == 0xFD for _, b in seen)
    finally:
        await link.close()


async def test_without_highres_imu_states_still_come_with_zero_accel(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    try:
        t = 1.0
        for _ in range(40):  # 0.8 s of vehicle time, position and Euler attitude only
            ms = int(round(t * 1000))
            peer.send(peer.mav.local_position_ned_encode(ms, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0))
            peer.send(peer.mav.attitude_encode(ms, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
            t += 0.02
        st = await link.next_state(-1.0, 1.0)
        assert st.t_s >= 1.0 + 0.5 - 1e-9  # waited the IMU grace first
        assert st.accel_ned_m_s2 == (0.0, 0.0, 0.0)
        roll, _, _ = frames.euler_from_quat(st.q_wxyz)
        assert roll == pytest.approx(0.1, abs=1e-6)
    finally:
        await link.close()


async def test_a_gcs_heartbeat_with_the_vehicle_ids_is_not_the_vehicle(peer_factory: Any) -> None:
    link = open_link("udpin:127.0.0.1:0")
    await link.open()
    peer = await peer_factory()
    peer.gcs_addr = link.local_address  # type: ignore[attr-defined]
    try:
        peer.send(peer.mav.heartbeat_encode(6, 8, 0, 0, 4))  # MAV_TYPE_GCS
        with pytest.raises(ConnectTimeout, match="type 6"):
            await link.wait_vehicle(timeout_s=0.3)
    finally:
        await link.close()


async def test_udpin_replies_to_the_vehicle_not_to_other_senders(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    other = await peer_factory(system=9)
    other.gcs_addr = link.local_address
    heard_other = asyncio.Event()
    link.add_packet_listener(lambda d, b: heard_other.set() if d == "in" and b[5] == 9 else None)
    try:
        peer.telemetry(1.0)
        await link.next_state(-1.0, 1.0)
        other.heartbeat()  # another program writing to our port, after the vehicle
        await asyncio.wait_for(heard_other.wait(), 1.0)
        await link.send_attitude_target(AttitudeTarget((1.0, 0.0, 0.0, 0.0), 0.5, 0, 0, 0))
        await peer.wait_for("SET_ATTITUDE_TARGET")
        assert not [m for m in other.received if m.get_type() == "SET_ATTITUDE_TARGET"]
    finally:
        await link.close()


async def test_non_finite_telemetry_never_reaches_the_state(peer_factory: Any) -> None:
    link, peer = await _connected(peer_factory)
    try:
        peer.telemetry(1.0)
        st = await link.next_state(-1.0, 1.0)
        nan = float("nan")
        peer.send(peer.mav.local_position_ned_encode(1020, nan, 0.0, 0.0, 0.0, 0.0, 0.0))
        peer.send(peer.mav.attitude_quaternion_encode(1020, nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        peer.send(peer.mav.highres_imu_encode(1020000, nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7))
        with pytest.raises(TelemetryTimeout):
            await link.next_state(st.t_s, 0.3)
        assert link.link_status.bad_packets == 3
        peer.telemetry(1.04)
        st2 = await link.next_state(st.t_s, 1.0)
        assert st2.t_s == pytest.approx(1.04) and all(math.isfinite(v) for v in st2.position_ned_m)
    finally:
        await link.close()


async def test_udpout_speaks_first_and_the_vehicle_answers(peer_factory: Any) -> None:
    peer = await peer_factory()
    port = peer.transport.get_extra_info("sockname")[1]
    async with open_link(f"udpout://127.0.0.1:{port}") as link:
        hb = await peer.wait_for("HEARTBEAT", timeout_s=2.0)  # our first heartbeat, at once
        assert hb.type == 6
        peer.heartbeat()
        await link.wait_vehicle(timeout_s=2.0)
        await link.arm()
        assert peer.armed


async def test_autopilot_override_beats_detection(peer_factory: Any) -> None:
    peer = await peer_factory(autopilot=12)  # says PX4
    link = open_link("udpin:127.0.0.1:0", autopilot="ardupilot")
    await link.open()
    peer.gcs_addr = link.local_address  # type: ignore[attr-defined]
    peer.custom_mode = 5
    peer.heartbeat()
    try:
        await link.wait_vehicle(2.0)
        assert link.autopilot is Autopilot.ARDUPILOT
        assert link.snapshot.status.mode is FlightMode.HOLD  # 5 read as LOITER
    finally:
        await link.close()


async def test_finds_the_vehicle_whatever_its_system_id(peer_factory: Any) -> None:
    """PX4 numbers instance i of a multi-vehicle setup system i + 1: found without being told."""
    link, peer = await _connected(peer_factory, system=9)
    try:
        assert link.target_system == 9
        peer.telemetry(1.0)
        st = await link.next_state(-1.0, 1.0)
        assert st.t_s == pytest.approx(1.0)
        cmd_task = asyncio.create_task(link.arm())
        cmd = await peer.wait_for("COMMAND_LONG", pred=lambda m: m.command == 400)
        assert (cmd.target_system, cmd.target_component) == (9, 1)
        await cmd_task
        assert link.other_autopilots == []
    finally:
        await link.close()


async def test_several_autopilots_are_listed_and_system_id_picks_one(peer_factory: Any) -> None:
    first = await peer_factory(system=3)
    second = await peer_factory(system=4)
    link = open_link("udpin:127.0.0.1:0", target_system=4)
    await link.open()
    try:
        for p in (first, second):
            p.gcs_addr = link.local_address  # type: ignore[attr-defined]
            p.heartbeat()
        await link.wait_vehicle(timeout_s=2.0)
        assert link.target_system == 4
        first.heartbeat()
        second.telemetry(2.0)
        st = await link.next_state(-1.0, 1.0)
        assert st.t_s == pytest.approx(2.0)
        assert link.other_autopilots == [3]
    finally:
        await link.close()


async def test_vehicle_identity_from_autopilot_version(peer_factory: Any) -> None:
    from hexdob_gcs.link.flavours import BUNDLED_SITL_PRODUCT_ID, BUNDLED_SITL_VENDOR_ID

    for ids, bundled in (((0x1234, 1), False), ((BUNDLED_SITL_VENDOR_ID, BUNDLED_SITL_PRODUCT_ID), True)):
        peer = await peer_factory()
        peer.vendor_id, peer.product_id = ids
        link = open_link("udpin:127.0.0.1:0")
        await link.open()
        peer.gcs_addr = link.local_address  # type: ignore[attr-defined]
        peer.heartbeat()
        try:
            await link.wait_vehicle(2.0)
            info = await link.wait_vehicle_info(2.0)
            assert info is not None and info.bundled_sitl is bundled
            assert (info.vendor_id, info.version_text) == (ids[0], "4.8.0")
        finally:
            await link.close()


async def test_ardupilot_streams_refused_once_sitl_only_stream_never_asked(peer_factory: Any) -> None:
    """A real ArduPilot (not the bundled SITL) is never asked for DEBUG_VECT, and a stream it
    refuses is asked for once, while a stream that stopped coming is asked for again."""
    peer = await peer_factory(autopilot=3)
    peer.refuse_streams = {105}
    link = open_link("udpin:127.0.0.1:0", stream_check_s=0.1)
    await link.open()
    peer.gcs_addr = link.local_address  # type: ignore[attr-defined]
    peer.heartbeat()
    try:
        await link.wait_vehicle(2.0)
        # the peer streams nothing, so ATTITUDE is asked for again at every check
        await peer.wait_for("COMMAND_LONG", timeout_s=5.0,
                            pred=lambda m: m.command == 511 and int(m.param1) == 30 and _count(peer, 30) >= 4)
        assert _count(peer, 105) == 1
        assert _count(peer, 250) == 0
    finally:
        await link.close()


def _count(peer: Any, msg_id: int) -> int:
    return sum(1 for m in peer.received if m.get_type() == "COMMAND_LONG" and m.command == 511
               and int(m.param1) == msg_id)


async def test_one_late_or_spoofed_position_is_not_a_reboot_three_in_a_row_are(peer_factory: Any) -> None:
    from hexdob_gcs.types import VehicleRebooted

    link, peer = await _connected(peer_factory)
    reboots: list[Any] = []
    rebooted = asyncio.Event()

    def on_event(ev: Any) -> None:
        if isinstance(ev, VehicleRebooted):
            reboots.append(ev)
            rebooted.set()

    link.add_listener(on_event)
    try:
        peer.telemetry(100.0)
        await link.next_state(-1.0, 1.0)
        peer.send(peer.mav.local_position_ned_encode(98_500, 0, 0, 0, 0, 0, 0))  # 1.5 s late
        peer.send(peer.mav.local_position_ned_encode(5_000_000, 0, 0, 0, 0, 0, 0))  # far future
        peer.telemetry(100.02)
        st = await link.next_state(100.0, 1.0)
        assert st.t_s == pytest.approx(100.02) and not reboots
        assert link.hub.time_jumps_unconfirmed == 2
        for t in (0.50, 0.52, 0.54, 0.56):  # the vehicle really restarted its clock
            peer.telemetry(t)
        await asyncio.wait_for(rebooted.wait(), 2.0)
        st = await link.next_state(0.55, 1.0)  # the new boot's state (the hub forgot the old one)
        assert st.t_s == pytest.approx(0.56)
        assert len(reboots) == 1 and reboots[0].new_t_s == pytest.approx(0.54)
    finally:
        await link.close()
