"""The vehicle's own logs from ArduPilot's real SITL (``LOG_DISARMED = 1``: it logs from
boot): listed, downloaded over LOG_REQUEST_* through the app's link, the file is the
listed size and byte for byte the SITL's own ``logs/*.BIN`` up to it, the command does
the same, and ``identify`` reads the ``.bin`` (a log of a vehicle on the ground: it
refuses, saying there is no excitation)."""

from __future__ import annotations

import asyncio
import os
import sys
import time
from pathlib import Path

import pytest

from hexdob_gcs.link import open_link
from hexdob_gcs.logdl.mavlink import LogClient
from sitl.peers.common import REPO_ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow]


async def _cli(*args: str, timeout_s: float = 30.0) -> tuple[int, str, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    p = await asyncio.create_subprocess_exec(sys.executable, "-m", "hexdob_gcs", *args, cwd=str(REPO_ROOT),
                                             env=env, stdout=asyncio.subprocess.PIPE,
                                             stderr=asyncio.subprocess.PIPE)
    out, err = await asyncio.wait_for(p.communicate(), timeout_s)
    assert p.returncode is not None
    return p.returncode, out.decode(), err.decode()


@pytest.mark.timeout(40)
async def test_ardupilot_log_downloaded_whole_and_identify_reads_it(ardupilot_factory, tmp_path: Path) -> None:
    ap = await ardupilot_factory(params={"LOG_DISARMED": 1})
    link = open_link(ap.client_url, "pymavlink", stream_rate_hz=2.0)
    async with link:
        await link.wait_vehicle(timeout_s=10.0)
        client = LogClient(link)  # type: ignore[arg-type]
        try:
            lister = await client.list_logs()
            assert lister.error is None and lister.complete, lister.error
            entries = lister.sorted_entries()
            assert entries, "ArduPilot listed no log"
            entry = entries[-1]
            final = tmp_path / "a" / f"log_{entry.id}.bin"
            res = await client.download(entry, final)
        finally:
            client.close()
    assert res.ok, res.message
    got = final.read_bytes()
    assert len(got) == entry.size > 100_000
    onboard = sorted((ap.workdir / "logs").glob("*.BIN"))
    assert any(p.read_bytes()[:entry.size] == got for p in onboard), [p.name for p in onboard]
    print(f"ArduPilot SITL log {entry.id}: {entry.size} bytes in {res.elapsed_s:.2f} s, "
          f"{res.rate_kB_s:.0f} kB/s, {res.stats.requests} request(s), {res.stats.retries} retries")

    # the command: list, then fetch the latest into another folder
    code, out, err = await _cli("log", "download", "--connect", ap.client_url, "--list")
    assert code == 0, err
    assert "log(s) on system 1 (ardupilot)" in out
    t0 = time.monotonic()
    code, out, err = await _cli("log", "download", "--connect", ap.client_url, "--out", str(tmp_path / "b"))
    assert code == 0, err
    assert "kB/s" in out  # progress lines on stderr (not a terminal) only after 10 s: maybe none
    fetched = [p for p in (tmp_path / "b").iterdir()]
    assert len(fetched) == 1 and fetched[0].suffix == ".bin" and not fetched[0].name.endswith(".part")
    print(f"command: {out.strip()} ({time.monotonic() - t0:.1f} s with connecting)")

    # identify reads the .bin (ATT.DesRoll/Roll, DesPitch/Pitch on TimeUS): on the ground
    # there is nothing to fit, and it says so in one line, exit 2
    code, out, err = await _cli("identify", str(final), timeout_s=60.0)
    assert code == 2, (code, out, err)
    assert "no usable excitation" in err and "roll:" in err and "pitch:" in err
    assert "Traceback" not in err and err.strip().count("\n") == 0


@pytest.mark.timeout(90)
async def test_px4_ulog_downloaded_whole_and_identify_reads_it(px4_factory, tmp_path: Path) -> None:
    # SDLOG_MODE 1: PX4 logs from boot, so a log exists without a flight (it is still
    # being written: the download is the log as listed, its first bytes)
    px = await px4_factory(ulog=True, params={"SDLOG_MODE": 1})
    # the GCS link (PX4's log handler does not answer on the onboard/API link)
    link = open_link(px.gcs_url, "pymavlink", target_system=px.system_id)
    async with link:
        await link.wait_vehicle(timeout_s=10.0)
        client = LogClient(link)  # type: ignore[arg-type]
        try:
            lister = await client.list_logs()
            assert lister.error is None and lister.complete, lister.error
            entry = lister.sorted_entries()[-1]
            final = tmp_path / f"log_{entry.id}.ulg"
            # PX4 stops streaming every few tens of kB (its log handler's pacing over UDP):
            # a short idle time re-asks it sooner
            res = await client.download(entry, final, idle_s=0.3, retries=10)
        finally:
            client.close()
    assert res.ok, res.message
    got = final.read_bytes()
    assert len(got) == entry.size > 100_000 and got.startswith(b"ULog")
    onboard = list((px.workdir / "rootfs" / "log").glob("*/*.ulg"))
    assert any(p.read_bytes()[:entry.size] == got for p in onboard), onboard
    print(f"PX4 SITL log {entry.id}: {entry.size} bytes in {res.elapsed_s:.2f} s, {res.rate_kB_s:.0f} kB/s, "
          f"{res.stats.requests} request(s), {res.stats.retries} retries")
    code, out, err = await _cli("identify", str(final), timeout_s=60.0)
    # a few seconds of a vehicle on the ground: read, and refused in one line
    assert code == 2, (code, out, err)
    assert "Traceback" not in err and err.strip().count("\n") == 0
    assert "excitation" in err or "of gap-free data where command and response overlap" in err, err
    print(f"identify: exit {code}: {(err or out).strip()[:300]}")
