"""The SITL process contract: ready line, udpin peer learning, errors, help, lockstep determinism."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys

import pytest

from sitl.launcher import REPO_ROOT, SitlProcess
from sitl.server import SitlServer

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


def run_sitl(*args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl", *args], capture_output=True, text=True,
                          timeout=timeout_s, cwd=str(REPO_ROOT), check=False)


def test_sitl_port_in_use_says_so_and_exits_nonzero() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = run_sitl("--api", f"udpin:127.0.0.1:{port}", "--gcs", "none")
    assert r.returncode == 2
    assert "already in use" in r.stderr and str(port) in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


def test_sitl_bad_wind_and_bad_url_fail_clearly() -> None:
    r = run_sitl("--wind", "no-such-wind", "--gcs", "none")
    assert r.returncode == 2 and "no wind named" in r.stderr and "Traceback" not in r.stderr
    r = run_sitl("--api", "tcp:127.0.0.1:5760", "--gcs", "none")
    assert r.returncode == 2 and "--api" in r.stderr and "udpout:HOST:PORT" in r.stderr


def test_sitl_bad_config_and_wind_file_name_the_key_path(tmp_path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[vehicle]\nmass_kg = -1.0\n", encoding="utf-8")
    r = run_sitl("--config", str(cfg), "--gcs", "none")
    assert r.returncode == 2 and "vehicle.mass_kg" in r.stderr and "Traceback" not in r.stderr
    wind = tmp_path / "wind.toml"
    wind.write_text('[[component]]\ntype = "constant"\nvelocity_ned_m_s = [1.0, "x", 0.0]\n', encoding="utf-8")
    r = run_sitl("--wind", str(wind), "--gcs", "none")
    assert r.returncode == 2 and "velocity_ned_m_s[1]" in r.stderr and "Traceback" not in r.stderr


def test_sitl_help_documents_lockstep() -> None:
    r = run_sitl("--help")
    assert r.returncode == 0
    for text in ("--lockstep", "Lockstep", "Idle", "free-runs", "Determinism", "--autopilot"):
        assert text in r.stdout


async def test_sitl_udpin_learns_peer_from_first_packet(mav_client) -> None:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sitl", "--api", "udpin:127.0.0.1:0", "--gcs", "none", "--duration-s", "20",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL, cwd=str(REPO_ROOT))
    try:
        assert proc.stdout is not None
        ready = json.loads(await asyncio.wait_for(proc.stdout.readline(), 20.0))
        assert ready["ready"] is True and ready["gcs"] is None
        c = mav_client(f"udpout:{ready['api']}")
        c.mav.heartbeat_send(6, 8, 0, 0, 0)  # first packet: now the SITL knows where we are
        hb = c.heartbeat()
        assert hb.autopilot == 12
    finally:
        proc.send_signal(2)
        await asyncio.wait_for(proc.wait(), 10.0)
    assert proc.returncode == 0


async def _datagram_inbox() -> tuple[asyncio.DatagramTransport, int, asyncio.Queue[bytes]]:
    """A loopback UDP socket whose datagrams land in a queue: (transport, port, queue)."""
    got: asyncio.Queue[bytes] = asyncio.Queue()

    class Rx(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: object) -> None:
            got.put_nowait(data)

    transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(Rx, local_addr=("127.0.0.1", 0))
    return transport, transport.get_extra_info("sockname")[1], got


async def test_sitl_server_in_process() -> None:
    """SitlServer runs inside the caller's event loop (real UDP)."""
    transport, port, got = await _datagram_inbox()
    try:
        async with SitlServer(api=f"udpout:127.0.0.1:{port}", gcs=None, speed=5.0) as srv:
            from hexdob_gcs.link.codec import MavCodec

            codec = MavCodec(255, 0)
            kinds: set[str] = set()
            while not {"HEARTBEAT", "LOCAL_POSITION_NED", "HIGHRES_IMU", "DEBUG_VECT"} <= kinds:
                data = await asyncio.wait_for(got.get(), 5.0)
                kinds |= {m.get_type() for m in codec.feed(data, datagram=True)}
            t0 = srv.t_s
            while srv.t_s < t0 + 1.0:  # 5x real time: about 0.2 s of wall time
                await asyncio.wait_for(got.get(), 5.0)
            assert srv.client_url == f"udpin:127.0.0.1:{port}"
    finally:
        transport.close()


async def test_sitl_coalesces_an_instants_telemetry_into_one_datagram() -> None:
    """As ArduPilot's and PX4's links do: the messages of one instant in one datagram
    (whole frames, at most DATAGRAM_MAX_BYTES), the truth (DEBUG_VECT) in its own after them."""
    from hexdob_gcs.link.codec import MavCodec
    from sitl.mavlink_face import DATAGRAM_MAX_BYTES

    transport, port, got = await _datagram_inbox()
    codec = MavCodec(255, 0)
    multi = truth_alone = 0
    try:
        async with SitlServer(api=f"udpout:127.0.0.1:{port}", gcs=None, speed=5.0) as srv:
            t0 = srv.t_s
            while srv.t_s < t0 + 1.0 or not (multi and truth_alone):
                data = await asyncio.wait_for(got.get(), 5.0)
                assert len(data) <= DATAGRAM_MAX_BYTES
                msgs = codec.feed(data, datagram=True)
                kinds = [m.get_type() for m in msgs]
                if "DEBUG_VECT" in kinds:
                    assert kinds == ["DEBUG_VECT"], kinds
                    truth_alone += 1
                stamps = {m.time_boot_ms for m in msgs if hasattr(m, "time_boot_ms")}
                assert len(stamps) <= 1, (kinds, stamps)  # one instant per datagram
                if {"LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"} <= set(kinds):
                    multi += 1
                assert srv.t_s < t0 + 20.0, "no coalesced state in 20 s of simulated time"
    finally:
        transport.close()
    assert multi > 0 and truth_alone > 0


async def _lockstep_flight(seed: int, mav_client) -> list[tuple[int, float, float, float]]:
    async with SitlProcess(lockstep=True, gcs=False, seed=seed, wind="steady-5") as sitl:
        c = mav_client(sitl.client_url)
        c.heartbeat()
        assert c.command(400, 1).result == 0
        first = c.step(0.2)
        out = []
        for i in range(150):
            if i == 3:
                assert c.command(176, 1, 6, 0).result == 0
            lp = c.step(0.5 if i < 100 else 0.35)
            out.append((lp.time_boot_ms - first.time_boot_ms, lp.x, lp.y, lp.z))
        return out


async def test_sitl_lockstep_flight_is_deterministic_for_a_seed(mav_client) -> None:
    a = await _lockstep_flight(11, mav_client)
    b = await _lockstep_flight(11, mav_client)
    assert a[-1][0] == 1500 and a[-1][3] < -0.5  # 150 periods of 10 ms, and it flew
    assert a == b
    c = await _lockstep_flight(12, mav_client)
    assert c != a


def test_sitl_wind_parameters_apply_at_run_time() -> None:
    srv = SitlServer(api="udpout:127.0.0.1:9", gcs=None, wind="steady-5", seed=1)
    srv.advance(0.1)
    assert srv.plant.truth.wind_velocity_ned_m_s == pytest.approx((-5.0, 0.0, 0.0))
    assert srv.params.set("SIM_WIND_SPD", 3.0)[0] and srv.params.set("SIM_WIND_DIR", 90.0)[0]
    srv.advance(0.1)  # from the east: the air moves west (−y)
    assert srv.plant.truth.wind_velocity_ned_m_s == pytest.approx((-5.0, -3.0, 0.0), abs=1e-9)
    assert srv.params.set("SIM_WIND_ON", 0)[0]
    srv.advance(0.1)
    assert srv.plant.truth.wind_velocity_ned_m_s == pytest.approx((0.0, -3.0, 0.0), abs=1e-9)
    assert not srv.params.set("SIM_WIND_SPD", float("nan"))[0]


async def test_sitl_lockstep_echo_steps_once_per_state(mav_client) -> None:
    """SIM_LOCKSTEP says lockstep (no timing needed); with SIM_LS_ECHO = 1 only a target
    that echoes the latest state's time_boot_ms steps the plant: re-sent and duplicated
    targets do not, and each of them gets the latest state again (a lost state is recovered)."""
    async with SitlProcess(lockstep=True, gcs=False, seed=4, wind="calm") as sitl:
        c = mav_client(sitl.client_url)
        c.heartbeat()
        c.mav.param_request_read_send(1, 1, b"SIM_LOCKSTEP", -1)
        p = c.wait("PARAM_VALUE", lambda m: m.param_id == "SIM_LOCKSTEP")
        assert decode_int(p.param_value) == 1
        c.mav.param_set_send(1, 1, b"SIM_LS_ECHO", encode_int(1), 6)
        assert decode_int(c.wait("PARAM_VALUE", lambda m: m.param_id == "SIM_LS_ECHO").param_value) == 1
        first = c.step(0.0)  # starts lockstep (free-running before: steps whatever it echoes)
        t = first.time_boot_ms
        for _ in range(5):
            c.mav.set_attitude_target_send(t, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0)
            t = c.wait("LOCAL_POSITION_NED", lambda m, t=t: m.time_boot_ms > t).time_boot_ms
        assert t == first.time_boot_ms + 50
        # three stale answers (older states) and a duplicate of the one that stepped: no step
        for stale in (t - 10, t - 30, t - 40, t - 10):
            c.mav.set_attitude_target_send(stale, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0)
            again = c.wait("LOCAL_POSITION_NED", lambda m: True)
            assert again.time_boot_ms == t  # the latest state, sent again
        c.mav.set_attitude_target_send(t, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0)
        assert c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms != t).time_boot_ms == t + 10
    counts = sitl.exit_counts()
    assert counts.get("lockstep_stale_targets") == 4


def decode_int(wire: float) -> int:
    import struct

    return int(struct.unpack("<i", struct.pack("<f", wire))[0])


def encode_int(value: int) -> float:
    import struct

    return float(struct.unpack("<f", struct.pack("<i", value))[0])
