"""Excite the attitude loop for identification: the signals and the step that flies them.

:func:`excite` (``await excite(vehicle, amplitude_deg=3.0)``) is the procedure behind the
mission step ``type = "identify"``, ``fly --identify`` and the console's identify key; it
flies through :meth:`hexdob_gcs.flight.vehicle.Vehicle.follow`, as any step. It holds
the point the vehicle holds now and adds small roll/pitch offsets to the attitude target
(:meth:`hexdob_gcs.control.controller.Controller.set_excitation`), one axis at a time::

    settle | manoeuvre 1 | settle | manoeuvre 2 (sign flipped) | settle | … | settle

Signals (Δ = ``half_period_s``, A = ``amplitude_deg``; :class:`~hexdob_gcs.flight.mission.ExciteSpec`):

``doublet``   +A for Δ, −A for Δ.
``3211``      +A for 3Δ, −A for 2Δ, +A for Δ, −A for Δ (a 3-2-1-1 multistep).
``step``      +A held for Δ, then back to 0 (give Δ a few time constants of the loop).
``chirp``     A·sin of a logarithmic sweep from ``chirp_f0_hz`` to ``chirp_f1_hz`` over
              ``chirp_duration_s``, faded in and out over the first and last 10 %
              (at most 2 s) so the command never jumps.

Consecutive manoeuvres on an axis alternate their sign, so what a 3-2-1-1 or a step
does to the position cancels pair by pair.

Why the position loop stays on (its output summed with the excitation) rather than
frozen: frozen, nothing holds the vehicle against the wind for the tens of seconds the
manoeuvres take (thesis-sines pushes with up to 5 m/s²), so it would drift off and the
step would abort; summed, the loop holds the point and the DOB keeps cancelling the wind.
The price is feedback: the loop answers the response it sees. Its bandwidth (about
1 rad/s) is well below the excitation's (doublets of Δ = 0.5 s put their energy near
0.5-1 Hz), and ``identify`` fits the command actually sent against the attitude
achieved, which is right whatever part of the command the loop contributed
(IDENTIFY.md: fit command → attitude, the inner loop alone). The DOB is fed the command
sent, excitation included (CONTROL.md care 4), so d̂ stays the disturbance.

The DOB flies the step with a slow, safe τ (``safe_delay_s``, see
:class:`~hexdob_gcs.flight.mission.ExciteSpec`), switched bumplessly at its start and back at
its end (``keep_tau=True`` leaves it for the caller: :mod:`hexdob_gcs.flight.autoid` holds with
it while it fits, then switches to the fitted model or back to the configured τ).

Safety: the offset is added before the controller's tilt and thrust limits, so every
target stays within ``tilt_max_deg`` (an amplitude over half the limit is refused before
anything moves, so the position loop keeps authority). With ``amplitude = "auto"`` (the
default) the amplitude is chosen from the margin the wind leaves: :func:`choose_amplitude`
holds the point for ``probe_s`` first and flies :data:`AUTO_MARGIN_SHARE` of the margin
between the largest tilt commanded there and the limit, at most ``amplitude_deg``; with
less than :data:`AUTO_MIN_AMPLITUDE_DEG` to fly it refuses, before any manoeuvre. The step aborts, puts the
vehicle back to holding the point and raises :class:`ExcitationAborted` naming the
distance, when the vehicle gets more than ``abort_drift_m`` from the point (horizontally
or vertically) beyond what the wind already did to it in the probe's hold (its largest
error there: in a strong wind the cascade alone may hold a metre off, and that is not the
excitation's doing).

Logging: with a ``.tlog`` open, the step writes markers at vehicle time (NAMED_VALUE_FLOAT
``EXCITE`` 1/0/−1 at its start, end, abort; ``EXC_AXIS`` 1 roll / 2 pitch / 0 at each
manoeuvre's start and end) and the same events as STATUSTEXT; the targets themselves are
in the log as sent, so ``hexdob-gcs identify`` finds the manoeuvres by itself.

Timing is vehicle time: the schedule is a function of the step's elapsed vehicle time,
evaluated by the control loop at the start of each period (the excitation reference
below), so a lockstep SITL flies exactly the same excitation as real time.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

from hexdob_gcs.control.stability import DEFAULT_MARGIN, tau_recommended_delay
from hexdob_gcs.flight.errors import FlightAborted
from hexdob_gcs.flight.loop import ControlLoop, LoopSample
from hexdob_gcs.flight.mission import ExciteSpec, HoldReference
from hexdob_gcs.flight.stats import StepStats
from hexdob_gcs.flight.vehicle import Vehicle
from hexdob_gcs.types import Setpoint, Vec3

log = logging.getLogger(__name__)

__all__ = ["AmplitudeChoice", "ExciteSpec", "ExcitationAborted", "ExcitationReference", "Manoeuvre",
           "Schedule", "amplitude_for_margin", "choose_amplitude", "excite", "manoeuvre_length_s", "safe_tau_s",
           "shape"]

#: Largest amplitude, as a fraction of the controller's tilt limit, the step accepts.
MAX_AMPLITUDE_OF_TILT = 0.5
#: ``amplitude = "auto"``: the share of the tilt margin (limit minus the hold's largest
#: commanded tilt) the excitation may take; the rest is the position loop's, for the wind
#: varying beyond what the probe saw and for its own answer to the manoeuvres.
AUTO_MARGIN_SHARE = 0.5
#: ``amplitude = "auto"``: below this amplitude (deg) the step is not flown (the fit needs
#: manoeuvres well above the attitude noise; identify's own floor is 0.5 deg).
AUTO_MIN_AMPLITUDE_DEG = 1.0
#: Fade of a chirp at each end: this fraction of its duration, at most CHIRP_FADE_MAX_S.
CHIRP_FADE = 0.1
CHIRP_FADE_MAX_S = 2.0
#: Marker values (``EXC_AXIS``) of the axes.
AXIS_CODE = {"roll": 1.0, "pitch": 2.0}

EventSink = Callable[[str, int], None]
MarkerSink = Callable[[float, str, float], None]


class ExcitationAborted(FlightAborted):
    """The identify step stopped early (drift, or refused before it began); the vehicle
    holds the point again and the flight can go on. ``stats``: the step's StepStats
    (marked failed with the reason), None when it was refused before it began."""

    stats: StepStats | None = None


# ---------------------------------------------------------------------------------------
# Signals (pure)
# ---------------------------------------------------------------------------------------

#: Length of each signal in units of Δ, and its pieces as (end in Δ, level).
_PIECES: dict[str, tuple[tuple[float, float], ...]] = {
    "doublet": ((1.0, 1.0), (2.0, -1.0)),
    "3211": ((3.0, 1.0), (5.0, -1.0), (6.0, 1.0), (7.0, -1.0)),
    "step": ((1.0, 1.0),),
}


def manoeuvre_length_s(spec: ExciteSpec) -> float:
    """Duration (s) of one manoeuvre of ``spec.signal``."""
    if spec.signal == "chirp":
        return float(spec.chirp_duration_s)
    return _PIECES[spec.signal][-1][0] * spec.half_period_s


def shape(spec: ExciteSpec, t_rel_s: float) -> float:
    """The unit signal (in [−1, 1]) ``t_rel_s`` (s) into one manoeuvre; 0 outside it."""
    length = manoeuvre_length_s(spec)
    if not 0.0 <= t_rel_s < length:
        return 0.0
    if spec.signal == "chirp":
        f0, f1, dur = spec.chirp_f0_hz, spec.chirp_f1_hz, spec.chirp_duration_s
        k = math.log(f1 / f0)
        phase = 2.0 * math.pi * f0 * dur / k * (math.exp(k * t_rel_s / dur) - 1.0)
        fade = min(CHIRP_FADE * dur, CHIRP_FADE_MAX_S)
        edge = min(t_rel_s, dur - t_rel_s) / fade
        env = 1.0 if edge >= 1.0 else 0.5 - 0.5 * math.cos(math.pi * max(edge, 0.0))
        return env * math.sin(phase)
    u = t_rel_s / spec.half_period_s
    for end, level in _PIECES[spec.signal]:
        if u < end:
            return level
    return 0.0


@dataclass(frozen=True)
class Manoeuvre:
    """One manoeuvre: its axis, number on that axis (1-based), sign and times (s, step time)."""

    axis: str
    number: int
    sign: float
    t0_s: float
    t1_s: float


@dataclass(frozen=True)
class Schedule:
    """The whole step as a function of its elapsed time: manoeuvres and total duration."""

    spec: ExciteSpec
    manoeuvres: tuple[Manoeuvre, ...]
    duration_s: float

    @classmethod
    def of(cls, spec: ExciteSpec) -> Schedule:
        axes = ("roll", "pitch") if spec.axes == "both" else (spec.axes,)
        length = manoeuvre_length_s(spec)
        t = spec.settle_s
        out = []
        for axis in axes:
            for i in range(spec.repetitions):
                out.append(Manoeuvre(axis, i + 1, 1.0 if i % 2 == 0 else -1.0, t, t + length))
                t += length + spec.settle_s
        return cls(spec, tuple(out), t)

    def active(self, t_s: float) -> Manoeuvre | None:
        """The manoeuvre running at step time ``t_s`` (s), if any."""
        for m in self.manoeuvres:
            if m.t0_s <= t_s < m.t1_s:
                return m
        return None

    def at(self, t_s: float) -> tuple[float, float]:
        """Roll and pitch offsets (rad) at step time ``t_s`` (s)."""
        m = self.active(t_s)
        if m is None:
            return 0.0, 0.0
        v = m.sign * math.radians(self.spec.amplitude_deg) * shape(self.spec, t_s - m.t0_s)
        return (v, 0.0) if m.axis == "roll" else (0.0, v)

    def describe(self) -> str:
        s = self.spec
        axes = "roll then pitch" if s.axes == "both" else s.axes
        what = (f"chirp {s.chirp_f0_hz:g}-{s.chirp_f1_hz:g} Hz over {s.chirp_duration_s:g} s"
                if s.signal == "chirp" else f"{s.signal} (half period {s.half_period_s:g} s)")
        return (f"{s.repetitions} x {what}, {s.amplitude_deg:g} deg, {axes}, {s.settle_s:g} s settle: "
                f"{self.duration_s:.1f} s")


# ---------------------------------------------------------------------------------------
# The reference the loop flies during the step
# ---------------------------------------------------------------------------------------


class ExcitationReference:
    """Hold ``point`` while setting the controller's excitation for each period.

    The control loop evaluates ``setpoint(t)`` at the start of every period, just before
    the controller's update, with ``t`` the step's elapsed vehicle time: so the offset of
    each target is the schedule at the vehicle time of the state it answers. After
    :meth:`stop` it only holds the point.
    """

    def __init__(self, point: Vec3, yaw_rad: float, schedule: Schedule,
                 set_excitation: Callable[[float, float], None]) -> None:
        self.point = point
        self.yaw_rad = yaw_rad
        self.schedule = schedule
        self._set = set_excitation
        self.stopped = False
        self.problem = ""

    def stop(self) -> None:
        self.stopped = True
        self._apply(0.0, 0.0)

    def _apply(self, roll_rad: float, pitch_rad: float) -> None:
        try:
            self._set(roll_rad, pitch_rad)
        except ValueError as exc:  # never break the loop's period; the step reports it
            self.problem = str(exc)
            self.stopped = True

    def setpoint(self, t_s: float) -> Setpoint:
        if not self.stopped:
            self._apply(*self.schedule.at(t_s))
        return Setpoint(self.point, yaw_rad=self.yaw_rad)


# ---------------------------------------------------------------------------------------
# The procedure
# ---------------------------------------------------------------------------------------


def _refuse(why: str) -> ExcitationAborted:
    return ExcitationAborted(f"identify: {why}")


@dataclass(frozen=True)
class AmplitudeChoice:
    """How the excitation's amplitude was chosen (``amplitude = "auto"``; degrees, s)."""

    mode: str  # "auto" or "fixed"
    amplitude_deg: float  # flown (0: not flown, the margin was too small)
    bound_deg: float  # amplitude_deg of the spec: the largest flown
    tilt_limit_deg: float  # the controller's (the vehicle's own caps it)
    hold_tilt_deg: float  # largest commanded tilt over the probe (nan: fixed)
    probe_s: float  # vehicle time probed (s)
    hold_err_m: float = 0.0  # largest distance from the point over the probe (m; 0: fixed)

    @property
    def margin_deg(self) -> float:
        return self.tilt_limit_deg - self.hold_tilt_deg

    def describe(self) -> str:
        if self.mode == "fixed":
            return f"amplitude {self.amplitude_deg:g} deg (fixed)"
        return (f"amplitude {self.amplitude_deg:.2f} deg: the hold took up to {self.hold_tilt_deg:.1f} deg of "
                f"tilt over {self.probe_s:.1f} s, leaving {self.margin_deg:.1f} deg to the "
                f"{self.tilt_limit_deg:g} deg limit; {AUTO_MARGIN_SHARE:g} of it, at most {self.bound_deg:g} deg")

    def as_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "amplitude_deg": self.amplitude_deg, "bound_deg": self.bound_deg,
                "tilt_limit_deg": self.tilt_limit_deg, "hold_tilt_deg": self.hold_tilt_deg,
                "margin_deg": self.margin_deg, "probe_s": self.probe_s, "text": self.describe()}


def amplitude_for_margin(bound_deg: float, tilt_limit_deg: float, hold_tilt_deg: float) -> float:
    """The ``"auto"`` amplitude (deg): :data:`AUTO_MARGIN_SHARE` of the margin the hold
    leaves to the tilt limit, at most ``bound_deg`` and half the limit; 0 when that is
    below :data:`AUTO_MIN_AMPLITUDE_DEG` (or the hold's tilt is unknown)."""
    if not (math.isfinite(hold_tilt_deg) and math.isfinite(tilt_limit_deg)):
        return 0.0
    a = min(bound_deg, MAX_AMPLITUDE_OF_TILT * tilt_limit_deg,
            AUTO_MARGIN_SHARE * (tilt_limit_deg - max(hold_tilt_deg, 0.0)))
    return round(a, 2) if a >= AUTO_MIN_AMPLITUDE_DEG else 0.0


class _TiltProbe:
    """Sample listener: the largest commanded tilt (deg) of the periods the controller ran."""

    def __init__(self) -> None:
        self.max_deg = -math.inf
        self.max_err_m = 0.0
        self.t0_s = math.nan
        self.t1_s = math.nan

    def __call__(self, s: LoopSample) -> None:
        if s.diag is None or not math.isfinite(s.t_s):
            return
        if not math.isfinite(self.t0_s):
            self.t0_s = s.t_s
        self.t1_s = s.t_s
        self.max_deg = max(self.max_deg, float(s.diag.tilt_deg))
        if s.state is not None:
            p, q = s.state.position_ned_m, s.setpoint.position_ned_m
            err = math.hypot(p[0] - q[0], p[1] - q[1], p[2] - q[2])
            if math.isfinite(err):
                self.max_err_m = max(self.max_err_m, err)


async def choose_amplitude(vehicle: Vehicle, spec: ExciteSpec, *, on_event: EventSink | None = None
                           ) -> tuple[ExciteSpec, AmplitudeChoice]:
    """The spec with its amplitude chosen (``amplitude = "fixed"``: as given, nothing flown).

    ``"auto"``: hold the point held now for ``spec.probe_s`` (vehicle time), take the
    largest tilt the controller commands there, and fly :func:`amplitude_for_margin`.
    Raises :class:`ExcitationAborted` (before any manoeuvre; the vehicle holds) when the
    margin leaves less than :data:`AUTO_MIN_AMPLITUDE_DEG`.
    """
    loop = vehicle.loop
    ctrl: Any = loop.controller
    limit = float(getattr(ctrl, "tilt_max_deg", math.nan))
    if spec.amplitude == "fixed":
        return spec, AmplitudeChoice("fixed", spec.amplitude_deg, spec.amplitude_deg, limit, math.nan, 0.0)
    if not loop.engaged:
        raise FlightAborted("identify: not flying; call takeoff() first")
    probe = _TiltProbe()
    sp = loop.setpoint
    remove = loop.add_sample_listener(probe)
    try:
        await vehicle.follow(HoldReference(sp.position_ned_m, sp.yaw_rad), spec.probe_s, name="identify probe")
    finally:
        remove()
    seen = probe.t1_s - probe.t0_s if math.isfinite(probe.t0_s) else 0.0
    amp = amplitude_for_margin(spec.amplitude_deg, limit, probe.max_deg)
    choice = AmplitudeChoice("auto", amp, spec.amplitude_deg, limit, probe.max_deg, seen, probe.max_err_m)
    if amp <= 0.0:
        raise _refuse(f"not flown: the hold took up to {probe.max_deg:.1f} deg of tilt over {seen:.1f} s, "
                      f"leaving {choice.margin_deg:.1f} deg to the {limit:g} deg tilt limit: an excitation "
                      f"of at least {AUTO_MIN_AMPLITUDE_DEG:g} deg needs {AUTO_MIN_AMPLITUDE_DEG / AUTO_MARGIN_SHARE:g}"
                      " deg of margin; identify in less wind (or fly amplitude = \"fixed\" at your own risk)")
    if on_event is not None:
        on_event(f"identify: {choice.describe()}", 6)
    return dataclasses.replace(spec, amplitude="fixed", amplitude_deg=amp), choice


def safe_tau_s(ctrl: Any, safe_delay_s: float, margin: float = DEFAULT_MARGIN) -> float | None:
    """The τ (s) the DOB flies the excitation with, or None to keep the configured one.

    The τ that keeps ``‖Δ·Q‖∞ ≤ margin`` for ``Δ = e^(−s·safe_delay_s) − 1``, when that is
    above the configured τ (never lowered); None for ``safe_delay_s = 0`` or no DOB.
    """
    if safe_delay_s <= 0.0 or not getattr(ctrl, "has_dob", False) or not hasattr(ctrl, "set_q_tau"):
        return None
    q = ctrl.new_observer().q
    tau = tau_recommended_delay(safe_delay_s, q.a0, q.a1, margin)
    return tau if tau > float(ctrl.q_tau_s) + 1e-9 else None


def _check(loop: ControlLoop, ctrl: Any, spec: ExciteSpec, name: str) -> None:
    """Refuse before anything moves: not flying, a controller that cannot excite, or an
    amplitude over half the tilt limit."""
    if not loop.engaged:
        raise FlightAborted(f"{name}: not flying; call takeoff() first")
    if not hasattr(ctrl, "set_excitation"):
        raise _refuse(f"controller {getattr(ctrl, 'name', type(ctrl).__name__)!r} cannot add an excitation")
    tilt_max = float(ctrl.tilt_max_deg)
    if spec.amplitude_deg > MAX_AMPLITUDE_OF_TILT * tilt_max:
        raise _refuse(f"amplitude {spec.amplitude_deg:g} deg is more than half the tilt limit "
                      f"{tilt_max:g} deg: the position loop must keep authority; lower amplitude_deg")


class _Run:
    """One excitation step as the loop flies it: its progress events and log markers
    (:meth:`on_sample`, a sample listener) and when it ends (:meth:`done`, each period)."""

    def __init__(self, loop: ControlLoop, spec: ExciteSpec, on_event: EventSink | None,
                 on_marker: MarkerSink | None = None, drift_base_m: float = 0.0) -> None:
        self.loop = loop
        self.spec = spec
        #: the abort distance: abort_drift_m beyond the probe hold's own largest error (m)
        self.drift_limit_m = spec.abort_drift_m + max(drift_base_m, 0.0)
        self.on_event = on_event
        self.on_marker = on_marker
        sp = loop.setpoint
        self.point = sp.position_ned_m
        self.schedule = Schedule.of(spec)
        self.ref = ExcitationReference(self.point, sp.yaw_rad, self.schedule,
                                       cast(Any, loop.controller).set_excitation)
        self.active: Manoeuvre | None = None
        self.abort = ""
        self.started = False

    def event(self, text: str, severity: int = 6) -> None:
        log.info("%s", text)
        if self.on_event is not None:
            self.on_event(text, severity)

    def mark(self, t_s: float, marker: str, value: float, text: str | None = None) -> None:
        if self.on_marker is not None:
            try:
                self.on_marker(t_s, marker, value)
            except Exception as exc:  # a recorder must never stop the flight
                log.warning("identify marker not recorded: %r", exc)
        w = self.loop.tlog
        if w is None:
            return
        try:
            w.write_marker(t_s, marker, value)
            if text:
                w.write_statustext(text)
        except Exception as exc:  # the log must never stop the flight
            log.warning("identify marker not logged: %r", exc)

    def on_sample(self, s: LoopSample) -> None:
        el = self.loop.reference_elapsed_s
        if not math.isfinite(el) or not math.isfinite(s.t_s):
            return
        spec = self.spec
        if not self.started:
            self.started = True
            self.mark(s.t_s, "EXCITE", 1.0, f"identify: start {spec.signal} {spec.amplitude_deg:g}deg")
        m = self.schedule.active(el) if not self.ref.stopped else None
        if m is not self.active:
            if self.active is not None:
                self.mark(s.t_s, "EXC_AXIS", 0.0)
            if m is not None:
                self.mark(s.t_s, "EXC_AXIS", AXIS_CODE[m.axis], f"identify: {m.axis} {m.number}/{spec.repetitions}")
                self.event(f"identify: {m.axis} {spec.signal} {m.number}/{spec.repetitions}")
            self.active = m

    def _drift(self, s: LoopSample, el: float) -> str:
        """Why the vehicle is too far from the hold point ("" while it is not)."""
        st = s.state
        if st is None:
            return ""
        point, limit = self.point, self.drift_limit_m
        dh = math.hypot(st.position_ned_m[0] - point[0], st.position_ned_m[1] - point[1])
        dv = abs(st.position_ned_m[2] - point[2])
        if dh <= limit and dv <= limit:
            return ""
        which = f"{dh:.2f} m horizontally" if dh > limit else f"{dv:.2f} m vertically"
        return (f"aborted: the vehicle drifted {which} from the hold point "
                f"(abort at {limit:.2f} m: abort_drift_m = {self.spec.abort_drift_m:g} m beyond the hold's own "
                f"error) at {el:.1f} s into the step; holding the point again")

    def done(self, s: LoopSample) -> bool:
        el = self.loop.reference_elapsed_s
        if self.ref.problem and not self.abort:
            self.abort = f"the controller refused the excitation: {self.ref.problem}"
        if not self.abort:
            self.abort = self._drift(s, el)
        if self.abort:
            self.ref.stop()  # this very period: the next target has no offset
            return True
        return math.isfinite(el) and el >= self.schedule.duration_s

    def end_marks(self, t_last_s: float) -> None:
        """The closing markers, at the step's last vehicle time (else the loop's latest)."""
        last = self.loop.last_sample
        t_mark = t_last_s if math.isfinite(t_last_s) else (last.t_s if last else 0.0)
        if self.active is not None:
            self.mark(t_mark, "EXC_AXIS", 0.0)
        self.mark(t_mark, "EXCITE", -1.0 if self.abort else 0.0,
                  "identify: aborted (drift)" if self.abort else "identify: end")


async def excite(vehicle: Vehicle, spec: ExciteSpec | None = None, *, name: str = "identify",
                 on_event: EventSink | None = None, timeout_s: float | None = None,
                 keep_tau: bool = False, on_marker: MarkerSink | None = None, **fields: Any) -> StepStats:
    """Fly the excitation ``spec`` around the point held now; returns the step's stats.

    ``spec`` is an :class:`~hexdob_gcs.flight.mission.ExciteSpec` (or an identify step:
    its excitation fields are flown), or give its fields (``amplitude_deg=3.0,
    axes="roll"``). With ``amplitude = "auto"`` the amplitude is chosen first
    (:func:`choose_amplitude`: a hold of ``probe_s`` measuring the tilt margin). ``keep_tau``: leave the DOB at the step's safe τ afterwards (the
    caller restores it); after a failure it is always restored. ``on_marker(t_s, name,
    value)``: each marker the tlog gets (``EXCITE``, ``EXC_AXIS``), also without a tlog,
    so an in-flight fit knows the manoeuvres' times as a log of the flight does. ``timeout_s``: wall
    clock (default 60 s + 5 × the schedule's duration).

    Raises
    ------
    ExcitationAborted
        Drift beyond ``spec.abort_drift_m`` (the vehicle holds the point again), an
        amplitude over half the tilt limit, too little tilt margin for an ``"auto"``
        amplitude, or a controller that cannot excite.
    FlightAborted
        Not flying, or the flight itself failed (as any step).
    """
    if spec is not None and fields:
        raise ValueError("give either spec or its fields, not both")
    spec = (spec if spec is not None else ExciteSpec(**fields)).excite_only()
    loop = vehicle.loop
    ctrl: Any = loop.controller
    drift_base_m = 0.0
    if spec.amplitude == "auto":
        _check(loop, ctrl, dataclasses.replace(spec, amplitude_deg=0.0), name)
        spec, choice = await choose_amplitude(vehicle, spec, on_event=on_event)
        drift_base_m = choice.hold_err_m
    _check(loop, ctrl, spec, name)
    run = _Run(loop, spec, on_event, on_marker, drift_base_m)
    tau_cfg = float(ctrl.q_tau_s) if hasattr(ctrl, "q_tau_s") else math.nan
    tau_safe = safe_tau_s(ctrl, spec.safe_delay_s)
    tau_text = (f"; DOB tau {tau_cfg:.3f} -> {tau_safe:.3f} s while exciting (safe for "
                f"{spec.safe_delay_s:g} s of delay)" if tau_safe is not None else "")
    run.event(f"identify: {run.schedule.describe()}, abort beyond {run.drift_limit_m:.2f} m{tau_text}")
    remove = loop.add_sample_listener(run.on_sample)
    wall = timeout_s if timeout_s is not None else 60.0 + 5.0 * run.schedule.duration_s
    t_last = math.nan
    ok = False
    try:
        if tau_safe is not None:
            ctrl.set_q_tau(tau_safe)  # larger than the configured: always accepted, bumpless
        st = await vehicle.follow(run.ref, 0.0, name=name, done=run.done, timeout_s=wall)
        t_last = st.t_end_s
        ok = not run.abort
    finally:
        # stopped, the reference only holds the point: the loop keeps flying it until the
        # next step (or the operator) sets another
        run.ref.stop()
        remove()
        if tau_safe is not None and (not ok or not keep_tau):
            ctrl.set_q_tau(tau_cfg, override=True)  # it flew before: no new check
        run.end_marks(t_last)
    if run.abort:
        st.completed = False
        st.error = run.abort
        run.event(f"identify: {run.abort}", 4)
        exc = _refuse(run.abort)
        exc.stats = st
        raise exc
    run.event(f"identify: excitation done ({st.duration_s:.1f} s, max tilt {st.max_tilt_deg:.1f} deg, "
              f"max error {st.max_err_m:.2f} m)")
    return st
