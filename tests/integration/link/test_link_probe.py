"""``hexdob-gcs link probe`` as a user runs it, over loopback: the bundled SITL in real
time, directly and behind the fault proxy with 40 ms each way; a vehicle that never
answers TIMESYNC; nothing there.

Bounds are generous (a loaded 2-core machine adds delay); every wait has a deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import sys
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.proxy import FaultProxy
from sitl.launcher import REPO_ROOT, SitlProcess, free_udp_port

pytestmark = [pytest.mark.timeout(120)]

PROBE_S = 5.0


async def _probe(url: str, backend: str, out: Path, *extra: str, duration_s: float = PROBE_S,
                 timeout_s: float = 60.0) -> tuple[int, str, str, dict[str, Any]]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])}
    p = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "hexdob_gcs", "link", "probe", "--connect", url, "--backend", backend,
        "--duration", str(duration_s), "--json", str(out), *extra, cwd=str(REPO_ROOT), env=env,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        so, se = await asyncio.wait_for(p.communicate(), timeout_s)
    except TimeoutError:
        p.kill()
        await p.wait()
        raise
    assert p.returncode is not None
    return p.returncode, so.decode(), se.decode(), _read_json(out)


def _read_json(path: Path) -> dict[str, Any]:
    return dict(json.loads(path.read_text())) if path.exists() else {}


def _url(sitl_or_port: Any, backend: str) -> str:
    return sitl_or_port.client_url if backend == "pymavlink" else sitl_or_port.mavsdk_url


async def test_probe_through_a_40_ms_proxy_reports_an_80_ms_round_trip(backend: str, tmp_path: Path) -> None:
    async with SitlProcess(wind="calm", seed=2, gcs=False) as sitl, \
            FaultProxy("udpin:127.0.0.1:0", sitl.client_url, "clean", seed=1, overrides={"both.delay_s": 0.040},
                       stats_interval_s=0) as proxy:
        url = proxy.app_url if backend == "pymavlink" else proxy.app_url.replace("udpout:", "udpout://")
        code, so, se, rep = await _probe(url, backend, tmp_path / "probe.json")
    assert code == 0, se
    q = rep["quality"]
    print(f"{backend} through the 40 ms proxy: rtt {q['rtt_s']}, p95 {q['rtt_p95_s']}, down {q['downlink_s']}, "
          f"up {q['uplink_s']}, jitter {q['jitter_s']}, source {q['source']}, note {q['note']!r}")
    assert rep["timesync_answered"] and q["timesync_answered"] >= 3
    assert 0.060 <= q["rtt_s"] <= 0.200
    assert q["source"] in ("timesync", "rtt-only", "timestamps"), q
    if q["source"] == "timesync":  # a SITL that kept real time: the one-way figures are there
        assert 0.030 <= q["downlink_s"] <= 0.150 and 0.020 <= q["uplink_s"] <= 0.150
    assert q["rx_bytes_per_s"] > 1000
    assert "round trip (TIMESYNC)" in so and "answered" in so


async def test_probe_direct_to_the_sitl_has_a_small_round_trip(backend: str, tmp_path: Path) -> None:
    async with SitlProcess(wind="calm", seed=3, gcs=False) as sitl:
        code, so, se, rep = await _probe(_url(sitl, backend), backend, tmp_path / "probe.json")
    assert code == 0, se
    q = rep["quality"]
    print(f"{backend} direct: rtt {q['rtt_s']}, p95 {q['rtt_p95_s']}, down {q['downlink_s']}, source {q['source']}")
    assert rep["timesync_answered"] and 0.0 <= q["rtt_s"] < 0.050
    for name in ("LOCAL_POSITION_NED", "HIGHRES_IMU"):
        assert q["loss_streams"][name] < 0.2 and q["rates_hz"][name] > 20.0
    if backend == "pymavlink":
        assert q["loss_link"] is not None and q["loss_link"] < 0.1 and q["tx_bytes_per_s"] > 0
    else:
        assert q["loss_link"] is None and q["tx_bytes_per_s"] is None and "cannot count" in q["note"]


class _MuteVehicle(asyncio.DatagramProtocol):
    """A vehicle that streams heartbeats and positions and never answers TIMESYNC."""

    def __init__(self) -> None:
        self.mav: Any = mavlink2.MAVLink(None, 1, 1)
        self.timesyncs = 0

    def datagram_received(self, data: bytes, addr: Any) -> None:
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "TIMESYNC":
                self.timesyncs += 1


async def test_a_vehicle_that_never_answers_timesync_is_measured_from_its_stamps(tmp_path: Path) -> None:
    port = free_udp_port()
    loop = asyncio.get_running_loop()
    tr, vehicle = await loop.create_datagram_endpoint(_MuteVehicle, local_addr=("127.0.0.1", 0))

    async def stream() -> None:
        t0 = loop.time()
        k = 0
        while True:  # a paced source (50 Hz), not a synchronisation
            t = loop.time() - t0
            mav = vehicle.mav
            if k % 50 == 0:
                tr.sendto(mav.heartbeat_encode(13, 12, 1, 0, 3).pack(mav), ("127.0.0.1", port))
            tr.sendto(mav.local_position_ned_encode(int(t * 1000), 0, 0, 0, 0, 0, 0).pack(mav), ("127.0.0.1", port))
            mav.seq = (mav.seq + 1) % 256
            k += 1
            await asyncio.sleep(max(0.0, t0 + k / 50.0 - loop.time()))

    task = asyncio.create_task(stream())
    try:
        code, so, se, rep = await _probe(f"udpin:127.0.0.1:{port}", "pymavlink", tmp_path / "probe.json",
                                         "--autopilot", "px4", duration_s=4.0)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        tr.close()
    assert code == 0, se
    q = rep["quality"]
    assert not rep["timesync_answered"] and q["rtt_s"] is None and q["timesync_sent"] >= 2
    assert vehicle.timesyncs >= 2  # they were sent; nobody answered
    assert q["source"] == "timestamps" and "no TIMESYNC answer" in q["note"], q
    assert q["downlink_s"] is not None and q["downlink_s"] < 0.1
    assert "NOT answered" in so and "no TIMESYNC answer" in so


async def test_nothing_there_is_one_clear_line_and_exit_3(tmp_path: Path) -> None:
    code, so, se, rep = await _probe(f"udpin:127.0.0.1:{free_udp_port()}", "pymavlink", tmp_path / "p.json",
                                     "--timeout", "0.5", duration_s=1.0)
    assert code == 3 and not rep
    assert se.strip().count("\n") == 0 and "no vehicle" in se and "Traceback" not in se
