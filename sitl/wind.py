"""Wind and disturbance models, composable, each described by a TOML file in ``configs/wind/``.

A model answers ``update(t_s, position_ned_m) -> WindSample``: the air velocity (NED, m/s,
the velocity *of the air*, so a wind "from the north" has a negative north component)
and an equivalent acceleration (NED, m/s²) for disturbances given directly as a force per
unit mass (the thesis's own profiles, the tether). The plant turns the air velocity into
a drag force on the relative airspeed and adds ``mass × accel`` as a force.

Models that draw random numbers take their ``numpy.random.Generator`` through
:meth:`Wind.seed`; the plant seeds its wind from its own injected generator, so one seed
fixes a whole run.

TOML layout::

    name = "steady-5"
    description = "..."
    [[component]]
    type = "constant"            # constant | sines | gust-1cos | dryden | tether
    velocity_ned_m_s = [-5.0, 0.0, 0.0]

Several ``[[component]]`` tables add up.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hexdob_gcs.schema import ConfigError, from_dict, spec

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)

WIND_DIR = Path(__file__).resolve().parent.parent / "configs" / "wind"


@dataclass(frozen=True, slots=True)
class WindSample:
    """Air velocity (NED, m/s) and equivalent disturbance acceleration (NED, m/s²) at one time."""

    velocity_ned_m_s: Vec3 = ZERO3
    accel_ned_m_s2: Vec3 = ZERO3


@runtime_checkable
class Wind(Protocol):
    """What the plant needs of a wind model."""

    name: str

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """Wind at simulated time ``t_s`` (s) and position (m, NED)."""
        ...

    def seed(self, rng: np.random.Generator) -> None:
        """Take the generator stochastic parts draw from (and restart them)."""
        ...


# --------------------------------------------------------------------------- models


class ConstantWind:
    """A constant air velocity and/or equivalent acceleration."""

    def __init__(self, velocity_ned_m_s: Sequence[float] = ZERO3, accel_ned_m_s2: Sequence[float] = ZERO3,
                 name: str = "constant") -> None:
        self.name = name
        self._sample = WindSample(_vec3(velocity_ned_m_s), _vec3(accel_ned_m_s2))

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """The constant sample."""
        return self._sample

    def seed(self, rng: np.random.Generator) -> None:
        """Deterministic: nothing to seed."""


@dataclass(frozen=True)
class SineTerm:
    """One sinusoid ``amplitude·sin(2π·freq_hz·t + phase_rad)`` on one NED axis."""

    axis: str = field(default="x", metadata=spec(doc="NED axis", choices=("x", "y", "z")))
    amplitude: float = field(default=0.0, metadata=spec(-1e3, 1e3, "amplitude (m/s or m/s²)"))
    freq_hz: float = field(default=0.1, metadata=spec(0.0, 100.0, "frequency (Hz)"))
    phase_rad: float = field(default=0.0, metadata=spec(-100.0, 100.0, "phase (rad)"))


class SinesWind:
    """Sum of sinusoids on top of an offset, as air velocity or as equivalent acceleration.

    Parameters
    ----------
    quantity
        ``"accel"`` (m/s², the thesis Ch. 6 profile) or ``"velocity"`` (m/s).
    offset
        constant part per NED axis (same unit).
    terms
        the sinusoids.
    """

    def __init__(self, quantity: str, offset: Sequence[float], terms: Sequence[SineTerm],
                 name: str = "sines") -> None:
        if quantity not in ("accel", "velocity"):
            raise ValueError(f"quantity must be 'accel' or 'velocity', got {quantity!r}")
        self.name = name
        self.quantity = quantity
        self.offset = _vec3(offset)
        self._terms = [("xyz".index(t.axis), t.amplitude, 2.0 * math.pi * t.freq_hz, t.phase_rad) for t in terms]

    def value(self, t_s: float) -> Vec3:
        """Offset plus the sinusoids at time ``t_s`` (NED)."""
        v = list(self.offset)
        for ax, amp, w, ph in self._terms:
            v[ax] += amp * math.sin(w * t_s + ph)
        return (v[0], v[1], v[2])

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """The profile at ``t_s``."""
        v = self.value(t_s)
        if self.quantity == "accel":
            return WindSample(ZERO3, v)
        return WindSample(v, ZERO3)

    def seed(self, rng: np.random.Generator) -> None:
        """Deterministic: nothing to seed."""


class CompositeWind:
    """The sum of several models (velocities add, accelerations add)."""

    def __init__(self, parts: Sequence[Wind], name: str = "composite") -> None:
        self.name = name
        self.parts = list(parts)

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """Sum of the parts' samples."""
        vx = vy = vz = ax = ay = az = 0.0
        for p in self.parts:
            s = p.update(t_s, position_ned_m)
            vx += s.velocity_ned_m_s[0]
            vy += s.velocity_ned_m_s[1]
            vz += s.velocity_ned_m_s[2]
            ax += s.accel_ned_m_s2[0]
            ay += s.accel_ned_m_s2[1]
            az += s.accel_ned_m_s2[2]
        return WindSample((vx, vy, vz), (ax, ay, az))

    def seed(self, rng: np.random.Generator) -> None:
        """Give each part its own child generator, in order (deterministic)."""
        for p in self.parts:
            p.seed(np.random.Generator(np.random.PCG64(int(rng.integers(0, 2**63 - 1)))))


def calm() -> CompositeWind:
    """No wind at all."""
    return CompositeWind([], name="calm")


# --------------------------------------------------------------------------- loading


@dataclass(frozen=True)
class ConstantSpec:
    """``type = "constant"``."""

    type: str = "constant"
    velocity_ned_m_s: tuple[float, float, float] = field(default=ZERO3, metadata=spec(-100.0, 100.0, "air velocity (m/s, NED)"))
    accel_ned_m_s2: tuple[float, float, float] = field(default=ZERO3, metadata=spec(-50.0, 50.0, "equivalent acceleration (m/s², NED)"))


@dataclass(frozen=True)
class SinesSpec:
    """``type = "sines"``."""

    type: str = "sines"
    quantity: str = field(default="accel", metadata=spec(doc="what the sines are", choices=("accel", "velocity")))
    offset: tuple[float, float, float] = field(default=ZERO3, metadata=spec(-100.0, 100.0, "constant part (NED)"))
    terms: tuple[SineTerm, ...] = ()


def _build_constant(s: ConstantSpec, name: str) -> Wind:
    return ConstantWind(s.velocity_ned_m_s, s.accel_ned_m_s2, name=name)


def _build_sines(s: SinesSpec, name: str) -> Wind:
    return SinesWind(s.quantity, s.offset, s.terms, name=name)


_BUILDERS: dict[str, tuple[type[Any], Any]] = {
    "constant": (ConstantSpec, _build_constant),
    "sines": (SinesSpec, _build_sines),
}


def wind_from_dict(data: Mapping[str, Any], name: str = "wind") -> CompositeWind:
    """Build a wind from a parsed TOML mapping; errors carry the key path."""
    allowed = {"name", "description", "component"}
    for k in data:
        if k not in allowed:
            raise ConfigError(k, f"unknown key; allowed keys here are: {', '.join(sorted(allowed))}")
    name = str(data.get("name", name))
    comps = data.get("component", [])
    if not isinstance(comps, list):
        raise ConfigError("component", "expected [[component]] tables")
    parts: list[Wind] = []
    for i, c in enumerate(comps):
        path = f"component[{i}]"
        if not isinstance(c, Mapping):
            raise ConfigError(path, "expected a table")
        typ = c.get("type")
        if typ not in _BUILDERS:
            raise ConfigError(f"{path}.type", f"{typ!r} is not one of {', '.join(_BUILDERS)}")
        spec_cls, build = _BUILDERS[typ]
        s = from_dict(spec_cls, c, path)
        parts.append(build(s, f"{name}[{i}]"))
    return CompositeWind(parts, name=name)


def wind_names() -> list[str]:
    """Names of the bundled wind files (``configs/wind/*.toml``)."""
    return sorted(p.stem for p in WIND_DIR.glob("*.toml"))


def load_wind(name_or_path: str | Path, rng: np.random.Generator | None = None) -> CompositeWind:
    """Load ``configs/wind/<name>.toml`` or a TOML file path.

    ``rng`` seeds the stochastic parts now; the plant reseeds them from its own generator
    anyway. Raises :class:`ConfigError` naming the file and key path.
    """
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = WIND_DIR / f"{name_or_path}.toml"
        if not p.exists():
            raise ConfigError("<wind>", f"no wind named {str(name_or_path)!r}; bundled: {', '.join(wind_names())}")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("<file>", f"no such file {str(p)!r}", str(p)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("<toml>", f"not valid TOML: {exc}", str(p)) from None
    try:
        w = wind_from_dict(raw, name=p.stem)
    except ConfigError as exc:
        raise ConfigError(exc.key_path, str(exc).split(": ", 1)[-1], str(p)) from None
    w.seed(rng if rng is not None else np.random.default_rng(0))
    return w


def _vec3(v: Sequence[float]) -> Vec3:
    t = tuple(float(x) for x in v)
    if len(t) != 3 or not all(math.isfinite(x) for x in t):
        raise ValueError(f"expected 3 finite numbers, got {v!r}")
    return (t[0], t[1], t[2])
