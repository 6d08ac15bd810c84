"""The operator console's screen (``hexdob-gcs console``, whose command line is
:mod:`hexdob_gcs.cli.console`, and the demo).

Layout (80×24 and up)::

    ┌Link · Vehicle──┐┌Position NED m──┐┌Control─────────┐
    │ link, mode …   ││ pos / sp / err ││ DOB, τ, bars … │
    └────────────────┘└────────────────┘└────────────────┘
    ┌Track──┐┌d̂ vs true disturbance──┐┌u_r raw vs u sent───┐
    │ ⠁⠂⠄   ││ x …                    ││ x …                │
    └───────┘└────────────────────────┘└────────────────────┘
    ┌Log──────────────────────────────────────────────────────┐
    a arm  t take off  h hold  l land  d DOB on/off  + τ+ …

The screen polls :meth:`ConsoleBackend.view` on a fixed timer (``--refresh-hz``,
default 10 Hz), so however fast telemetry comes, the UI does a bounded amount of work.
``console`` and ``demo`` run the link and the control loop in a child process
(:mod:`hexdob_gcs.tui.proc`): with the loop in a thread of this process, rendering showed
as control-loop stalls of 100 ms on a busy 2-core machine; in its own process the loop's
jitter is the same with and without the screen.
Actions run as workers: the screen stays live while the vehicle answers, and every
refusal is logged with its reason.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal

from hexdob_gcs.tui.backend import (
    ActionRefused,
    ConsoleBackend,
    ConsoleEvent,
    ConsoleView,
    IdentifyingBackend,
)
from hexdob_gcs.tui.messages import ActionOutcome, BackendFailed
from hexdob_gcs.tui.widgets import (
    KEYS,
    ConfirmScreen,
    ControlPanel,
    KeyBar,
    LinkPanel,
    LogPanel,
    PairPlot,
    PathScreen,
    PositionPanel,
    TrackPlot,
)
from hexdob_gcs.types import LandedState

# textual key names of the characters in KEYS
_KEY_NAMES = {"+": "plus,equals_sign", "-": "minus,underscore"}


class _PanelLogHandler(logging.Handler):
    """Sends library log records to the log panel instead of the terminal.

    Warnings and errors from everywhere, plus the control loop's INFO lines (which clock
    it chose); the link's own records are skipped below ERROR because the backend
    already shows its STATUSTEXT and refusals as events.
    """

    def __init__(self, sink: deque[ConsoleEvent]) -> None:
        super().__init__(logging.INFO)
        self.sink = sink

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith("hexdob_gcs.link") and record.levelno < logging.ERROR:
            return
        if record.levelno < logging.WARNING and not record.name.startswith("hexdob_gcs.flight.loop"):
            return
        sev = 3 if record.levelno >= logging.ERROR else 4 if record.levelno >= logging.WARNING else 6
        try:
            msg = record.getMessage()
        except Exception:  # a bad format string must not kill the console
            msg = str(record.msg)
        self.sink.append(ConsoleEvent(f"[{record.name.rsplit('.', 1)[-1]}] {msg}", sev))


class ConsoleApp(App[int]):
    """The operator console over any :class:`ConsoleBackend`.

    Parameters
    ----------
    backend : ConsoleBackend
        What to show and command.
    refresh_hz : float
        Screen refresh rate (10–20 Hz is plenty; telemetry is coalesced by the backend).
    takeoff_alt_m : float
        Height the take-off key climbs to above the current position (m).
    autostart : str | None
        An action to run once the backend is up (the demo uses ``"takeoff"``).
    duration_s : float | None
        Quit by itself after this many seconds (wall clock); None = until ``q``.
    """

    CSS_PATH = "app.tcss"
    TITLE = "hexdob-gcs"
    ENABLE_COMMAND_PALETTE = False
    BINDINGS = [
        *(Binding(_KEY_NAMES.get(k, k), a, label, show=False) for k, a, label in KEYS),
        Binding("ctrl+c", "quit", "quit", show=False, priority=True),
    ]

    def __init__(
        self,
        backend: ConsoleBackend,
        *,
        refresh_hz: float = 10.0,
        takeoff_alt_m: float = 2.0,
        autostart: str | None = None,
        mission_dir: str = "configs/missions/",
        duration_s: float | None = None,
    ) -> None:
        super().__init__()
        if not 1.0 <= refresh_hz <= 60.0:
            raise ValueError(f"refresh_hz={refresh_hz}: use 1–60 Hz (10–20 recommended)")
        self.backend = backend
        self.refresh_hz = refresh_hz
        self.takeoff_alt_m = takeoff_alt_m
        self.autostart = autostart
        self.mission_dir = mission_dir
        self.duration_s = duration_s
        self.view: ConsoleView = ConsoleView()
        self.backend_ready = False
        self.refresh_count = 0
        self.refresh_times_s: deque[float] = deque(maxlen=200)  # monotonic, for tests
        self.outcomes: list[ActionOutcome] = []
        self.failure: str | None = None  # why the backend could not start, if it could not
        self._log_events: deque[ConsoleEvent] = deque(maxlen=1000)
        self._log_handler = _PanelLogHandler(self._log_events)
        self._saved_handlers: list[logging.Handler] = []

    # ---- layout -------------------------------------------------------------------

    def compose(self) -> ComposeResult:
        with Horizontal(id="top"):
            yield LinkPanel("Link · Vehicle", id="link")
            yield PositionPanel("Position NED m", id="position")
            yield ControlPanel("Control", id="control")
        with Horizontal(id="plots"):
            yield TrackPlot("Track", id="track")
            yield PairPlot("d̂ vs true m/s²", "dob", id="dob_plot")
            yield PairPlot("u_r raw vs u sent m/s²", "u", id="u_plot")
        yield LogPanel(id="log")
        yield KeyBar(id="keys")

    async def on_mount(self) -> None:
        # library log records go to the panel: nothing may print over the screen
        root = logging.getLogger()
        self._saved_handlers = [h for h in root.handlers if isinstance(h, logging.StreamHandler)]
        for h in self._saved_handlers:
            root.removeHandler(h)
        root.addHandler(self._log_handler)
        if root.level > logging.INFO or root.level == logging.NOTSET:
            root.setLevel(logging.INFO)
        self.refresh_view()
        self.set_interval(1.0 / self.refresh_hz, self.refresh_view)
        self.run_worker(self._start_backend(), group="backend")
        if self.duration_s is not None:
            self.set_timer(self.duration_s, self.action_quit)

    def _restore_logging(self) -> None:
        root = logging.getLogger()
        root.removeHandler(self._log_handler)
        for h in self._saved_handlers:
            root.addHandler(h)
        self._saved_handlers = []

    async def _start_backend(self) -> None:
        try:
            await self.backend.start()
        except Exception as exc:  # shown, not raised: the operator must read why
            self.post_message(BackendFailed(f"{type(exc).__name__}: {exc}"))
            return
        self.backend_ready = True
        if self.autostart:
            await self.run_action(self.autostart)

    # ---- refresh ------------------------------------------------------------------

    def refresh_view(self) -> None:
        """Pull the latest view and events; re-render the panels (timer, 10–20 Hz)."""
        self.refresh_count += 1
        self.refresh_times_s.append(time.monotonic())
        try:
            self.view = self.backend.view()
            events = self.backend.drain_events()
        except Exception as exc:  # a backend bug must not freeze the screen
            events = [ConsoleEvent(f"view failed: {type(exc).__name__}: {exc}", 3)]
        logs = list(self.query(LogPanel))
        if not logs:  # shutting down: the widgets are gone
            return
        log = logs[0]
        while self._log_events:
            events.append(self._log_events.popleft())
        for ev in events:
            log.add(ev)
        for panel_type in (LinkPanel, PositionPanel, ControlPanel, TrackPlot, PairPlot):
            for panel in self.query(panel_type):
                panel.show(self.view)

    def log_line(self, text: str, severity: int = 6) -> None:
        for log in self.query(LogPanel):
            log.add(ConsoleEvent(text, severity, self.view.t_s))

    def on_action_outcome(self, message: ActionOutcome) -> None:
        self.outcomes.append(message)
        self.log_line(("✓ " if message.ok else "✗ ") + message.text, 6 if message.ok else 3)
        self.refresh_view()

    def on_backend_failed(self, message: BackendFailed) -> None:
        self.failure = message.reason
        self.log_line(f"✗ backend: {message.reason}", 2)

    # ---- actions ------------------------------------------------------------------

    def _do(self, name: str, call: Callable[[], Awaitable[Any]],
            done: Callable[[Any], str] | None = None) -> None:
        """Run one backend action as a worker; log the outcome, refusals with the reason."""

        async def work() -> None:
            if not self.backend_ready:
                self.post_message(ActionOutcome(name, False, f"{name} refused: not connected yet"))
                return
            try:
                result = await call()
            except ActionRefused as exc:
                self.post_message(ActionOutcome(name, False, f"{name} refused: {exc}"))
            except Exception as exc:  # keep the console alive, say what went wrong
                self.post_message(ActionOutcome(name, False, f"{name} failed: {type(exc).__name__}: {exc}"))
            else:
                self.post_message(ActionOutcome(name, True, done(result) if done else f"{name} done"))

        self.run_worker(work(), group="actions")

    def action_arm(self) -> None:
        self._do("arm", self.backend.arm, lambda _: "armed")

    def action_takeoff(self) -> None:
        alt = self.takeoff_alt_m
        self._do("take-off", lambda: self.backend.takeoff(alt), lambda _: f"taking off to {alt:g} m")

    def action_hold(self) -> None:
        self._do("hold", self.backend.hold, lambda _: "holding position")

    def action_land(self) -> None:
        self._do("land", self.backend.land, lambda _: "landing")

    def action_toggle_dob(self) -> None:
        want = not self.view.dob.enabled
        self._do("DOB " + ("on" if want else "off"), lambda: self.backend.set_dob(want),
                 lambda _: "DOB " + ("on" if want else "off"))

    def action_tau_up(self) -> None:
        self._do("τ up", lambda: self.backend.step_tau(True), lambda t: f"τ = {t:.3f} s")

    def action_tau_down(self) -> None:
        self._do("τ down", lambda: self.backend.step_tau(False), lambda t: f"τ = {t:.3f} s")

    def action_identify(self) -> None:
        backend = self.backend
        if not isinstance(backend, IdentifyingBackend):
            self.log_line("✗ identify: this backend cannot identify the inner loop", 3)
            return
        self._do("identify", backend.identify,
                 lambda _: "identifying: doublets on roll, then pitch; the fit and its verdict follow here")

    def action_toggle_log(self) -> None:
        if self.view.log_path:
            path = self.view.log_path
            self._do("log stop", self.backend.stop_log, lambda _: f"log closed: {path}")
        else:
            self._do("log start", lambda: self.backend.start_log(None), lambda p: f"logging to {p}")

    def action_mission(self) -> None:
        def chosen(path: str | None) -> None:
            if not path:
                self.log_line("mission: cancelled")
                return
            self._do("mission", lambda: self.backend.start_mission(path),
                     lambda _: f"mission started: {Path(path).name}")

        self.push_screen(PathScreen("Mission file (TOML) to load and start:", self.mission_dir), chosen)

    def action_disarm(self) -> None:
        st = self.view.status
        in_air = st.armed and st.landed_state not in (LandedState.ON_GROUND, LandedState.UNDEFINED)
        if not in_air:
            self._do("disarm", lambda: self.backend.disarm(False), lambda _: "disarmed")
            return

        def answered(yes: bool | None) -> None:
            if yes:
                self._do("disarm", lambda: self.backend.disarm(True), lambda _: "disarmed in the air (forced)")
            else:
                self.log_line("disarm cancelled (vehicle in the air)")

        self.push_screen(ConfirmScreen("The vehicle is IN THE AIR. Disarming stops the motors "
                                       "and it will fall.\nDisarm anyway?"), answered)

    async def action_quit(self) -> None:
        self.log_line("closing: stopping the loop, leaving the vehicle in HOLD…")
        try:
            await self.backend.close()
        finally:
            self._restore_logging()
            self.exit(1 if self.failure else 0)


def refresh_stats(app: ConsoleApp) -> dict[str, float]:
    """Measured screen-refresh rate: mean Hz and the 95th percentile interval (s)."""
    ts = list(app.refresh_times_s)
    if len(ts) < 3:
        return {"hz": math.nan, "p95_interval_s": math.nan}
    dts = sorted(b - a for a, b in zip(ts, ts[1:], strict=False))
    mean = sum(dts) / len(dts)
    return {"hz": 1.0 / mean if mean > 0 else math.nan,
            "p95_interval_s": dts[min(len(dts) - 1, int(0.95 * len(dts)))]}
