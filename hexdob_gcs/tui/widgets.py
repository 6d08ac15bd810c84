"""The console's panels. Each one draws from the latest :class:`ConsoleView` only.

Panels keep no history of their own and do no I/O: the app hands them one view per
refresh (10–20 Hz) and they re-render; the 100–250 Hz telemetry never reaches them.
Text is cropped to the panel, never wrapped over a neighbour.
"""

from __future__ import annotations

import math

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widget import Widget
from textual.widgets import Button, Input, Label, RichLog, Static

from hexdob_gcs.tui.backend import ConsoleEvent, ConsoleView
from hexdob_gcs.tui.plot import BrailleCanvas, Series, symmetric_range
from hexdob_gcs.types import LandedState

NA = "—"

# colours of the plotted quantities, the same everywhere on screen
STYLE_EST = "bold bright_cyan"
STYLE_EST_Y = "bold bright_magenta"
STYLE_TRUE = "yellow"
STYLE_RAW = "bright_red"
STYLE_AXIS = "grey35"


def fmt(value: float | None, spec: str = "+.2f", width: int = 0) -> str:
    """Format a number, or an em dash for None/NaN, right-aligned to ``width``."""
    if value is None or not math.isfinite(value):
        return NA.rjust(width)
    return format(value, spec).rjust(width)


def bar(fraction: float, width: int) -> str:
    """A horizontal bar of eighth blocks, ``fraction`` in [0, 1] of ``width`` cells."""
    width = max(1, width)
    if not math.isfinite(fraction):
        return "·" * width
    eighths = round(max(0.0, min(1.0, fraction)) * width * 8)
    full, part = divmod(eighths, 8)
    partial = " ▏▎▍▌▋▊▉"[part] if part else ""
    return ("█" * full + partial).ljust(width, "░")[:width]


class ViewPanel(Widget):
    """Base: a bordered panel that renders lines from the latest view."""

    DEFAULT_CSS = """
    ViewPanel { border: round $primary-darken-1; height: 100%; }
    """

    def __init__(self, title: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.border_title = title
        self.view: ConsoleView | None = None

    def show(self, view: ConsoleView) -> None:
        self.view = view
        self.refresh()

    def content_lines(self, view: ConsoleView, width: int, height: int) -> list[Text]:
        raise NotImplementedError

    def render(self) -> Text:
        w, h = self.content_size.width, self.content_size.height
        if self.view is None or w <= 0 or h <= 0:
            return Text("waiting for data…", style="dim")
        lines = self.content_lines(self.view, w, h)[:h]
        out = Text(no_wrap=True, overflow="crop")
        for i, line in enumerate(lines):
            line.truncate(w)
            out.append_text(line)
            if i < len(lines) - 1:
                out.append("\n")
        return out


class LinkPanel(ViewPanel):
    """Link health and the vehicle's mode, arming, landed state and battery."""

    def content_lines(self, view: ConsoleView, width: int, height: int) -> list[Text]:
        link, st = view.link, view.status
        if link.connected:
            l1 = Text.assemble(("● linked", "bold green"), f"  hb {fmt(link.heartbeat_age_s, '.1f')} s")
        else:
            l1 = Text.assemble(("○ NO LINK", "bold red"), f"  hb {fmt(link.heartbeat_age_s, '.1f')} s")
        lost_style = "bold yellow" if link.packets_lost else ""
        l2 = Text.assemble(f"{link.messages_per_s:.0f} msg/s  ", (f"lost {link.packets_lost}", lost_style))
        if math.isfinite(link.rtt_s):  # the round trip the DOB's model includes (TIMESYNC)
            spread = f"±{link.jitter_s * 1e3:.0f}" if math.isfinite(link.jitter_s) else ""
            l2.append(f"  rtt {link.rtt_s * 1e3:.0f}{spread} ms")
        if math.isfinite(link.state_hz):  # a radio's plan: the state rate that fits it
            l2.append(f"  {link.state_hz:.0f} Hz", style="bold yellow")
        armed = ("ARMED", "bold red") if st.armed else ("disarmed", "green")
        l3 = Text.assemble((st.mode.value, "bold"), "  ", armed)
        landed = {
            LandedState.ON_GROUND: "on ground",
            LandedState.IN_AIR: "in air",
            LandedState.TAKEOFF: "taking off",
            LandedState.LANDING: "landing",
        }.get(st.landed_state, "landed ?")
        batt = ""
        if math.isfinite(st.battery_voltage_v):
            batt = f"  {st.battery_voltage_v:.1f} V"
            if math.isfinite(st.battery_remaining_pct):
                batt += f" {st.battery_remaining_pct:.0f}%"
        l4 = Text(landed + batt)
        l5 = Text(link.url or NA, style="dim")
        return [l1, l2, l3, l4, l5]


class PositionPanel(ViewPanel):
    """Position, setpoint and their difference in NED metres, and what is being flown."""

    def content_lines(self, view: ConsoleView, width: int, height: int) -> list[Text]:
        p, sp = view.position_ned_m, view.setpoint_ned_m
        head = Text("   " + "N".rjust(7) + "E".rjust(7) + "D".rjust(7), style="dim")

        def row(name: str, v: tuple[float, float, float] | None, style: str = "") -> Text:
            vals = v if v is not None else (math.nan, math.nan, math.nan)
            return Text(name + "".join(fmt(x, "+.2f", 7) for x in vals), style=style)

        err = None
        horiz = math.nan
        if p is not None and sp is not None:
            err = (p[0] - sp[0], p[1] - sp[1], p[2] - sp[2])
            horiz = math.hypot(err[0], err[1])
        activity = Text.assemble(("▶ ", "bold"), (view.activity, "bold"))
        if view.mission:
            activity.append(f" {view.mission}", style="dim")
        lines = [
            head,
            row("pos", p),
            row("sp ", sp, "dim"),
            Text.assemble("err", *(fmt(x, "+.2f", 7) for x in (err or (math.nan,) * 3)),
                          style="bold" if horiz > 0.5 else ""),
            activity + Text(f"  |e| {fmt(horiz, '.2f')} m") if activity.cell_len + 13 <= width else activity,
        ]
        if view.wind:  # the wind in m/s: ours, the autopilot's, the truth
            lines.append(Text(view.wind, style="dim"))
        return lines


class ControlPanel(ViewPanel):
    """DOB state and τ, tilt and thrust against their limits, loop rate and jitter."""

    def content_lines(self, view: ConsoleView, width: int, height: int) -> list[Text]:
        dob, loop, lim, d = view.dob, view.loop, view.limits, view.diag
        if dob.has_dob:
            state = ("DOB ON ", "bold green") if dob.enabled else ("DOB OFF", "bold yellow")
            l1 = Text.assemble(state, f" τ {fmt(dob.q_tau_s, '.3f')}", (f" ≥{fmt(dob.tau_min_s, '.3f')} s", "dim"))
            if dob.model_delay_s > 0.0 and width >= 40:  # the delay modelled (the link's round trip in it)
                l1.append(f" Td {dob.model_delay_s * 1e3:.0f} ms", style="dim")
        else:
            l1 = Text(f"no DOB ({dob.controller or NA})", style="dim")
        bar_w = max(3, min(24, width - 15))
        tilt = d.tilt_deg if d else math.nan
        thr = d.thrust_norm if d else math.nan
        tilt_style = "bold red" if d and d.tilt_saturated else "cyan"
        thr_style = "bold red" if d and d.thrust_saturated else "cyan"
        l2 = Text.assemble("tilt ", (bar(tilt / lim.tilt_max_deg, bar_w), tilt_style),
                           f" {fmt(tilt, '4.1f')}/{lim.tilt_max_deg:.0f}°")
        l3 = Text.assemble("thr  ", (bar(thr / lim.thrust_max_norm, bar_w), thr_style),
                           f" {fmt(thr, '.2f')}/{lim.thrust_max_norm:.2f}")
        if loop.running:
            l4 = Text(f"loop {fmt(loop.rate_hz, '.0f')} Hz jit {fmt(loop.jitter_p99_ms, '.2f')} ms")
            if width >= 36:
                l4.append(f" lat {fmt(loop.latency_p99_ms, '.2f')} ms")
        else:
            l4 = Text("loop stopped", style="dim")
        wd_style = "" if loop.watchdog == "ok" else "bold red"
        log = ("● REC log", "bold red") if view.log_path else ("log off", "dim")
        l5 = Text.assemble((f"watchdog {loop.watchdog}", wd_style), "  ", log)
        if view.log_path and width >= 36:
            l5.append(" " + view.log_path, style="dim")
        lines = [l1, l2, l3, l4, l5]
        if dob.has_dob and dob.model and height >= 6:
            lines.insert(1, Text(f"model {dob.model}", style="dim"))
        return lines


class TrackPlot(ViewPanel):
    """The horizontal track (east right, north up) around the setpoint, square metres."""

    def content_lines(self, view: ConsoleView, width: int, height: int) -> list[Text]:
        h = view.history
        sp = view.setpoint_ned_m or (0.0, 0.0, 0.0)
        p = view.position_ned_m
        dn = [n - sp[0] for n in h.north_m]
        de = [e - sp[1] for e in h.east_m]
        if p is not None:
            dn.append(p[0] - sp[0])
            de.append(p[1] - sp[1])
        half = symmetric_range(dn + de, 0.25)[1]
        # dots are ~square: the axis spanning more dots gets the wider range
        dots_x, dots_y = 2 * width, 4 * height
        sx = half * max(1.0, dots_x / dots_y)
        sy = half * max(1.0, dots_y / dots_x)
        c = BrailleCanvas(width, height, (sp[1] - sx, sp[1] + sx), (sp[0] - sy, sp[0] + sy))
        stride = max(1, len(h.east_m) // max(1, 8 * width))
        c.plot(Series(h.east_m[::-1][::stride][::-1], h.north_m[::-1][::stride][::-1], "bright_cyan"))
        c.marker(sp[1], sp[0], "+", "bold yellow")
        if p is not None:
            c.marker(p[1], p[0], "●", "bold bright_white")
        self.border_title = f"Track ±{half:g} m" + (" N↑ E→" if width >= 22 else "")
        return c.lines()


class PairPlot(ViewPanel):
    """Two stacked time plots (x = north, y = east), each with a reference and an estimate.

    ``kind`` "dob": d̂ with the true disturbance; "u": raw command u_r with the sent u.
    """

    def __init__(self, title: str, kind: str, *, window_s: float = 20.0, id: str | None = None) -> None:
        super().__init__(title, id=id)
        self.kind = kind
        self.window_s = window_s

    def content_lines(self, view: ConsoleView, width: int, height: int) -> list[Text]:
        h = view.history
        if self.kind == "dob":
            ref = (h.true_x, h.true_y)
            est = (h.d_hat_x, h.d_hat_y)
            names = ("true", "d̂")
        else:
            ref = (h.u_r_x, h.u_r_y)
            est = (h.u_x, h.u_y)
            names = ("u_r", "u")
        ref_style = STYLE_TRUE if self.kind == "dob" else STYLE_RAW
        # about two points per dot column is all the eye (and the braille grid) can
        # resolve: decimate before drawing, which keeps a frame well under a millisecond
        stride = max(1, len(h.t_s) // max(1, 4 * width))
        ts = h.t_s[::-1][::stride][::-1]
        t_end = h.t_s[-1] if h.t_s else 0.0
        t_range = (t_end - self.window_s, t_end)
        rows_each = max(1, height // 2)
        out: list[Text] = []
        for axis, (r, e, est_style) in enumerate(
            ((ref[0], est[0], STYLE_EST), (ref[1], est[1], STYLE_EST_Y))
        ):
            span = symmetric_range(list(r) + list(e), 0.2)
            legend = Text.assemble(
                ("xy"[axis], "bold"), " ",
                (names[1], est_style), fmt(e[-1] if e else None, "+.2f", 6), " ",
                (names[0], ref_style), fmt(r[-1] if r else None, "+.2f", 6),
                (f" ±{span[1]:g}", "dim"),
            )
            out.append(legend)
            plot_rows = rows_each - 1
            if axis == 1:
                plot_rows = max(0, height - len(out))
            if plot_rows <= 0:
                continue
            c = BrailleCanvas(width, plot_rows, t_range, span)
            c.hline(0.0, STYLE_AXIS)
            c.plot(Series(ts, r[::-1][::stride][::-1], ref_style))
            c.plot(Series(ts, e[::-1][::stride][::-1], est_style))
            out.extend(c.lines())
        return out


SEVERITY_STYLE = {0: "bold red", 1: "bold red", 2: "bold red", 3: "red", 4: "yellow", 5: "", 6: "", 7: "dim"}


class LogPanel(RichLog):
    """Vehicle STATUSTEXT, action outcomes and library log records: never over the screen."""

    DEFAULT_CSS = """
    LogPanel { border: round $primary-darken-1; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id, max_lines=500, wrap=True, markup=False, highlight=False)
        self.border_title = "Log"
        self.lines_text: list[str] = []  # plain copy, for tests

    def add(self, event: ConsoleEvent) -> None:
        stamp = f"{event.t_s:7.1f} " if math.isfinite(event.t_s) else "        "
        self.lines_text.append(event.text)
        del self.lines_text[:-500]
        self.write(Text.assemble((stamp, "dim"), (event.text, SEVERITY_STYLE.get(event.severity, ""))))


KEYS: tuple[tuple[str, str, str], ...] = (
    ("a", "arm", "arm"),
    ("t", "takeoff", "take off"),
    ("h", "hold", "hold"),
    ("l", "land", "land"),
    ("d", "toggle_dob", "DOB on/off"),
    ("+", "tau_up", "τ+"),
    ("-", "tau_down", "τ-"),
    ("i", "identify", "identify"),
    ("m", "mission", "mission"),
    ("r", "toggle_log", "log"),
    ("x", "disarm", "disarm"),
    ("q", "quit", "quit"),
)
"""(key shown, app action, label): the one list the bindings and the key bar use."""


class KeyBar(Static):
    """The footer: every control with its key; click a label to do it. Wraps when narrow."""

    DEFAULT_CSS = """
    KeyBar { dock: bottom; height: auto; background: $panel; padding: 0 1; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        parts = []
        for key, action, label in KEYS:
            k = "\\[" if key == "[" else key
            parts.append(f"[@click=app.{action}][b $accent]{k}[/] {label}[/]")
        super().__init__("  ".join(parts), id=id)


class ConfirmScreen(ModalScreen[bool]):
    """A yes/no question (e.g. disarming in the air). y/Enter = yes, n/Esc = no."""

    BINDINGS = [
        Binding("y", "answer(True)", "yes"),
        Binding("n,escape", "answer(False)", "no"),
    ]
    DEFAULT_CSS = """
    ConfirmScreen { align: center middle; }
    ConfirmScreen > Vertical { width: 60; max-width: 95%; height: auto; border: thick $error; background: $surface; padding: 1 2; }
    ConfirmScreen Horizontal { height: auto; align: center middle; margin-top: 1; }
    ConfirmScreen Button { margin: 0 2; }
    ConfirmScreen #question { width: 100%; }
    """

    def __init__(self, question: str) -> None:
        super().__init__()
        self.question = question

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(self.question, id="question")
            with Horizontal():
                yield Button("Yes (y)", variant="error", id="yes")
                yield Button("No (n)", variant="primary", id="no")

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id == "yes")

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)


class PathScreen(ModalScreen[str | None]):
    """Ask for a file path (the mission to load). Enter = start, Esc = cancel."""

    BINDINGS = [Binding("escape", "cancel", "cancel")]
    DEFAULT_CSS = """
    PathScreen { align: center middle; }
    PathScreen > Vertical { width: 70; max-width: 95%; height: auto; border: thick $accent; background: $surface; padding: 1 2; }
    """

    def __init__(self, prompt: str, default: str = "") -> None:
        super().__init__()
        self.prompt = prompt
        self.default = default

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(self.prompt)
            yield Input(value=self.default, id="path")
            yield Label("Enter: load and start    Esc: cancel", classes="hint")

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self.dismiss(event.value.strip() or None)

    def action_cancel(self) -> None:
        self.dismiss(None)
