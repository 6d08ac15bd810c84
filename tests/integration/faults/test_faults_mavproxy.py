"""A second ground station, MAVProxy itself (a real ``mavproxy.py`` process on the SITL's
GCS link), takes the vehicle away from the app mid-flight: ``long DO_SET_MODE 1 4 3``
(PX4 AUTO.LOITER = HOLD; MAVProxy's ``mode NAME`` does not know PX4's modes) or
``disarm force``.

MAVProxy is driven through its stdin, one command at a time, each only after MAVProxy
has printed what shows it is ready (the vehicle detected) and each result awaited in its
output (the COMMAND_ACK it prints): deterministic, no sleeps. The app (lockstep, through
its own API link) must see the change, stop its targets at once, and report a take-over.
The pymavlink variant of the same is tests/integration/fly/test_fly_takeover.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import TakenOver, connect
from hexdob_gcs.types import FlightMode
from sitl.launcher import SitlProcess
from sitl.peers.common import stop_process

pytestmark = [pytest.mark.timeout(180)]

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


class MavProxy:
    """``mavproxy.py --master=udpin:...`` with its stdin a pipe and its output read line by line."""

    def __init__(self, proc: asyncio.subprocess.Process) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._seen = 0

    async def expect(self, text: str, timeout_s: float = 30.0) -> str:
        """The next output line (after the last one matched) containing ``text``."""
        assert self.proc.stdout is not None

        async def read() -> str:
            while True:
                while self._seen < len(self.lines):
                    line = self.lines[self._seen]
                    self._seen += 1
                    if text in line:
                        return line
                raw = await self.proc.stdout.readline()  # type: ignore[union-attr]
                if not raw:
                    raise AssertionError(f"MAVProxy exited before printing {text!r}: {self.lines[-20:]}")
                self.lines.append(raw.decode(errors="replace").rstrip())

        try:
            return await asyncio.wait_for(read(), timeout_s)
        except TimeoutError:
            raise AssertionError(f"MAVProxy did not print {text!r} within {timeout_s} s: {self.lines[-20:]}") from None

    async def command(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line.encode() + b"\n")
        await self.proc.stdin.drain()


@contextlib.asynccontextmanager
async def mavproxy(port: int, cwd: Path) -> AsyncIterator[MavProxy]:
    assert MAVPROXY.exists(), f"MAVProxy is a test dependency; expected {MAVPROXY}"
    proc = await asyncio.create_subprocess_exec(
        sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--source-system=250",
        cwd=str(cwd), stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT)
    mp = MavProxy(proc)
    try:
        await mp.expect("Detected vehicle 1:1", 30.0)
        yield mp
    finally:
        await stop_process(proc, 10.0)


@pytest.mark.parametrize(("what", "command", "ack"), [
    ("mode", "long DO_SET_MODE 1 4 3", "DO_SET_MODE: ACCEPTED"),
    ("disarm", "disarm force", "COMPONENT_ARM_DISARM: ACCEPTED"),
])
async def test_mavproxy_takes_over_and_the_app_stops_at_once(tmp_path: Path, faults: Any, what: str,
                                                            command: str, ack: str) -> None:
    async with SitlProcess(wind="calm", seed=21, lockstep=True) as sitl:
        assert sitl.gcs_port is not None
        async with mavproxy(sitl.gcs_port, tmp_path) as mp, \
                connect(sitl.client_url, clock="lockstep", on_exit="land") as v:
            targets = faults.TargetTap().attach(v.link, v.loop)
            await v.takeoff(1.0, settle_s=0.5)
            hold = asyncio.create_task(v.hold(60.0))
            await faults.vehicle_seconds(v.link, 1.0)
            await mp.command(command)
            await mp.expect(ack, 20.0)
            with pytest.raises(TakenOver) as info:
                await asyncio.wait_for(hold, 20.0)
            reason = str(info.value)
            assert (("HOLD" in reason and "not asked by the app" in reason) if what == "mode"
                    else "disarmed, not by the app" in reason), reason
            n = targets.count
            n_cmds = len(targets.commands)
            assert v.loop.handed_over and any(e.kind == "takeover" for e in v.events)
            await faults.vehicle_seconds(v.link, 1.0)  # a second of vehicle time: not one target more
            assert targets.count == n and not targets.bad()
        # leaving connect() did not touch MAVProxy's choice
        assert not targets.mode_commands_since(n_cmds)
        if what == "mode":
            await mp_mode_is(sitl, FlightMode.HOLD, faults)


async def mp_mode_is(sitl: SitlProcess, mode: FlightMode, faults: Any) -> None:
    """The vehicle's mode, seen on a fresh link to its API port (the app has left)."""
    from hexdob_gcs.link import open_link

    async with open_link(sitl.client_url) as link:
        await link.wait_vehicle(10.0)
        assert await faults.wait_mode(link, (mode,), 10.0) is mode
