"""Start the SITL as a subprocess on ephemeral loopback ports, for tests and the app.

::

    async with SitlProcess(wind="steady-5", seed=1, lockstep=True) as sitl:
        link = open_link(sitl.client_url)          # udpin:127.0.0.1:PORT (pymavlink form)
        mav.add_any_connection(sitl.mavsdk_url)     # udpin://127.0.0.1:PORT

The SITL sends to the chosen ports (``--api udpout:127.0.0.1:PORT``), so clients listen
there. The ports are picked free just before the start (a tiny race with other programs
binding at the same instant is possible on a busy machine). On exit the process gets
SIGINT, then SIGKILL if it has not exited within ``stop_timeout_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent


class SitlStartError(RuntimeError):
    """The SITL exited or stayed silent instead of printing its ready line; includes its stderr."""


def free_udp_port(host: str = "127.0.0.1") -> int:
    """An ephemeral UDP port that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class SitlProcess:
    """``hexdob-sitl`` in a subprocess, as an async context manager.

    Parameters
    ----------
    wind, seed, lockstep, speed, autopilot
        As the CLI options of the same names.
    gcs : bool
        Also open a GCS link on its own ephemeral port (``gcs_url``).
    extra_args : sequence of str
        More CLI arguments (``["--attitude-delay-s", "0.05"]``).
    ready_timeout_s, stop_timeout_s : float
        Bounds on start-up and shutdown (s).
    api_port, gcs_port : int, optional
        Client ports to send to instead of fresh free ones (a restarted vehicle on the
        ports of the one before: the clients' ``udpin`` sockets stay).
    """

    def __init__(self, *, wind: str = "calm", seed: int = 0, lockstep: bool = False, speed: float = 1.0,
                 autopilot: str = "px4", gcs: bool = True, extra_args: Sequence[str] = (),
                 ready_timeout_s: float = 20.0, stop_timeout_s: float = 5.0, host: str = "127.0.0.1",
                 api_port: int | None = None, gcs_port: int | None = None) -> None:
        self.host = host
        self.api_port = api_port if api_port is not None else free_udp_port(host)
        self.gcs_port = (gcs_port if gcs_port is not None else free_udp_port(host)) if gcs else None
        args = ["--api", f"udpout:{host}:{self.api_port}",
                "--gcs", f"udpout:{host}:{self.gcs_port}" if gcs else "none",
                "--wind", wind, "--seed", str(seed), "--speed", repr(float(speed)),
                "--autopilot", autopilot, "--exit-with-parent"]
        if lockstep:
            args.append("--lockstep")
        self.args = [*args, *extra_args]
        self.ready_timeout_s = ready_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.proc: asyncio.subprocess.Process | None = None
        self.ready: dict[str, Any] = {}
        self.returncode: int | None = None
        self._stderr_file = tempfile.NamedTemporaryFile(prefix="hexdob-sitl-", suffix=".log", delete=False)  # noqa: SIM115
        self.log_path = Path(self._stderr_file.name)
        self._stderr_text: str | None = None

    @property
    def client_url(self) -> str:
        """pymavlink URL of the API link (``udpin:127.0.0.1:PORT``)."""
        return f"udpin:{self.host}:{self.api_port}"

    @property
    def mavsdk_url(self) -> str:
        return f"udpin://{self.host}:{self.api_port}"

    @property
    def gcs_url(self) -> str | None:
        return f"udpin:{self.host}:{self.gcs_port}" if self.gcs_port is not None else None

    @property
    def pid(self) -> int | None:
        """Process id of the SITL (None before start)."""
        return self.proc.pid if self.proc is not None else None

    def stderr_text(self) -> str:
        """Everything the SITL logged so far (after :meth:`stop`, all it logged)."""
        if self._stderr_text is not None:
            return self._stderr_text
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""

    def exit_counts(self) -> dict[str, Any]:
        """The bad-input and traffic counters the SITL logged on exit ({} if not yet)."""
        for line in reversed(self.stderr_text().splitlines()):
            if "SITL exit counts: " in line:
                return dict(json.loads(line.split("SITL exit counts: ", 1)[1]))
        return {}

    async def start(self) -> dict[str, Any]:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sitl", *self.args,
            stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE, stderr=self._stderr_file,
            env=env, cwd=str(REPO_ROOT))
        assert self.proc.stdout is not None
        try:
            line = await asyncio.wait_for(self.proc.stdout.readline(), self.ready_timeout_s)
        except TimeoutError:
            await self.stop()
            raise SitlStartError(f"SITL printed no ready line in {self.ready_timeout_s:g} s:\n"
                                 f"{self.stderr_text()[-2000:]}") from None
        if not line:
            await self.stop()
            raise SitlStartError(f"SITL exited with {self.returncode} before it was ready:\n"
                                 f"{self.stderr_text()[-2000:]}")
        self.ready = json.loads(line)
        return self.ready

    async def stop(self) -> int | None:
        """SIGINT, then SIGKILL after ``stop_timeout_s``; return the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGINT)
            try:
                await asyncio.wait_for(p.wait(), self.stop_timeout_s)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    p.kill()
                await p.wait()
        self.returncode = p.returncode
        self._stderr_file.close()
        if self._stderr_text is None:
            # kept in memory; the file stays only when the SITL did not end cleanly (its
            # exit code other than 0, or its SIGINT/SIGTERM ends), to read afterwards
            self._stderr_text = self.stderr_text()
            if self.returncode in (0, -signal.SIGINT, -signal.SIGTERM, 130):
                with contextlib.suppress(OSError):
                    self.log_path.unlink()
        return self.returncode

    async def __aenter__(self) -> SitlProcess:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()
