"""Scripted offboard missions: TOML files and the references they fly.

A mission file is a ``[mission]`` table of defaults and an array of ``[[step]]`` tables,
each with a ``type``::

    [mission]
    name = "hover"
    dob = true                 # default for every step
    speed_m_s = 1.0            # default horizontal speed limit
    climb_speed_m_s = 0.5      # default vertical speed limit

    [[step]]
    type = "takeoff"
    alt_m = 2.0

    [[step]]
    type = "hold"
    duration_s = 30.0

    [[step]]
    type = "goto"
    position_ned_m = [2.0, 0.0, -2.0]

    [[step]]
    type = "path"
    shape = "figure8"
    size_m = 1.5
    period_s = 16.0

    [[step]]
    type = "identify"          # doublets on roll, then pitch, to identify the inner loop
    amplitude_deg = 4.0
    half_period_s = 0.5

    [[step]]
    type = "land"

Every step accepts ``dob`` (bool: DOB correction on or off during the step; switching
is bumpless), ``speed_m_s`` and ``climb_speed_m_s`` (limits of the reference, m/s).
Errors name the step (1-based, as a reader counts them in the file) and the field, e.g.
``step 3 (goto).position_ned_m: expected an array of 3 values, got 2``.

The references are pure functions of the step's elapsed **vehicle** time, so a lockstep
or sped-up SITL flies the same mission as real time does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path
from typing import Any

from hexdob_gcs.control.geofence import Geofence
from hexdob_gcs.schema import ConfigError, from_dict, load_toml_table, spec
from hexdob_gcs.types import Setpoint, Vec3

# -- step definitions ---------------------------------------------------------------------


@dataclass(frozen=True)
class StepCommon:
    """Fields every step has; ``None`` means the mission default."""

    dob: bool | None = None
    speed_m_s: float | None = field(default=None, metadata=spec(0.0, 15.0, "horizontal speed limit (m/s)", lo_open=True))
    climb_speed_m_s: float | None = field(default=None, metadata=spec(0.0, 5.0, "vertical speed limit (m/s)", lo_open=True))
    yaw_deg: float | None = field(default=None, metadata=spec(-180.0, 180.0, "heading to hold (deg)"))


@dataclass(frozen=True)
class TakeoffStep(StepCommon):
    """Climb straight up from where the vehicle is to ``alt_m`` above it."""

    alt_m: float = field(default=2.0, metadata=spec(0.2, 100.0, "height above the take-off point (m)"))
    settle_s: float = field(default=1.0, metadata=spec(0.0, 60.0, "time to stay at the top before the next step (s)"))


@dataclass(frozen=True)
class GotoStep(StepCommon):
    """Fly in a straight line to an NED point at the speed limits, then settle."""

    position_ned_m: Vec3 = (0.0, 0.0, -2.0)
    tolerance_m: float = field(default=0.3, metadata=spec(0.01, 10.0, "arrival radius (m)", lo_open=True))
    settle_s: float = field(default=1.0, metadata=spec(0.0, 60.0, "time to stay within tolerance (s)"))
    timeout_s: float = field(default=60.0, metadata=spec(1.0, 3600.0, "give up after (s)"))

    def __post_init__(self) -> None:
        for i, v in enumerate(self.position_ned_m):
            if not math.isfinite(v) or abs(v) > 1000.0:
                raise ConfigError(f"position_ned_m[{i}]", f"{v!r} is out of range; allowed [-1000, 1000] m")
        if self.position_ned_m[2] > 0.0:
            raise ConfigError("position_ned_m[2]", f"down = {self.position_ned_m[2]} m is below the ground (NED: up is negative)")


@dataclass(frozen=True)
class HoldStep(StepCommon):
    """Hold the current reference point for ``duration_s``."""

    duration_s: float = field(default=10.0, metadata=spec(0.0, 3600.0, "how long to hold (s)", lo_open=True))


PATH_SHAPES = ("figure8", "circle", "line")


@dataclass(frozen=True)
class PathStep(StepCommon):
    """Fly a closed path around the point the vehicle holds when the step starts.

    ``figure8``: a lemniscate of Gerono, ``size_m`` half-width along north and half of
    that along east; ``circle``: radius ``size_m``; ``line``: ``size_m`` north and back.
    One lap takes ``period_s``; the reference eases in and out over a quarter lap so it
    starts and ends at rest.
    """

    shape: str = field(default="figure8", metadata=spec(doc="path shape", choices=PATH_SHAPES))
    size_m: float = field(default=1.5, metadata=spec(0.0, 100.0, "path size (m)", lo_open=True))
    period_s: float = field(default=16.0, metadata=spec(1.0, 600.0, "time of one lap (s)"))
    laps: int = field(default=1, metadata=spec(1, 100, "number of laps"))


#: Excitation signals of the identify step (:mod:`hexdob_gcs.flight.excite`).
EXCITE_SIGNALS = ("doublet", "3211", "step", "chirp")
#: Axes the identify step excites: one, or both one after the other (roll first).
EXCITE_AXES = ("roll", "pitch", "both")
EXCITE_AMPLITUDE = ("auto", "fixed")


@dataclass(frozen=True)
class ExciteSpec:
    """The excitation of an identify step (and of :func:`hexdob_gcs.flight.excite.excite`).

    Roll/pitch offsets added to the attitude target around a steady hover, one axis at a
    time, ``repetitions`` manoeuvres per axis with ``settle_s`` of quiet hover before,
    between and after them (see :mod:`hexdob_gcs.flight.excite` for the shapes). Consecutive
    manoeuvres alternate their sign so that the drift they cause cancels.

    ``half_period_s`` is Δ: each half of a doublet, the unit of a 3-2-1-1 (3Δ, 2Δ, Δ, Δ),
    the hold time of a step. Keep it near the inner loop's own time scale (delay plus time
    constant): 0.5 s identifies the bundled SITL's loop well, 0.3 s biased its lag fit.

    ``amplitude = "auto"`` (the default): the step first holds the point for ``probe_s``,
    measuring the largest tilt the controller commands there (what the wind takes), and
    flies ``min(amplitude_deg, half the margin left to the tilt limit)``
    (:func:`hexdob_gcs.flight.excite.choose_amplitude`): in calm air the amplitude asked
    for, in a strong wind less, and no step at all (a reported refusal) when the margin
    leaves less than 1 deg. ``"fixed"`` flies ``amplitude_deg`` as given (refused above
    half the tilt limit).

    ``safe_delay_s``: the model is what is in doubt, so the DOB flies the step with its τ
    raised (bumplessly, never lowered) to the one that keeps ‖Δ·Q‖∞ ≤ 0.5 for this much
    unmodelled delay: a DOB whose configured model is wrong enough to oscillate (the
    bundled SITL at 0.17 s of delay with the default config does, at the tilt limit)
    calms down and still holds the point against the wind while the manoeuvres run.
    """

    signal: str = field(default="doublet", metadata=spec(doc="excitation signal", choices=EXCITE_SIGNALS))
    amplitude_deg: float = field(default=4.0, metadata=spec(0.0, 15.0, "roll/pitch offset amplitude (deg); "
                                                            "with amplitude = auto, the largest flown",
                                                            lo_open=True))
    amplitude: str = field(default="auto", metadata=spec(doc="auto: the amplitude is chosen from the tilt "
                                                         "margin the wind leaves, measured over probe_s of "
                                                         "hold before the step (at most amplitude_deg); "
                                                         "fixed: amplitude_deg as given",
                                                         choices=EXCITE_AMPLITUDE))
    probe_s: float = field(default=8.0, metadata=spec(1.0, 120.0, "amplitude = auto: hold this long (s) "
                                                      "before the step, measuring the tilt the wind takes "
                                                      "(cover a gust or a wind period)"))
    half_period_s: float = field(default=0.5, metadata=spec(0.05, 5.0, "doublet half / 3-2-1-1 unit / step "
                                                            "hold time Δ (s)"))
    repetitions: int = field(default=5, metadata=spec(1, 50, "manoeuvres per axis (chirp: sweeps per axis)"))
    axes: str = field(default="both", metadata=spec(doc="axes to excite (both: roll, then pitch)",
                                                    choices=EXCITE_AXES))
    settle_s: float = field(default=3.0, metadata=spec(1.0, 60.0, "quiet hover before, between and after "
                                                       "the manoeuvres (s)"))
    chirp_f0_hz: float = field(default=0.2, metadata=spec(0.02, 10.0, "chirp start frequency (Hz)"))
    chirp_f1_hz: float = field(default=3.0, metadata=spec(0.05, 20.0, "chirp end frequency (Hz)"))
    chirp_duration_s: float = field(default=30.0, metadata=spec(2.0, 300.0, "one chirp sweep (s)"))
    abort_drift_m: float = field(default=1.5, metadata=spec(0.0, 50.0, "abort when this far (m) from the "
                                                            "hold point, horizontally or vertically",
                                                            lo_open=True))
    safe_delay_s: float = field(default=0.3, metadata=spec(0.0, 2.0, "fly the excitation with the DOB's tau "
                                                           "raised to keep the margin for this much unmodelled "
                                                           "delay (s); 0: the configured tau"))

    def __post_init__(self) -> None:
        if self.chirp_f1_hz <= self.chirp_f0_hz:
            raise ConfigError("chirp_f1_hz", f"{self.chirp_f1_hz} Hz must be above chirp_f0_hz = "
                              f"{self.chirp_f0_hz} Hz")

    def excite_only(self) -> ExciteSpec:
        """The excitation fields alone (an :class:`IdentifyStep` is also an ExciteSpec)."""
        return ExciteSpec(**{f.name: getattr(self, f.name) for f in fields(ExciteSpec)})


IDENTIFY_ON_ABORT = ("fail", "continue")


@dataclass(frozen=True)
class IdentifyStep(StepCommon, ExciteSpec):
    """Excite the attitude loop around the current point (``type = "identify"``).

    The excitation fields are :class:`ExciteSpec`'s. ``fit`` fits the inner-loop model
    from the step's data after it (in a worker process; the vehicle holds meanwhile) and
    reports it; ``apply`` also switches the DOB to it, bumplessly, when the fit passes the
    quality checks of :mod:`hexdob_gcs.flight.autoid` (a refused fit keeps the configured model
    and never fails the mission). ``on_abort``: what an excitation aborted for drift does:
    ``"fail"`` fails the step and the mission (the vehicle is left holding the point),
    ``"continue"`` reports it and goes on with the next step. ``draws`` and ``seed``: the
    fit's bootstrap (as ``hexdob-gcs identify --draws --seed``).
    """

    fit: bool = True
    apply: bool = False
    on_abort: str = field(default="fail", metadata=spec(doc="mission on an aborted excitation",
                                                        choices=IDENTIFY_ON_ABORT))
    draws: int = field(default=200, metadata=spec(20, 2000, "bootstrap draws of the fit (as identify's "
                                                           "default: the same log gives the same answer)"))
    seed: int = field(default=0, metadata=spec(0, 2**31 - 1, "seed of the fit's bootstrap"))


@dataclass(frozen=True)
class LandStep(StepCommon):
    """Descend at the climb speed limit until on the ground, then disarm."""

    disarm: bool = True
    timeout_s: float = field(default=60.0, metadata=spec(1.0, 3600.0, "give up after (s)"))


Step = TakeoffStep | GotoStep | HoldStep | PathStep | LandStep | IdentifyStep

STEP_TYPES: dict[str, type[Any]] = {
    "takeoff": TakeoffStep,
    "goto": GotoStep,
    "hold": HoldStep,
    "path": PathStep,
    "land": LandStep,
    "identify": IdentifyStep,
}


@dataclass(frozen=True)
class MissionDefaults:
    """The ``[mission]`` table."""

    name: str = "mission"
    dob: bool = True
    speed_m_s: float = field(default=1.0, metadata=spec(0.0, 15.0, "horizontal speed limit (m/s)", lo_open=True))
    climb_speed_m_s: float = field(default=0.5, metadata=spec(0.0, 5.0, "vertical speed limit (m/s)", lo_open=True))
    on_exit: str = field(default="hold", metadata=spec(doc="mode to leave the vehicle in", choices=("hold", "land")))
    identify: str = field(default="auto", metadata=spec(
        doc="a vehicle with no model of its own: auto = hold with the cascade alone, identify it after the "
            "take-off and fly the DOB on it; never = the cascade alone (hexdob_gcs.flight.ownmodel)",
        choices=("auto", "never")))


@dataclass(frozen=True)
class GeofenceSpec:
    """The ``[geofence]`` table: a cylinder around the take-off point (see ``control/geofence.py``)."""

    radius_m: float = field(metadata=spec(0.5, 10000.0, "horizontal radius from the take-off point (m)"))
    max_alt_m: float = field(metadata=spec(0.5, 10000.0, "ceiling above the take-off point (m)"))
    min_alt_m: float = field(default=0.0, metadata=spec(0.0, 10000.0, "floor above the take-off point (m), 0 = none"))
    land_after_s: float = field(default=5.0, metadata=spec(0.0, 600.0, "hold at the fence this long, then land (s)"))
    margin_m: float = field(default=0.5, metadata=spec(0.0, 100.0, "setpoints stay this far inside (m)"))

    def fence(self) -> Geofence:
        return Geofence(self.radius_m, self.max_alt_m, self.min_alt_m, self.land_after_s, self.margin_m)


@dataclass(frozen=True)
class Mission:
    """A validated mission: defaults and the steps in order."""

    defaults: MissionDefaults
    steps: tuple[Step, ...]
    source: str | None = None
    geofence: GeofenceSpec | None = None

    def step_name(self, index: int) -> str:
        """``"step 3 (goto)"`` for the 0-based ``index``."""
        return f"step {index + 1} ({step_type(self.steps[index])})"

    def dob_for(self, step: Step) -> bool:
        return self.defaults.dob if step.dob is None else step.dob

    def speed_for(self, step: Step) -> float:
        return self.defaults.speed_m_s if step.speed_m_s is None else step.speed_m_s

    def climb_speed_for(self, step: Step) -> float:
        return self.defaults.climb_speed_m_s if step.climb_speed_m_s is None else step.climb_speed_m_s


def step_type(step: Step) -> str:
    for name, cls in STEP_TYPES.items():
        if type(step) is cls:
            return name
    raise TypeError(f"not a mission step: {step!r}")


def parse_mission(data: dict[str, Any], source: str | None = None) -> Mission:
    """Validate a mission mapping (as read from TOML); :class:`ConfigError` names step and field."""
    unknown = sorted(set(data) - {"mission", "step", "geofence"})
    if unknown:
        raise ConfigError(unknown[0], "unknown top-level key; a mission has a [mission] table, [[step]] tables "
                          "and optionally a [geofence] table", source)
    try:
        defaults = from_dict(MissionDefaults, data.get("mission", {}), "mission")
        fence = from_dict(GeofenceSpec, data["geofence"], "geofence") if "geofence" in data else None
        if fence is not None:
            try:
                fence.fence()
            except ValueError as exc:
                raise ConfigError("geofence", str(exc).removeprefix("geofence "), source) from None
    except ConfigError as exc:
        raise ConfigError(exc.key_path, str(exc).split(": ", 1)[-1], source) from None
    raw_steps = data.get("step", [])
    if not isinstance(raw_steps, list) or not raw_steps:
        raise ConfigError("step", "a mission needs at least one [[step]] table", source)
    steps: list[Step] = []
    for i, raw in enumerate(raw_steps):
        if not isinstance(raw, dict):
            raise ConfigError(f"step {i + 1}", "expected a table ([[step]])", source)
        kind = raw.get("type")
        if kind not in STEP_TYPES:
            raise ConfigError(
                f"step {i + 1}.type",
                f"{kind!r} is not a step type; use one of {', '.join(STEP_TYPES)}",
                source,
            )
        body = {k: v for k, v in raw.items() if k != "type"}
        where = f"step {i + 1} ({kind})"
        try:
            step = from_dict(STEP_TYPES[kind], body, "")
        except ConfigError as exc:
            msg = str(exc).split(": ", 1)[-1] if exc.key_path else str(exc)
            raise ConfigError(f"{where}.{exc.key_path}", msg, source) from None
        steps.append(step)
    return Mission(defaults, tuple(steps), source, fence)


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission TOML file."""
    p = Path(path)
    data = load_toml_table(p, what="mission file")
    return parse_mission(data, str(p))


# -- references -----------------------------------------------------------------------------


_ZERO3: Vec3 = (0.0, 0.0, 0.0)


def _smoothstep(x: float) -> float:
    """C¹ ease 0 → 1 on [0, 1] (3x² − 2x³)."""
    x = min(1.0, max(0.0, x))
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class LineReference:
    """Move from ``start`` to ``end`` (NED, m) within speed limits, then stay at ``end``.

    The speed along the line follows a trapezoid with acceleration ``accel_m_s2`` so the
    reference starts and stops at rest; horizontal and vertical speeds are each kept
    under their limits by scaling the cruise speed.
    """

    start: Vec3
    end: Vec3
    speed_m_s: float
    climb_speed_m_s: float
    accel_m_s2: float = 0.5
    yaw_rad: float = 0.0

    @cached_property
    def length_m(self) -> float:
        return math.dist(self.start, self.end)

    @cached_property
    def cruise_m_s(self) -> float:
        d = [e - s for s, e in zip(self.start, self.end, strict=True)]
        length = self.length_m
        if length < 1e-9:
            return self.speed_m_s
        h = math.hypot(d[0], d[1]) / length
        v = abs(d[2]) / length
        limits = [self.speed_m_s / h if h > 1e-9 else math.inf, self.climb_speed_m_s / v if v > 1e-9 else math.inf]
        return min(limits)

    @cached_property
    def duration_s(self) -> float:
        length, vmax, a = self.length_m, self.cruise_m_s, self.accel_m_s2
        if length < 1e-9:
            return 0.0
        if length < vmax * vmax / a:  # triangle profile
            return 2.0 * math.sqrt(length / a)
        return length / vmax + vmax / a

    def _progress(self, t_s: float) -> tuple[float, float, float]:
        """Distance, speed and acceleration along the line at ``t_s``."""
        length, a = self.length_m, self.accel_m_s2
        if length < 1e-9:
            return 0.0, 0.0, 0.0
        vmax = min(self.cruise_m_s, math.sqrt(length * a))
        t_acc = vmax / a
        t_total = self.duration_s
        t = min(max(t_s, 0.0), t_total)
        if t < t_acc:
            return 0.5 * a * t * t, a * t, a
        if t > t_total - t_acc:
            r = t_total - t
            return length - 0.5 * a * r * r, a * r, -a if r > 0 else 0.0
        return 0.5 * a * t_acc * t_acc + vmax * (t - t_acc), vmax, 0.0

    @cached_property
    def _unit(self) -> Vec3:
        """The line's unit direction (NED); zeros for a point (where it is not used)."""
        length = self.length_m
        u0, u1, u2 = ((e - st) / length if length >= 1e-9 else 0.0
                      for st, e in zip(self.start, self.end, strict=True))
        return (u0, u1, u2)

    def setpoint(self, t_s: float) -> Setpoint:
        s, v, acc = self._progress(t_s)
        if self.length_m < 1e-9:
            return Setpoint(self.end, yaw_rad=self.yaw_rad)
        u0, u1, u2 = self._unit
        st = self.start
        pos = (st[0] + u0 * s, st[1] + u1 * s, st[2] + u2 * s)
        vel = (u0 * v, u1 * v, u2 * v)
        accel = (u0 * acc, u1 * acc, u2 * acc)
        return Setpoint(pos, vel, accel, self.yaw_rad)


@dataclass(frozen=True)
class PathReference:
    """A closed path (figure-8, circle, line) around ``center`` (NED, m), eased in and out.

    The phase θ(t) advances at 2π/period after a quarter-lap ease-in and slows to rest
    at the end, so position, velocity and acceleration are continuous.
    """

    center: Vec3
    shape: str
    size_m: float
    period_s: float
    laps: int = 1
    yaw_rad: float = 0.0

    @property
    def duration_s(self) -> float:
        # ease-in and ease-out each take half a lap of time and cover a quarter lap, so
        # the total phase is exactly 2π·laps
        return self.period_s * (self.laps + 0.5)

    def _phase(self, t_s: float) -> tuple[float, float, float]:
        """θ, θ̇, θ̈ with a linear ramp of θ̇ over ``t_ramp`` at each end."""
        w = 2.0 * math.pi / self.period_s
        t_ramp = 0.5 * self.period_s
        total = self.duration_s
        t = min(max(t_s, 0.0), total)
        alpha = w / t_ramp
        if t < t_ramp:
            return 0.5 * alpha * t * t, alpha * t, alpha
        if t > total - t_ramp:
            r = total - t
            theta_end = 2.0 * math.pi * self.laps
            return theta_end - 0.5 * alpha * r * r, alpha * r, -alpha if r > 0 else 0.0
        return 0.5 * alpha * t_ramp * t_ramp + w * (t - t_ramp), w, 0.0

    def _shape(self, th: float) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """Offset, d/dθ and d²/dθ² (north, east) of the shape at phase θ, zero at θ = 0."""
        a = self.size_m
        if self.shape == "figure8":
            # Gerono lemniscate through the centre: n = a sin θ, e = (a/2) sin 2θ
            return (
                (a * math.sin(th), 0.5 * a * math.sin(2 * th)),
                (a * math.cos(th), a * math.cos(2 * th)),
                (-a * math.sin(th), -2.0 * a * math.sin(2 * th)),
            )
        if self.shape == "circle":
            # a circle through the start point, centred size_m to the east of it
            return (
                (a * math.sin(th), a * (1.0 - math.cos(th))),
                (a * math.cos(th), a * math.sin(th)),
                (-a * math.sin(th), a * math.cos(th)),
            )
        # line: north and back
        return ((a * math.sin(th), 0.0), (a * math.cos(th), 0.0), (-a * math.sin(th), 0.0))

    def setpoint(self, t_s: float) -> Setpoint:
        th, thd, thdd = self._phase(t_s)
        (pn, pe), (dn, de), (ddn, dde) = self._shape(th)
        pos = (self.center[0] + pn, self.center[1] + pe, self.center[2])
        vel = (dn * thd, de * thd, 0.0)
        accel = (ddn * thd * thd + dn * thdd, dde * thd * thd + de * thdd, 0.0)
        return Setpoint(pos, vel, accel, self.yaw_rad)


@dataclass(frozen=True)
class HoldReference:
    """Stay at ``point`` (NED, m)."""

    point: Vec3
    yaw_rad: float = 0.0

    def setpoint(self, t_s: float) -> Setpoint:
        return Setpoint(self.point, _ZERO3, _ZERO3, self.yaw_rad)


Reference = LineReference | PathReference | HoldReference


def horizontal_error_m(position_ned_m: Vec3, setpoint: Setpoint) -> float:
    """Horizontal distance (m) between a position and a setpoint's position."""
    return math.hypot(position_ned_m[0] - setpoint.position_ned_m[0], position_ned_m[1] - setpoint.position_ned_m[1])
