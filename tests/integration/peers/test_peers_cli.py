"""``python -m sitl.peers`` as a user runs it, and the no-binary path (skips that say why)."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import sys
from pathlib import Path

import pytest

from sitl.peers import (
    ARDUPILOT_ENV,
    PX4_ENV,
    ArduPilotSitl,
    PeerNotFound,
    Px4Sitl,
    find_ardupilot,
    find_px4,
)
from sitl.peers.ardupilot import DEFAULT_ARDUPILOT, require_ardupilot
from sitl.peers.common import REPO_ROOT, pid_alive
from sitl.peers.px4 import DEFAULT_PX4, require_px4
from sitl.peers.pytest_plugin import PeerGcs, ardupilot_or_skip, px4_or_skip


async def _cli(*args: str, env: dict[str, str] | None = None, timeout_s: float = 30.0) -> tuple[int, str, str]:
    p = await asyncio.create_subprocess_exec(sys.executable, "-m", "sitl.peers", *args, cwd=str(REPO_ROOT),
                                             env={**os.environ, **(env or {})}, stdout=asyncio.subprocess.PIPE,
                                             stderr=asyncio.subprocess.PIPE)
    out, err = await asyncio.wait_for(p.communicate(), timeout_s)
    assert p.returncode is not None
    return p.returncode, out.decode(), err.decode()


def test_missing_binaries_give_the_places_looked_at_and_a_stated_skip(monkeypatch: pytest.MonkeyPatch,
                                                                      tmp_path: Path) -> None:
    missing = tmp_path / "nowhere"
    monkeypatch.setenv(ARDUPILOT_ENV, str(missing))
    monkeypatch.setenv(PX4_ENV, str(missing))
    assert find_ardupilot() is None and find_px4() is None
    with pytest.raises(PeerNotFound) as e:
        require_ardupilot()
    assert f"${ARDUPILOT_ENV}={missing}" in str(e.value) and str(DEFAULT_ARDUPILOT) in str(e.value)
    with pytest.raises(PeerNotFound) as e:
        require_px4()
    assert f"${PX4_ENV}={missing}" in str(e.value) and str(DEFAULT_PX4) in str(e.value)
    # what the fixtures do then: skip, and say why
    with pytest.raises(pytest.skip.Exception, match=f"ArduPilot SITL not available: .*{ARDUPILOT_ENV}"):
        ardupilot_or_skip()
    with pytest.raises(pytest.skip.Exception, match=f"PX4 SITL not available: .*{PX4_ENV}"):
        px4_or_skip()
    # and the launchers refuse to start with the same message
    with pytest.raises(PeerNotFound, match=ARDUPILOT_ENV):
        asyncio.run(ArduPilotSitl().start())
    with pytest.raises(PeerNotFound, match=PX4_ENV):
        asyncio.run(Px4Sitl().start())


def test_env_var_may_name_the_binary_or_its_folder(monkeypatch: pytest.MonkeyPatch) -> None:
    real = ardupilot_or_skip()
    monkeypatch.setenv(ARDUPILOT_ENV, str(real.parent))
    assert find_ardupilot() == real
    monkeypatch.setenv(ARDUPILOT_ENV, str(real))
    assert find_ardupilot() == real
    folder = px4_or_skip()
    monkeypatch.setenv(PX4_ENV, str(folder / "bin" / "px4"))
    assert find_px4() == folder


async def test_cli_refuses_what_cannot_run_with_a_message_and_exit_code(tmp_path: Path) -> None:
    rc, out, err = await _cli("ardupilot", "--wind", "thesis-sines")
    assert rc == 2 and "equivalent acceleration" in err and "Traceback" not in err and out == ""
    rc, _, err = await _cli("px4", "--wind", "dryden-light")
    assert rc == 2 and "turbulence" in err and "Traceback" not in err
    rc, _, err = await _cli("ardupilot", "--param", "GUID_OPTIONS")
    assert rc == 2 and "NAME=VALUE" in err
    rc, _, err = await _cli("ardupilot", env={ARDUPILOT_ENV: str(tmp_path / "none")})
    assert rc == 3 and ARDUPILOT_ENV in err and "Traceback" not in err


async def _run_until_ready(*args: str) -> tuple[asyncio.subprocess.Process, dict[str, object]]:
    p = await asyncio.create_subprocess_exec(sys.executable, "-m", "sitl.peers", *args, cwd=str(REPO_ROOT),
                                             stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    assert p.stdout is not None
    try:
        line = await asyncio.wait_for(p.stdout.readline(), 90.0)
    except TimeoutError:
        p.kill()
        await p.wait()
        raise
    assert line, (await p.stderr.read()).decode() if p.stderr else "no ready line"
    return p, json.loads(line)


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
async def test_cli_ardupilot_prints_urls_serves_and_stops_cleanly(sig: int) -> None:
    ardupilot_or_skip()
    p, ready = await _run_until_ready("ardupilot", "--speedup", "10", "--wind", "steady-5",
                                      "--param", "GUID_OPTIONS=8")
    try:
        assert ready["peer"] == "ardupilot" and ready["system_id"] == 1
        app = await PeerGcs.connect(str(ready["client_url"]))  # what `hexdob-gcs fly --connect` uses
        try:
            await app.heartbeat()
            assert await app.get_param("GUID_OPTIONS") == 8.0
            assert await app.get_param("SIM_WIND_SPD") == pytest.approx(5.0)  # the wind is driven
        finally:
            app.close()
        p.send_signal(sig)
        rc = await asyncio.wait_for(p.wait(), 20.0)
    finally:
        if p.returncode is None:
            p.kill()
            await p.wait()
    assert rc == 0
    assert not pid_alive(int(str(ready["pid"])))


@pytest.mark.integration
@pytest.mark.slow
async def test_cli_px4_prints_urls_and_stops_on_sigterm() -> None:
    px4_or_skip()
    p, ready = await _run_until_ready("px4")
    try:
        sysid = int(str(ready["system_id"]))
        assert ready["peer"] == "px4" and sysid == int(str(ready["instance"])) + 1
        api = await PeerGcs.connect(str(ready["client_url"]), target_system=sysid)
        try:
            assert (await api.heartbeat()).get_srcSystem() == sysid
        finally:
            api.close()
        p.send_signal(signal.SIGTERM)
        rc = await asyncio.wait_for(p.wait(), 20.0)
    finally:
        if p.returncode is None:
            p.kill()
            await p.wait()
    assert rc == 0 and not pid_alive(int(str(ready["pid"])))


async def _wait_pid_exit(pid: int, timeout_s: float) -> bool:
    """Wait on a pidfd (readable when the process exits): True if it exited in time."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    loop = asyncio.get_running_loop()
    done = asyncio.Event()
    loop.add_reader(fd, done.set)
    try:
        await asyncio.wait_for(done.wait(), timeout_s)
        return True
    except TimeoutError:
        return False
    finally:
        loop.remove_reader(fd)
        os.close(fd)


_OWNER = """
import asyncio, sys
from sitl.peers import ArduPilotSitl, Px4Sitl
async def main():
    peer = ArduPilotSitl(speedup=10, wait_ready=False) if sys.argv[1] == "ardupilot" else Px4Sitl()
    await peer.start()
    print(peer.pid, peer.workdir, flush=True)
    await asyncio.Event().wait()
asyncio.run(main())
"""


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("peer", ["ardupilot", "px4"])
async def test_a_killed_owner_takes_its_autopilot_with_it(peer: str) -> None:
    (ardupilot_or_skip if peer == "ardupilot" else px4_or_skip)()
    owner = await asyncio.create_subprocess_exec(sys.executable, "-c", _OWNER, peer, cwd=str(REPO_ROOT),
                                                 stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    assert owner.stdout is not None
    try:
        line = await asyncio.wait_for(owner.stdout.readline(), 60.0)
        assert line.strip(), (await owner.stderr.read()).decode() if owner.stderr else ""
        pid_s, workdir = line.decode().split()
        pid = int(pid_s)
        assert pid_alive(pid)
        owner.kill()  # SIGKILL: no clean-up code of the owner runs
        await owner.wait()
        assert await _wait_pid_exit(pid, 10.0), f"{peer} PID {pid} outlived its killed owner"
        shutil.rmtree(workdir, ignore_errors=True)  # the owner had no chance to remove it
    finally:
        if owner.returncode is None:
            owner.kill()
            await owner.wait()
