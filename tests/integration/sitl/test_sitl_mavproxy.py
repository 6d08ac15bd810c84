"""MAVProxy, started as a real process on the GCS link, shows the vehicle, its mode and arm state."""

from __future__ import annotations

import asyncio
import sys
import threading
from pathlib import Path

import pytest

from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


class Output:
    """Lines of a process's stdout, awaited with a timeout."""

    def __init__(self, proc: asyncio.subprocess.Process) -> None:
        self.proc = proc
        self.lines: list[str] = []

    async def wait_for(self, text: str, timeout_s: float = 10.0) -> str:
        assert self.proc.stdout is not None

        async def _read() -> str:
            for line in self.lines:
                if text in line:
                    return line
            while True:
                raw = await self.proc.stdout.readline()  # type: ignore[union-attr]
                if not raw:
                    raise AssertionError(f"MAVProxy exited before printing {text!r}: {self.lines[-20:]}")
                line = raw.decode(errors="replace").rstrip()
                self.lines.append(line)
                if text in line:
                    return line
        try:
            return await asyncio.wait_for(_read(), timeout_s)
        except TimeoutError:
            raise AssertionError(f"MAVProxy did not print {text!r} in {timeout_s} s: {self.lines[-20:]}") from None


async def test_mavproxy_shows_vehicle_mode_and_arm_state(tmp_path: Path, mav_client) -> None:
    assert MAVPROXY.exists(), f"MAVProxy is a test dependency; expected {MAVPROXY}"
    async with SitlProcess(gcs=True, seed=4) as sitl:
        assert sitl.gcs_port is not None
        proc = await asyncio.create_subprocess_exec(
            sys.executable, str(MAVPROXY), f"--master=udp:127.0.0.1:{sitl.gcs_port}", "--non-interactive",
            cwd=str(tmp_path), stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT)
        out = Output(proc)
        try:
            await out.wait_for("Detected vehicle 1:1", 15.0)
            await out.wait_for("Mode LOITER")  # PX4 AUTO.LOITER = Hold
            # its FTP parameter download is refused at once, so it falls back to PARAM_REQUEST_LIST
            await out.wait_for("Received", 15.0)
            # arm and switch to OFFBOARD over the API link; MAVProxy sees it on the GCS link
            c = mav_client(sitl.client_url)
            c.heartbeat()
            assert c.command(400, 1).result == 0
            await out.wait_for("ARMED")
            stop = threading.Event()
            acks: list[int] = []

            def stream() -> None:
                # setpoints paced by the vehicle's own telemetry; after 10 ask for OFFBOARD
                n = 0
                while not stop.is_set():
                    m = c.wait(("LOCAL_POSITION_NED", "COMMAND_ACK"))
                    if m.get_type() == "COMMAND_ACK":
                        acks.append(m.result)
                        continue
                    c.attitude_sp(0.3)
                    n += 1
                    if n == 10:
                        c.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)

            streamer = asyncio.create_task(asyncio.to_thread(stream))
            try:
                await out.wait_for("OFFBOARD")  # its prompt and "Mode OFFBOARD"
            finally:
                stop.set()
                await asyncio.wait_for(streamer, 5.0)
            assert acks == [0]
            assert c.command(176, 1, 4, 3).result == 0
            assert c.command(400, 0, 21196).result == 0
            await out.wait_for("DISARMED")
            assert not any("fence breach" in line.lower() for line in out.lines)
        finally:
            if proc.returncode is None:
                proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 5.0)
            except TimeoutError:
                proc.kill()
                await proc.wait()
