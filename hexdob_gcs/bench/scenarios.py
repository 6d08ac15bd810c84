"""Benchmark scenarios: which wind, which path, how long, read from ``configs/bench/*.toml``.

A scenario file names a wind file under ``configs/wind/`` (or a path to one), the path to
hold or track, and the timing of one run::

    name = "thesis-sines"
    description = "sum of sinusoids, -5 to 2.5 m/s^2, x and y (thesis Ch. 6)"
    wind = "thesis-sines"          # configs/wind/thesis-sines.toml, or a path
    path = "hover"                 # "hover" or "figure8"
    duration_s = 60.0              # recorded flight (sim time)
    warmup_s = 5.0                 # excluded from the position metrics
    takeoff_s = 15.0               # climb to the start point before recording

    [hover]
    position_ned_m = [0.0, 0.0, -10.0]

Timeline of one run (vehicle time, lockstep; :mod:`hexdob_gcs.bench.runs`): the
controller engages at a fixed time after the SITL's start and takes off with the flight
procedure (:meth:`hexdob_gcs.api.Vehicle.takeoff`) straight up to the start height
above the take-off point (the SITL's boot point, the NED origin), holds there; record
time 0 is ``takeoff_s`` after the engage; the path starts there; metrics skip
``warmup_s``. The start point must therefore be above the origin (north = east = 0),
and the heading is the take-off heading (``yaw_rad`` = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from hexdob_gcs.schema import ConfigError, load_toml, spec
from hexdob_gcs.types import Setpoint

SUITE: tuple[str, ...] = (
    "calm",
    "steady-5",
    "thesis-sines",
    "tether-pull",
    "gust-1cos",
    "dryden-light",
    "dryden-moderate",
    "fig8-wind",
)
"""The public suite, in report order."""

REPO_ROOT = Path(__file__).resolve().parents[2]
BENCH_DIR = REPO_ROOT / "configs" / "bench"
WIND_DIR = REPO_ROOT / "configs" / "wind"


@dataclass(frozen=True)
class HoverPath:
    """Hold one NED point (m) at a fixed heading (rad)."""

    position_ned_m: tuple[float, float, float] = (0.0, 0.0, -10.0)
    yaw_rad: float = field(default=0.0, metadata=spec(-math.pi, math.pi, "heading (rad)"))


@dataclass(frozen=True)
class Figure8Path:
    """Figure-8 in the north-down plane: x = ax·sin(ωt), z = az·sin(2ωt) about a centre (NED, m).

    The Neural-Fly track (BENCHMARKS.md): ax = 1.25 m, az = 0.75 m, ω = 1 rad/s.
    """

    center_ned_m: tuple[float, float, float] = (0.0, 0.0, -10.0)
    amplitude_x_m: float = field(default=1.25, metadata=spec(0.0, 20.0, "north amplitude (m)"))
    amplitude_z_m: float = field(default=0.75, metadata=spec(0.0, 5.0, "down amplitude (m)"))
    omega_rad_s: float = field(default=1.0, metadata=spec(0.0, 5.0, "angular rate (rad/s)", lo_open=True))
    yaw_rad: float = field(default=0.0, metadata=spec(-math.pi, math.pi, "heading (rad)"))


@dataclass(frozen=True)
class Scenario:
    """One benchmark scenario (see the module docstring for the file format)."""

    name: str
    wind: str
    description: str = ""
    path: str = field(default="hover", metadata=spec(doc="path kind", choices=("hover", "figure8")))
    duration_s: float = field(default=60.0, metadata=spec(1.0, 7200.0, "recorded flight (s)"))
    warmup_s: float = field(default=5.0, metadata=spec(0.0, 600.0, "excluded from metrics (s)"))
    takeoff_s: float = field(default=15.0, metadata=spec(2.0, 120.0, "climb before recording (s)"))
    hover: HoverPath = field(default_factory=HoverPath)
    figure8: Figure8Path = field(default_factory=Figure8Path)
    source: str = ""

    def __post_init__(self) -> None:
        if self.warmup_s >= self.duration_s:
            raise ConfigError(
                "warmup_s",
                f"{self.warmup_s} must be shorter than duration_s {self.duration_s}",
            )
        key = "figure8.center_ned_m" if self.path == "figure8" else "hover.position_ned_m"
        x, y, z = self.start_ned_m
        if abs(x) > 1e-9 or abs(y) > 1e-9:
            raise ConfigError(key, f"{list(self.start_ned_m)}: the bench takes off straight up from the "
                                   "origin (the SITL's boot point); give north = east = 0")
        if not z < -0.5:
            raise ConfigError(key, f"{list(self.start_ned_m)}: the start must be at least 0.5 m above the "
                                   "ground (down < -0.5)")
        yaw = self.figure8.yaw_rad if self.path == "figure8" else self.hover.yaw_rad
        if yaw != 0.0:
            raise ConfigError(key.split(".")[0] + ".yaw_rad",
                              f"{yaw}: the bench flies the take-off heading; use 0")

    @property
    def tracking(self) -> bool:
        """True when the metric is the mean 3-D tracking error (figure-8)."""
        return self.path == "figure8"

    @property
    def start_ned_m(self) -> tuple[float, float, float]:
        """Where the vehicle is flown before recording starts (NED, m)."""
        if self.path == "figure8":
            return self.figure8.center_ned_m
        return self.hover.position_ned_m

    def with_duration(self, duration_s: float | None) -> Scenario:
        """A copy with another recorded duration (warm-up kept below it)."""
        if duration_s is None:
            return self
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ConfigError("--duration", f"must be a positive number of seconds, got {duration_s}")
        from dataclasses import replace

        warm = min(self.warmup_s, 0.5 * duration_s)
        return replace(self, duration_s=float(duration_s), warmup_s=warm)

    def wind_arg(self) -> str:
        """What to pass as the SITL's ``--wind``: a name, or an absolute path to a file."""
        w = self.wind
        if w.endswith(".toml") or "/" in w:
            p = Path(w)
            if not p.is_absolute() and self.source:
                p = Path(self.source).parent / p
            return str(p.resolve())
        return w

    def setpoint_at(self, t_s: float) -> Setpoint:
        """The setpoint at record time ``t_s`` (s; negative during take-off) about the
        configured start point."""
        return self.path_setpoint(t_s, self.start_ned_m, self.hover.yaw_rad if self.path == "hover"
                                  else self.figure8.yaw_rad)

    def path_setpoint(self, t_s: float, center_ned_m: tuple[float, float, float],
                      yaw_rad: float = 0.0) -> Setpoint:
        """The setpoint at record time ``t_s`` (s) of the path about ``center_ned_m`` (NED, m),
        at heading ``yaw_rad``: the point itself for a hover and at ``t_s <= 0``."""
        if self.path == "figure8" and t_s > 0.0:
            f = self.figure8
            w = f.omega_rad_s
            cx, cy, cz = center_ned_m
            s1, c1 = math.sin(w * t_s), math.cos(w * t_s)
            s2, c2 = math.sin(2 * w * t_s), math.cos(2 * w * t_s)
            return Setpoint(
                position_ned_m=(cx + f.amplitude_x_m * s1, cy, cz + f.amplitude_z_m * s2),
                velocity_ned_m_s=(f.amplitude_x_m * w * c1, 0.0, 2 * w * f.amplitude_z_m * c2),
                accel_ned_m_s2=(-f.amplitude_x_m * w * w * s1, 0.0, -4 * w * w * f.amplitude_z_m * s2),
                yaw_rad=yaw_rad,
            )
        cx, cy, cz = center_ned_m
        return Setpoint(position_ned_m=(cx, cy, cz), yaw_rad=yaw_rad)


def available() -> list[str]:
    """Names of the scenario files under ``configs/bench/``."""
    return sorted(p.stem for p in BENCH_DIR.glob("*.toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """Load a scenario by suite name (``configs/bench/<name>.toml``) or by file path.

    Raises :class:`ConfigError` naming the file and key, or listing the known names.
    """
    p = Path(name_or_path)
    if not (name_or_path.endswith(".toml") or p.exists()):
        p = BENCH_DIR / f"{name_or_path}.toml"
        if not p.exists():
            raise ConfigError(
                "--scenario",
                f"unknown scenario {name_or_path!r}; known: {', '.join(available())} (or give a .toml path)",
            )
    scn = load_toml(Scenario, p)
    from dataclasses import replace

    return replace(scn, source=str(p.resolve()))


def load_suite(names: list[str] | None = None) -> list[Scenario]:
    """Load the named scenarios (default: :data:`SUITE`), in the given order."""
    return [load_scenario(n) for n in (names or list(SUITE))]
