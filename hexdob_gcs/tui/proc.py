"""Run the live backend in its own process, so the screen can never delay the control loop.

In one process the console's rendering and the control loop share the GIL and one
scheduler slot; on a busy 2-core machine that showed as control-loop stalls of 100 ms and
more. :class:`ProcessBackend` starts a child process (``spawn``: no textual, no inherited
threads) that owns the link, the controller, the :class:`~hexdob_gcs.flight.loop.ControlLoop`
and, for the demo, the SITL. The child publishes one :class:`ConsoleView` (plus new log
events) at the screen's refresh rate over a pipe; actions go the other way as small
``(id, name, args)`` calls and come back as done or refused-with-reason.

Nothing here imports textual: the child must stay a headless program.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import itertools
import logging
import multiprocessing as mp
import os
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from hexdob_gcs.cli.exits import ExitCode, for_start
from hexdob_gcs.tui.backend import ActionRefused, ConsoleEvent, ConsoleView, LinkView

log = logging.getLogger(__name__)

# action name -> LiveBackend coroutine method (run in the child's control thread)
_ACTIONS = {
    "arm": "act_arm",
    "disarm": "act_disarm",
    "takeoff": "act_takeoff",
    "hold": "act_hold",
    "land": "act_land",
    "set_dob": "act_set_dob",
    "step_tau": "act_step_tau",
    "start_mission": "act_mission",
    "start_log": "act_start_log",
    "stop_log": "act_stop_log",
    "identify": "act_identify",
}


class _EventLogHandler(logging.Handler):
    """Child side: log records become console events (the child has no terminal to use)."""

    def __init__(self, sink: deque[ConsoleEvent]) -> None:
        super().__init__(logging.WARNING)
        self.sink = sink

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith("hexdob_gcs.link") and record.levelno < logging.ERROR:
            return  # the backend shows the link's STATUSTEXT and refusals itself
        try:
            msg = record.getMessage()
        except Exception:
            msg = str(record.msg)
        if record.name == "py.warnings":  # "file:line: RuntimeWarning: text\n  source"
            msg = msg.split("Warning: ", 1)[-1].split("\n", 1)[0]
        sev = 3 if record.levelno >= logging.ERROR else 4
        self.sink.append(ConsoleEvent(f"[{record.name.rsplit('.', 1)[-1]}] {msg}", sev))


def _child_main(conn: Any, kwargs: dict[str, Any], publish_hz: float) -> None:
    """Entry point of the control process: serve one LiveBackend over ``conn``."""
    from hexdob_gcs.tui.live import LiveBackend

    send = _sender(conn)
    log_path = _quiet_stdio()
    backend = LiveBackend(**kwargs)
    backend._events.append(ConsoleEvent(f"control process {os.getpid()}, its stderr: {log_path}", 7))
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(_EventLogHandler(backend._events))
    root.setLevel(logging.INFO)

    stop = threading.Event()
    pub = threading.Thread(target=_publish, args=(backend, send, stop, publish_hz),
                           name="hexdob-view-publisher", daemon=True)
    pub.start()
    try:
        backend.start_blocking(timeout_s=None)
    except BaseException as exc:
        # with the code the table gives this failure (3 no vehicle, 2 a config, ...)
        send(("failed", f"{type(exc).__name__}: {exc}", int(for_start(exc)[0])))
        stop.set()
        return
    send(("ready",))
    try:
        _serve_calls(conn, backend, send)
    finally:
        backend.close_blocking(timeout_s=15.0)
        stop.set()
        pub.join(timeout=2.0)
        send(("view", backend.view(), backend.drain_events()))
        send(("closed", backend.exit_report(), backend.final_stats))


def _sender(conn: Any) -> Callable[[tuple[Any, ...]], None]:
    """``send(msg)`` over the pipe from any thread; a pipe already gone is ignored."""
    send_lock = threading.Lock()

    def send(msg: tuple[Any, ...]) -> None:
        with send_lock, contextlib.suppress(OSError, BrokenPipeError):
            conn.send(msg)

    return send


def _quiet_stdio() -> str:
    """The console owns the terminal: anything this process would print (a stray warning,
    a C-level message) goes to a log file instead; returns its path."""
    log_path = os.path.join(tempfile.gettempdir(), f"hexdob-control-{os.getpid()}.log")
    out = open(log_path, "a", buffering=1)  # noqa: SIM115 (lives as long as the process)
    os.dup2(out.fileno(), 1)
    os.dup2(out.fileno(), 2)
    sys.stdout = sys.stderr = out
    logging.captureWarnings(True)  # warnings (e.g. τ below the full-loop bound) as events
    return log_path


def _publish(backend: Any, send: Callable[[tuple[Any, ...]], None], stop: threading.Event,
             publish_hz: float) -> None:
    """Publisher thread: one view (and the new events) per screen refresh until ``stop``."""
    period = 1.0 / publish_hz
    while not stop.is_set():
        t0 = time.monotonic()
        try:
            send(("view", backend.view(), backend.drain_events()))
        except Exception as exc:  # a view bug must not end the flight
            send(("events", [ConsoleEvent(f"view failed: {exc!r}", 3)]))
        stop.wait(max(0.0, period - (time.monotonic() - t0)))


def _serve_calls(conn: Any, backend: Any, send: Callable[[tuple[Any, ...]], None]) -> None:
    """Run the console's actions in the control thread until it closes or goes away."""

    def done(call_id: int, fut: Any) -> None:
        try:
            value = fut.result()
        except ActionRefused as exc:
            send(("result", call_id, False, str(exc)))
        except Exception as exc:
            send(("result", call_id, False, f"{type(exc).__name__}: {exc}"))
        else:
            send(("result", call_id, True, value))

    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the console went away: land nothing, just leave it in HOLD
        if msg[0] == "close":
            return
        if msg[0] == "call":
            _, call_id, name, args = msg
            method = getattr(backend, _ACTIONS[name])
            if backend._aloop is None:
                send(("result", call_id, False, "not connected to a vehicle yet"))
                continue
            fut = asyncio.run_coroutine_threadsafe(method(*args), backend._aloop)
            fut.add_done_callback(functools.partial(done, call_id))


class ProcessBackend:
    """A :class:`ConsoleBackend` whose link and control loop run in a child process.

    Takes the keyword arguments of :class:`hexdob_gcs.tui.live.LiveBackend`, plus
    ``publish_hz`` (views per second sent to the screen; default 10).
    """

    def __init__(self, *, publish_hz: float = 10.0, **live_kwargs: Any) -> None:
        self.live_kwargs = live_kwargs
        self.publish_hz = publish_hz
        self._view = ConsoleView(link=LinkView(str(live_kwargs.get("url", ""))), activity="starting")
        self._events: deque[ConsoleEvent] = deque(maxlen=2000)
        self._ids = itertools.count(1)
        self._pending: dict[int, tuple[asyncio.AbstractEventLoop, asyncio.Future[Any]]] = {}
        self._ready: asyncio.Future[None] | None = None
        self._closed = threading.Event()
        self._proc: Any = None
        self._conn: Any = None
        self._reader: threading.Thread | None = None
        self._send_lock = threading.Lock()
        self._exit_report: list[str] = []
        self.final_stats: dict[str, Any] | None = None
        #: why the child could not start, as the exit status the table gives it (None: it started)
        self.failure_code: ExitCode | None = None

    # ---- process plumbing -------------------------------------------------------------

    async def start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        self._conn = parent
        loop = asyncio.get_running_loop()
        self._ready = loop.create_future()
        self._proc = ctx.Process(target=_child_main, args=(child, self.live_kwargs, self.publish_hz),
                                 name="hexdob-control", daemon=True)
        # Textual swaps sys.stdout/stderr for objects without a real file descriptor;
        # multiprocessing hands stderr's fd to its helper processes: give it the real ones
        saved = sys.stdout, sys.stderr
        sys.stdout, sys.stderr = sys.__stdout__, sys.__stderr__
        try:
            self._proc.start()
        finally:
            sys.stdout, sys.stderr = saved
        child.close()
        self._reader = threading.Thread(target=self._read, args=(loop,), name="hexdob-view-reader",
                                        daemon=True)
        self._reader.start()
        await self._ready

    def _read(self, loop: asyncio.AbstractEventLoop) -> None:
        def settle(fut: asyncio.Future[Any], ok: bool, value: Any) -> None:
            if fut.done():
                return
            if ok:
                fut.set_result(value)
            else:
                fut.set_exception(value if isinstance(value, BaseException) else ActionRefused(str(value)))

        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "view":
                self._view = msg[1]
                self._events.extend(msg[2])
            elif kind == "events":
                self._events.extend(msg[1])
            elif kind == "ready" and self._ready is not None:
                loop.call_soon_threadsafe(settle, self._ready, True, None)
            elif kind == "failed" and self._ready is not None:
                self.failure_code = ExitCode(msg[2])
                loop.call_soon_threadsafe(settle, self._ready, False, ConnectionError(msg[1]))
            elif kind == "result":
                entry = self._pending.pop(msg[1], None)
                if entry is not None:
                    entry[0].call_soon_threadsafe(settle, entry[1], msg[2], msg[3])
            elif kind == "closed":
                self._exit_report, self.final_stats = msg[1], msg[2]
                break
        self._closed.set()
        # whatever is still waiting will not be answered
        for lp, fut in list(self._pending.values()):
            lp.call_soon_threadsafe(settle, fut, False, "the control process has ended")
        self._pending.clear()
        if self._ready is not None:
            loop.call_soon_threadsafe(settle, self._ready, False,
                                      ConnectionError("the control process ended before it was ready"))

    async def _call(self, name: str, *args: Any) -> Any:
        if self._conn is None or self._closed.is_set():
            raise ActionRefused("the control process is not running")
        call_id = next(self._ids)
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._pending[call_id] = (asyncio.get_running_loop(), fut)
        with self._send_lock:
            self._conn.send(("call", call_id, name, args))
        return await fut

    async def close(self) -> None:
        await asyncio.get_running_loop().run_in_executor(None, self.close_blocking)

    def close_blocking(self, timeout_s: float = 20.0) -> None:
        """Ask the child to leave the vehicle in HOLD and exit; kill it if it does not."""
        if self._proc is None:
            return
        with contextlib.suppress(OSError, BrokenPipeError), self._send_lock:
            self._conn.send(("close",))
        self._closed.wait(timeout_s)
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=5.0)

    def exit_report(self) -> list[str]:
        return list(self._exit_report)

    # ---- the protocol -----------------------------------------------------------------

    def view(self) -> ConsoleView:
        return self._view

    def drain_events(self) -> list[ConsoleEvent]:
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    async def arm(self) -> None:
        await self._call("arm")

    async def disarm(self, force: bool = False) -> None:
        await self._call("disarm", force)

    async def takeoff(self, alt_m: float) -> None:
        await self._call("takeoff", alt_m)

    async def hold(self) -> None:
        await self._call("hold")

    async def land(self) -> None:
        await self._call("land")

    async def set_dob(self, enabled: bool) -> None:
        await self._call("set_dob", enabled)

    async def step_tau(self, up: bool) -> float:
        return float(await self._call("step_tau", up))

    async def start_mission(self, path: str) -> None:
        await self._call("start_mission", path)

    async def start_log(self, path: str | None = None) -> str:
        return str(await self._call("start_log", path))

    async def stop_log(self) -> None:
        await self._call("stop_log")

    async def identify(self) -> None:
        await self._call("identify")
