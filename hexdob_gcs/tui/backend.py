"""What the console shows and what it can ask for: the :class:`ConsoleBackend` protocol.

The console never talks to the link or the control loop directly. It polls one
immutable :class:`ConsoleView` per screen refresh (10–20 Hz) and calls the backend's
async actions. This keeps the widgets testable from fixed data
(:class:`FixedBackend`, used by the snapshot tests) and keeps the 100–250 Hz
telemetry away from the UI: the live backend (:mod:`hexdob_gcs.tui.live`) coalesces
samples into a :class:`TelemetryHistory` from the control loop's listener, and the
screen reads whatever is latest when it refreshes.

Frames: NED, metres, m/s²; ``x`` = north, ``y`` = east for the 2-D vectors.
This module imports no textual, so the protocol can be implemented anywhere.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from hexdob_gcs.types import (
    ControlDiagnostics,
    FlightMode,
    LandedState,
    Vec2,
    Vec3,
    VehicleStatus,
)


class ActionRefused(Exception):
    """An operator action was not done; ``str(exc)`` is the reason to show.

    The reason comes from the vehicle (COMMAND_ACK result, STATUSTEXT) when the
    vehicle refused, or from the console's own checks (e.g. a τ below the bound).
    """


@dataclass(frozen=True, slots=True)
class LinkView:
    """Link health as shown (from :class:`hexdob_gcs.types.LinkStatus`)."""

    url: str = ""
    connected: bool = False
    heartbeat_age_s: float = float("inf")
    messages_per_s: float = 0.0
    packets_lost: int = 0
    rtt_s: float = float("nan")  # TIMESYNC round trip (link.meter), NaN: not measured
    jitter_s: float = float("nan")  # its spread (p95 - median)
    state_hz: float = float("nan")  # the state rate a radio's plan chose (link.streamplan), NaN: not limited


@dataclass(frozen=True, slots=True)
class DobView:
    """Disturbance observer state: on/off, filter time constant and its bound (s)."""

    has_dob: bool = False
    enabled: bool = False
    q_tau_s: float = float("nan")
    tau_min_s: float = float("nan")
    controller: str = ""
    model: str = ""  # where the model flown comes from (ModelChoice.short), "" when not known
    model_delay_s: float = float("nan")  # the delay the DOB models (the link's round trip in it)


@dataclass(frozen=True, slots=True)
class LoopView:
    """Control-loop timing (from ``ControlLoop.stats()``), milliseconds and hertz."""

    running: bool = False
    rate_hz: float = float("nan")  # measured mean rate
    target_rate_hz: float = float("nan")
    jitter_p99_ms: float = float("nan")  # |period - nominal|, 99th percentile
    latency_p99_ms: float = float("nan")  # telemetry in -> target out
    watchdog: str = "ok"  # "ok", "hold" (d̂ frozen, level), "stop" (not sending)


@dataclass(frozen=True, slots=True)
class Limits:
    """Limits the tilt/thrust bars are drawn against."""

    tilt_max_deg: float = 35.0
    thrust_min_norm: float = 0.0
    thrust_max_norm: float = 1.0


@dataclass(frozen=True, slots=True)
class HistoryView:
    """Time series for the plots, oldest first, all the same length.

    ``t_s`` is vehicle time; the track is north/east position in metres.
    Truth columns are NaN when the vehicle reports no truth (not a SITL).
    """

    t_s: tuple[float, ...] = ()
    d_hat_x: tuple[float, ...] = ()
    d_hat_y: tuple[float, ...] = ()
    true_x: tuple[float, ...] = ()
    true_y: tuple[float, ...] = ()
    u_r_x: tuple[float, ...] = ()
    u_r_y: tuple[float, ...] = ()
    u_x: tuple[float, ...] = ()
    u_y: tuple[float, ...] = ()
    north_m: tuple[float, ...] = ()
    east_m: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class ConsoleView:
    """Everything one screen frame shows, as one immutable value."""

    link: LinkView = field(default_factory=LinkView)
    status: VehicleStatus = field(default_factory=VehicleStatus)
    t_s: float = float("nan")  # vehicle time of the latest sample
    position_ned_m: Vec3 | None = None
    setpoint_ned_m: Vec3 | None = None
    diag: ControlDiagnostics | None = None
    truth_accel_ned_m_s2: Vec3 | None = None
    dob: DobView = field(default_factory=DobView)
    loop: LoopView = field(default_factory=LoopView)
    limits: Limits = field(default_factory=Limits)
    history: HistoryView = field(default_factory=HistoryView)
    activity: str = "idle"  # what the console is doing: idle, taking off, holding, ...
    mission: str = ""  # mission name/step when one runs
    log_path: str | None = None  # .tlog being written, if any
    wind: str = ""  # the wind line (flight.windwatch.console_line), "" when none


@dataclass(frozen=True, slots=True)
class ConsoleEvent:
    """A line for the log panel: vehicle STATUSTEXT, command outcomes, warnings.

    ``t_s`` is vehicle time when known (NaN otherwise): the console prints no wall
    clock, so frames are reproducible.
    """

    text: str
    severity: int = 6  # MAV_SEVERITY: 0 emergency … 3 error, 4 warning, 6 info
    t_s: float = float("nan")


@runtime_checkable
class ConsoleBackend(Protocol):
    """The vehicle and control loop the console shows and commands.

    Every action either completes or raises :class:`ActionRefused` with the reason.
    ``view()`` and ``drain_events()`` are cheap and non-blocking: the screen calls them
    at its refresh rate.
    """

    def view(self) -> ConsoleView: ...

    def drain_events(self) -> list[ConsoleEvent]: ...

    async def start(self) -> None: ...

    async def close(self) -> None: ...

    async def arm(self) -> None: ...

    async def disarm(self, force: bool = False) -> None: ...

    async def takeoff(self, alt_m: float) -> None: ...

    async def hold(self) -> None: ...

    async def land(self) -> None: ...

    async def set_dob(self, enabled: bool) -> None: ...

    async def step_tau(self, up: bool) -> float:
        """Change τ one step; returns the new τ (s). Refused below the stability bound."""
        ...

    async def start_mission(self, path: str) -> None:
        """Load the mission TOML at ``path`` and start it; refused with the file error."""
        ...

    async def start_log(self, path: str | None = None) -> str:
        """Start a .tlog (``None`` = a default name); returns the path."""
        ...

    async def stop_log(self) -> None: ...


@runtime_checkable
class IdentifyingBackend(Protocol):
    """A backend that can identify the inner loop in flight (the console's identify key)."""

    async def identify(self) -> None:
        """Excite roll and pitch around the point held, fit in the background, switch the
        DOB to the fit if it passes its checks (:mod:`hexdob_gcs.flight.autoid`); progress and the
        verdict come as events. Refused when not flying or while another flight action runs."""
        ...


TAU_STEPS_S: tuple[float, ...] = (
    0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.10, 0.12, 0.15, 0.20, 0.25, 0.30, 0.40, 0.50,
)
"""The τ ladder the up/down keys walk (s): fine near the stability bound, coarse above."""


def next_tau_s(current_s: float, up: bool) -> float:
    """The next τ on :data:`TAU_STEPS_S` above (``up``) or below ``current_s``.

    Values off the ladder step to the nearest rung in that direction; the ends clamp.
    """
    if up:
        bigger = [t for t in TAU_STEPS_S if t > current_s + 1e-9]
        return bigger[0] if bigger else TAU_STEPS_S[-1]
    smaller = [t for t in TAU_STEPS_S if t < current_s - 1e-9]
    return smaller[-1] if smaller else TAU_STEPS_S[0]


class TelemetryHistory:
    """Coalesces 100–250 Hz loop samples into plot history at a bounded rate.

    ``push`` is called from the control loop's sample listener, so it does the least
    possible: one time comparison, and at most ``keep_hz`` times a second eleven deque
    appends. Deque appends and tuple copies are atomic under the GIL, so the console may
    read from another thread.

    Parameters
    ----------
    window_s : float
        Seconds of history kept (vehicle time).
    keep_hz : float
        Maximum rate points are kept at; faster samples are dropped (the latest value
        is always available from the view, not from the history).
    """

    COLUMNS = ("t_s", "d_hat_x", "d_hat_y", "true_x", "true_y", "u_r_x", "u_r_y",
               "u_x", "u_y", "north_m", "east_m")

    def __init__(self, window_s: float = 20.0, keep_hz: float = 25.0) -> None:
        n = max(2, int(window_s * keep_hz) + 1)
        self._min_dt_s = 1.0 / keep_hz
        self._last_t_s = -math.inf
        self._rows: deque[tuple[float, ...]] = deque(maxlen=n)

    def push(
        self,
        t_s: float,
        d_hat: Vec2,
        truth: Vec3 | None,
        u_r: Vec2,
        u: Vec2,
        position_ned_m: Vec3,
    ) -> None:
        """Keep one sample if at least ``1/keep_hz`` vehicle seconds passed since the last."""
        if t_s < self._last_t_s:
            # vehicle clock went back (SITL restarted): start over
            self._rows.clear()
        elif t_s - self._last_t_s < self._min_dt_s:
            return
        self._last_t_s = t_s
        tx, ty = (truth[0], truth[1]) if truth is not None else (math.nan, math.nan)
        self._rows.append((t_s, d_hat[0], d_hat[1], tx, ty, u_r[0], u_r[1], u[0], u[1],
                           position_ned_m[0], position_ned_m[1]))

    def clear(self) -> None:
        self._rows.clear()
        self._last_t_s = -math.inf

    def view(self) -> HistoryView:
        rows = tuple(self._rows)
        if not rows:
            return HistoryView()
        cols = list(zip(*rows, strict=True))
        return HistoryView(*(tuple(c) for c in cols))


def _synthetic_history(duration_s: float = 20.0, hz: float = 25.0) -> HistoryView:
    """Deterministic data that looks like a DOB holding in the thesis's sines wind."""
    hist = TelemetryHistory(window_s=duration_s, keep_hz=hz)
    n = int(duration_s * hz)
    for i in range(n):
        t = 10.0 + i / hz
        wx = 0.8 * math.sin(0.5 * t) + 0.3 * math.sin(1.3 * t + 0.4)
        wy = 0.5 * math.sin(0.7 * t + 1.0) - 0.2
        lag = 0.25
        dx = 0.8 * math.sin(0.5 * (t - lag)) + 0.3 * math.sin(1.3 * (t - lag) + 0.4)
        dy = 0.5 * math.sin(0.7 * (t - lag) + 1.0) - 0.2
        urx = 0.3 * math.sin(0.9 * t)
        ury = -0.2 * math.cos(0.6 * t)
        north = 0.12 * math.sin(0.5 * t + 0.7) + 0.04 * math.sin(1.9 * t)
        east = 0.09 * math.sin(0.7 * t + 2.0)
        hist.push(t, (dx, dy), (wx, wy, 0.0), (urx, ury), (urx - dx, ury - dy),
                  (north, east, -2.0))
    return hist.view()


class FixedBackend:
    """A backend with fixed, deterministic data: snapshot tests and layout work.

    Actions change the fixed state the way a vehicle would (arm -> armed, DOB toggle,
    τ steps with the bound enforced) so key handling can be tested without a SITL;
    ``refuse`` maps an action name to a reason to refuse it with.
    """

    def __init__(self, *, in_air: bool = True, refuse: dict[str, str] | None = None) -> None:
        self.refuse = dict(refuse or {})
        self.calls: list[str] = []
        self._armed = in_air
        self._mode = FlightMode.OFFBOARD if in_air else FlightMode.HOLD
        self._landed = LandedState.IN_AIR if in_air else LandedState.ON_GROUND
        self._dob = True
        self._tau_s = 0.25
        self._tau_min_s = 0.041
        self._log: str | None = None
        self._activity = "holding" if in_air else "idle"
        self._mission = ""
        self._events: list[ConsoleEvent] = [
            ConsoleEvent("connected to SITL (PX4 face), system 1", 6, 0.0),
            ConsoleEvent("[vehicle] Armed by external command", 6, 1.2),
            ConsoleEvent("[vehicle] Switched to OFFBOARD", 6, 1.3),
            ConsoleEvent("take-off to 2.0 m done", 6, 6.8),
        ]
        self._history = _synthetic_history()

    def _check(self, name: str) -> None:
        self.calls.append(name)
        if name in self.refuse:
            raise ActionRefused(self.refuse[name])

    def view(self) -> ConsoleView:
        h = self._history
        i = -1
        diag = ControlDiagnostics(
            u_r_m_s2=(h.u_r_x[i], h.u_r_y[i]),
            u_m_s2=(h.u_x[i], h.u_y[i]) if self._dob else (h.u_r_x[i], h.u_r_y[i]),
            d_hat_m_s2=(h.d_hat_x[i], h.d_hat_y[i]),
            tilt_deg=4.1,
            thrust_norm=0.52,
            tilt_saturated=False,
            thrust_saturated=False,
            dob_enabled=self._dob,
        )
        return ConsoleView(
            link=LinkView("udpin:127.0.0.1:14540", True, 0.4, 212.0, 3),
            status=VehicleStatus(
                armed=self._armed,
                mode=self._mode,
                landed_state=self._landed,
                battery_voltage_v=16.2,
                battery_remaining_pct=87.0,
            ),
            t_s=h.t_s[i],
            position_ned_m=(h.north_m[i], h.east_m[i], -2.0 if self._armed else 0.0),
            setpoint_ned_m=(0.0, 0.0, -2.0),
            diag=diag,
            truth_accel_ned_m_s2=(h.true_x[i], h.true_y[i], 0.0),
            dob=DobView(True, self._dob, self._tau_s, self._tau_min_s, "dob", "stored 2026-12-20"),
            loop=LoopView(True, 100.0, 100.0, 0.31, 0.42, "ok"),
            limits=Limits(35.0, 0.05, 0.9),
            history=h,
            activity=self._activity,
            mission=self._mission,
            log_path=self._log,
        )

    def drain_events(self) -> list[ConsoleEvent]:
        out, self._events = self._events, []
        return out

    async def start(self) -> None:
        return None

    async def close(self) -> None:
        return None

    async def arm(self) -> None:
        self._check("arm")
        self._armed = True

    async def disarm(self, force: bool = False) -> None:
        self._check("disarm_force" if force else "disarm")
        self._armed = False

    async def takeoff(self, alt_m: float) -> None:
        self._check("takeoff")
        self._armed = True
        self._landed = LandedState.IN_AIR
        self._mode = FlightMode.OFFBOARD
        self._activity = "holding"

    async def hold(self) -> None:
        self._check("hold")
        self._activity = "holding"

    async def land(self) -> None:
        self._check("land")
        self._activity = "landing"

    async def set_dob(self, enabled: bool) -> None:
        self._check("dob")
        self._dob = enabled

    async def step_tau(self, up: bool) -> float:
        self._check("tau")
        new = next_tau_s(self._tau_s, up)
        if new < self._tau_min_s:
            raise ActionRefused(
                f"τ {new:.3f} s refused: below the stability bound {self._tau_min_s:.3f} s"
            )
        self._tau_s = new
        return new

    async def start_mission(self, path: str) -> None:
        self._check("mission")
        self._mission = path
        self._activity = "mission"

    async def start_log(self, path: str | None = None) -> str:
        self._check("log_start")
        self._log = path or "flight.tlog"
        return self._log

    async def stop_log(self) -> None:
        self._check("log_stop")
        self._log = None

    async def identify(self) -> None:
        self._check("identify")
        t = self._history.t_s[-1]
        old, self._tau_s = self._tau_s, 0.09
        self._events += [
            ConsoleEvent("identify: 5 x doublet (half period 0.5 s), 4 deg, roll then pitch, 3 s settle: "
                         "43.0 s, abort beyond 1.5 m", 6, t),
            ConsoleEvent("identify roll: lag Td 101.2 ms [99.8, 102.9], T_s 0.158 [0.151, 0.166], K 0.99 "
                         "[0.98, 1.0]; held-out NRMSE 0.061 (VAF 99.6 %)", 6, t + 50.0),
            ConsoleEvent(f"identify: tau {old:.3f} s -> {self._tau_s:.3f} s; ||dQ||inf over the fit 0.21 -> "
                         "0.49 (margin 0.5)", 6, t + 50.0),
            ConsoleEvent("identify: APPLIED: all 7 checks passed", 6, t + 50.0),
        ]


def finite(values: Sequence[float]) -> list[float]:
    """The finite values of a sequence (NaN/inf dropped), for ranges and stats."""
    return [v for v in values if math.isfinite(v)]
