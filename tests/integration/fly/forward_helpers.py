"""MAVProxy as a forward endpoint's ground station, for the forwarding tests (bundled SITL
and ArduPilot's own): started, awaited on its own output lines (never a sleep), stopped,
its ``.tlog`` read back."""

from __future__ import annotations

import queue
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


def short_mission(path: Path) -> Path:
    """Take off to 2 m, hold 3 s, land."""
    path.write_text('[mission]\nname = "forward"\ndob = true\nclimb_speed_m_s = 1.0\n\n'
                    '[[step]]\ntype = "takeoff"\nalt_m = 2.0\nsettle_s = 1.0\n\n'
                    '[[step]]\ntype = "hold"\nduration_s = 3.0\n\n[[step]]\ntype = "land"\n')
    return path


class MavProxy:
    """``mavproxy.py --master=MASTER --non-interactive`` in ``folder`` (its tlog: mav.tlog)."""

    def __init__(self, folder: Path, master: str, *extra: str) -> None:
        self.folder = folder
        self.proc = subprocess.Popen(
            [sys.executable, "-u", str(MAVPROXY), f"--master={master}", "--non-interactive", *extra],
            cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True)
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._q.put(line.rstrip("\n"))
        self._q.put(None)

    def wait_for(self, text: str, timeout_s: float = 30.0) -> str:
        """The first line (seen so far or next) containing ``text``; AssertionError after the timeout."""
        for line in self.lines:
            if text in line:
                return line
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            self.lines.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}; it printed: {self.lines[-30:]}")

    def stop(self) -> list[str]:
        """Terminate it; every line it printed."""
        self.proc.terminate()
        try:
            self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5.0)
        while True:
            try:
                line = self._q.get(timeout=5.0)
            except queue.Empty:
                break
            if line is None:
                break
            self.lines.append(line)
        return self.lines

    def tlog(self) -> list[Any]:
        """Every message in its telemetry log."""
        from pymavlink import mavutil

        path = self.folder / "mav.tlog"
        mlog = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
        out = []
        while (m := mlog.recv_match()) is not None:
            out.append(m)
        return out


def seen(msgs: list[Any]) -> Counter[tuple[str, int, int]]:
    """(type, source system, source component) counts."""
    return Counter((m.get_type(), m.get_srcSystem(), m.get_srcComponent()) for m in msgs)


def named_values(msgs: list[Any], system: int) -> set[str]:
    """Names of the NAMED_VALUE_FLOATs from ``system``."""
    out = set()
    for m in msgs:
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.get_srcSystem() == system:
            name = m.name.decode() if isinstance(m.name, bytes) else str(m.name)
            out.add(name.rstrip("\x00"))
    return out
