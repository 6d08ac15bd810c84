"""What both peer launchers share: finding binaries, owning processes, free instances.

- :class:`PeerNotFound` names every place a binary was looked for;
- :func:`spawn_owned` starts a child that gets SIGKILL when this process dies
  (``prctl(PR_SET_PDEATHSIG)``), so a killed test never leaves an autopilot behind;
- :class:`InstanceLock` serialises launchers of this project on one instance number
  (a lock file held for the launcher's life), on top of the port checks that keep
  clear of anything else on the machine;
- :func:`say_waiting` tells the user, on stderr, what a long wait is for;
- :class:`PeerProcess` is what both launchers are around their autopilot's process: an
  async context manager that always stops what it started, the process, its log file,
  its instance lock and its run directory.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import errno
import fcntl
import os
import shutil
import signal
import socket
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any, Self

REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED_PEERS = REPO_ROOT.parent / "shared" / "peers"

_PR_SET_PDEATHSIG = 1
_libc: Any = None
with contextlib.suppress(OSError):
    _libc = ctypes.CDLL(None, use_errno=True)


class PeerNotFound(FileNotFoundError):
    """No autopilot binary: the message names the environment variable and the default place."""


class PeerStartError(RuntimeError):
    """The autopilot did not come up (exited, refused, or not ready in time); holds its log tail."""


def log_tail(path: Path | None, n_chars: int = 2500) -> str:
    """The last ``n_chars`` of a log file ('' when missing)."""
    if path is None:
        return ""
    try:
        data = path.read_bytes()
    except OSError:
        return ""
    return data[-n_chars:].decode("utf-8", errors="replace")


def say_waiting(what: str) -> None:
    """One line on stderr (where the launchers' other messages go) as a wait of more than
    a couple of seconds starts, so a silent terminal is never all the user sees."""
    print(f"sitl.peers: waiting for {what} ...", file=sys.stderr, flush=True)


def pdeathsig_preexec(parent_pid: int) -> Any:
    """``preexec_fn``: SIGKILL the child when its parent dies; exit at once if it already has."""

    def preexec() -> None:  # runs in the child between fork and exec
        if _libc is not None:
            _libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() != parent_pid:  # the parent died before prctl took effect
            os._exit(1)

    return preexec


async def spawn_owned(argv: Sequence[str], *, cwd: Path, env: Mapping[str, str],
                      log: IO[bytes]) -> asyncio.subprocess.Process:
    """Start ``argv`` with stdout+stderr to ``log``, owned by this process (PDEATHSIG).

    The death signal is tied to the thread that forks (the event loop's): keep the loop
    alive as long as the child should live.
    """
    return await asyncio.create_subprocess_exec(
        *argv, cwd=str(cwd), env=dict(env), stdin=asyncio.subprocess.DEVNULL,
        stdout=log, stderr=asyncio.subprocess.STDOUT, preexec_fn=pdeathsig_preexec(os.getpid()))


async def stop_process(proc: asyncio.subprocess.Process | None, timeout_s: float,
                       sig: int = signal.SIGTERM) -> int | None:
    """``sig``, then SIGKILL after ``timeout_s``; wait for the exit and return its code."""
    if proc is None:
        return None
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
        try:
            await asyncio.wait_for(proc.wait(), timeout_s)
        except TimeoutError:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            await proc.wait()
    return proc.returncode


def pid_alive(pid: int) -> bool:
    """Whether a process with this PID exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process so far (s), from /proc (None if gone)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


def tcp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Nobody listens on (or holds) TCP ``host:port`` (SO_REUSEADDR, as the SITL binds)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def udp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Nobody has UDP ``host:port`` bound."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


class InstanceLock:
    """An exclusive, non-blocking lock on ``<tmp>/hexdob-peers/<kind>-<instance>.lock``.

    Held from the instance choice until the launcher stops, so two launchers of this
    project never race for one instance; the kernel drops it if the process dies.
    """

    def __init__(self, kind: str, instance: int) -> None:
        self.kind, self.instance = kind, instance
        d = Path(tempfile.gettempdir()) / "hexdob-peers"
        d.mkdir(parents=True, exist_ok=True)
        self.path = d / f"{kind}-{instance}.lock"
        self._fd: int | None = None

    def acquire(self) -> bool:
        """Take the lock; False if another launcher holds it."""
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                return False
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return True

    def release(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


class PeerProcess:
    """An autopilot process owned by a launcher (``async with``: started, always stopped).

    A subclass calls :meth:`_init_process` in its ``__init__``, implements :meth:`_start`
    (spawn with :func:`spawn_owned` into :attr:`proc`, logging to :attr:`_log_file`, holding
    :attr:`_lock`) and :meth:`stop` (its own links, then :meth:`_end_process`).
    """

    def _init_process(self, stop_timeout_s: float, keep_files: bool) -> None:
        self.stop_timeout_s = stop_timeout_s
        self.keep_files = keep_files
        self.instance: int | None = None
        self.workdir: Path | None = None
        self.log_path: Path | None = None
        self.proc: asyncio.subprocess.Process | None = None
        self.returncode: int | None = None
        self._lock: InstanceLock | None = None
        self._log_file: IO[bytes] | None = None
        self._t_spawn = 0.0

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Start the autopilot and wait until it is ready; on any failure (cancellation
        too) everything started so far is stopped before the error goes on."""
        try:
            await self._start()
        except BaseException:
            await self.stop()
            raise

    async def _start(self) -> None:
        raise NotImplementedError

    async def stop(self) -> int | None:
        """Stop everything this launcher started (idempotent); return the exit code."""
        return await self._end_process()

    async def _end_process(self, *, keep_workdir: bool = False) -> int | None:
        """SIGTERM (SIGKILL after :attr:`stop_timeout_s`), the log closed, the instance
        released, the run directory removed unless kept; the exit code."""
        self.returncode = await stop_process(self.proc, self.stop_timeout_s)
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if self.workdir is not None and not (self.keep_files or keep_workdir):
            shutil.rmtree(self.workdir, ignore_errors=True)
        return self.returncode

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.returncode is None and pid_alive(self.proc.pid)


def env_or_default(var: str, default: Path) -> tuple[Path | None, str]:
    """The path named by ``$var`` (if set) else ``default``; and how it was chosen (for messages)."""
    v = os.environ.get(var)
    if v:
        return Path(v).expanduser(), f"${var}={v}"
    return default, f"the default {default}"
