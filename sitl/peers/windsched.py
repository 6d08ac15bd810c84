"""The project's wind files as ArduPilot ``SIM_WIND_*`` settings on simulated time (pure).

ArduPilot's SITL takes one uniform horizontal air velocity, as a speed ``SIM_WIND_SPD``
(m/s) and the direction it blows FROM ``SIM_WIND_DIR`` (degrees, 0 = from the north,
90 = from the east), plus ``SIM_WIND_TURB`` (m/s) for its own random turbulence. With
``SIM_WIND_T = 1`` the speed is the same at every height. It has no equivalent
acceleration (a force per unit mass), no position-dependent wind and, through these
parameters, no vertical mean wind.

So a wind file can drive it when every ``[[component]]`` is one of

- ``constant`` with only a horizontal ``velocity_ned_m_s``;
- ``sines`` with ``quantity = "velocity"`` and only x/y terms and offset;
- ``gust-1cos`` with a horizontal mean and gust direction;
- ``dryden`` with a horizontal mean: the mean is driven as above and the turbulence maps
  onto ``SIM_WIND_TURB`` (see :func:`dryden_turb_m_s`).

Anything else is refused with :class:`WindNotExpressible`, naming the component and why.

Conversions (NED, air velocity = the velocity *of the air*)::

    speed = hypot(v_n, v_e)
    from_dir_deg = atan2(-v_e, -v_n) in degrees, in [0, 360)
    v_n = -speed·cos(from_dir), v_e = -speed·sin(from_dir)

which is ArduPilot's own: its simulator sets the air velocity to
``-SPD·(cos DIR, sin DIR, 0)`` (``SIM_Aircraft.cpp``, ``update_wind``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from sitl.wind import (
    CompositeWind,
    ConstantWind,
    DrydenWind,
    OneMinusCosineGust,
    SinesWind,
    TetherPull,
    Wind,
    load_wind,
)

Vec3 = tuple[float, float, float]

#: Horizontal speeds below this are treated as calm (no meaningful direction), m/s.
CALM_M_S = 1e-6
#: How far from zero a vertical part or an acceleration may be and still count as zero.
_ZERO_TOL = 1e-9


class WindNotExpressible(ValueError):
    """A wind (component) that ArduPilot's ``SIM_WIND_*`` cannot reproduce.

    ``component`` names it (``thesis-sines[0] (sines, quantity = "accel")``), ``reason``
    says why; the message holds both and what can be used instead.
    """

    def __init__(self, wind_name: str, component: str, reason: str) -> None:
        self.wind_name = wind_name
        self.component = component
        self.reason = reason
        super().__init__(
            f"wind {wind_name!r}: component {component} cannot be expressed as ArduPilot's "
            f"SIM_WIND_* (a uniform horizontal air velocity plus SIM_WIND_TURB): {reason}. "
            "Usable on ArduPilot: constant, velocity sines, gust-1cos and dryden components "
            "with horizontal air velocities only (e.g. calm, steady-5, gust-1cos, fig8-wind, "
            "dryden-light)")


@dataclass(frozen=True, slots=True)
class SimWind:
    """One ArduPilot wind setting.

    Attributes
    ----------
    speed_m_s
        ``SIM_WIND_SPD``, m/s, ≥ 0.
    from_dir_deg
        ``SIM_WIND_DIR``, degrees the wind comes FROM (0 = north, 90 = east).
    turb_m_s
        ``SIM_WIND_TURB``, m/s.
    """

    speed_m_s: float
    from_dir_deg: float
    turb_m_s: float

    def air_velocity_ned_m_s(self) -> Vec3:
        """The mean air velocity this setting makes (NED, m/s; turbulence not included)."""
        return sim_wind_to_air_velocity(self.speed_m_s, self.from_dir_deg)


def air_velocity_to_sim_wind(v_n_m_s: float, v_e_m_s: float,
                             previous_from_deg: float | None = None) -> tuple[float, float]:
    """Horizontal air velocity (NED, m/s) → (``SIM_WIND_SPD`` m/s, ``SIM_WIND_DIR`` deg FROM).

    With ``previous_from_deg`` the direction is unwrapped to within ±180° of it (so a
    wind veering through north goes 350 → 370, not 350 → 10: ArduPilot smooths the
    parameter, and smoothing across the wrap would sweep the wind through south); in
    calm (speed < :data:`CALM_M_S`) the previous direction is kept. Without it the
    direction is in [0, 360).
    """
    speed = math.hypot(v_n_m_s, v_e_m_s)
    if speed < CALM_M_S:
        return 0.0, (previous_from_deg if previous_from_deg is not None else 0.0)
    d = math.degrees(math.atan2(-v_e_m_s, -v_n_m_s)) % 360.0
    if d >= 360.0:  # -1e-17 % 360 rounds to 360.0
        d = 0.0
    if previous_from_deg is not None:
        d = previous_from_deg + wrap_180(d - previous_from_deg)
    return speed, d


def sim_wind_to_air_velocity(speed_m_s: float, from_dir_deg: float) -> Vec3:
    """(``SIM_WIND_SPD``, ``SIM_WIND_DIR``) → air velocity NED (m/s), as ArduPilot's simulator."""
    r = math.radians(from_dir_deg)
    return (-speed_m_s * math.cos(r), -speed_m_s * math.sin(r), 0.0)


def wrap_180(deg: float) -> float:
    """Angle wrapped to [-180, 180) degrees."""
    return (deg + 180.0) % 360.0 - 180.0


def dryden_turb_m_s(sigma_m_s: Sequence[float]) -> float:
    """``SIM_WIND_TURB`` for Dryden intensities ``(σu, σv, σw)`` (m/s): √(σu² + σv²).

    ArduPilot's turbulence (``update_wind`` in its ``SIM_Aircraft.cpp``) is a horizontal
    speed ``h`` and a vertical speed, each a first-order low-pass (coefficient 0.98 per
    physics step at 1200 Hz, so a 42 ms correlation time) of white noise scaled so that
    their standard deviations equal ``SIM_WIND_TURB``; ``h`` points in a new random
    azimuth at every physics step. Each horizontal axis therefore carries variance
    ``TURB²/2``, so ``TURB = √(σu² + σv²)`` gives the Dryden total horizontal variance
    (per-axis RMS = σ for the isotropic σu = σv of MIL-F-8785C at low altitude). The
    vertical part then has RMS ``TURB`` instead of σw, and the spectrum is nearly white
    instead of Dryden's (``L/V`` ≈ 13 s): the same intensity, not the same turbulence.
    """
    su, sv = float(sigma_m_s[0]), float(sigma_m_s[1])
    return math.hypot(su, sv)


# --------------------------------------------------------------------------- schedule


@dataclass(frozen=True, slots=True)
class _Part:
    """A validated part: ``velocity(t)`` horizontal NED air velocity and a turbulence σ."""

    model: Wind
    turb_m_s: float
    steady: bool


def _parts(wind: Wind, wind_name: str, label: str) -> Iterable[_Part]:
    if isinstance(wind, CompositeWind):
        for i, p in enumerate(wind.parts):
            yield from _parts(p, wind_name, f"{label}[{i}]" if label else f"[{i}]")
        return
    where = f"{wind_name}{label}"
    if isinstance(wind, ConstantWind):
        s = wind.update(0.0, (0.0, 0.0, 0.0))
        if any(abs(a) > _ZERO_TOL for a in s.accel_ned_m_s2):
            raise WindNotExpressible(wind_name, f"{where} (constant)",
                                     f"it has an equivalent acceleration accel_ned_m_s2 = "
                                     f"{list(s.accel_ned_m_s2)} m/s² (a force, not an air velocity)")
        if abs(s.velocity_ned_m_s[2]) > _ZERO_TOL:
            raise WindNotExpressible(wind_name, f"{where} (constant)",
                                     f"it has a vertical air velocity ({s.velocity_ned_m_s[2]:g} m/s down); "
                                     "only horizontal wind is driven")
        yield _Part(wind, 0.0, True)
    elif isinstance(wind, SinesWind):
        if wind.quantity != "velocity":
            raise WindNotExpressible(wind_name, f'{where} (sines, quantity = "{wind.quantity}")',
                                     "its sines are an equivalent acceleration (a force per unit mass), "
                                     "not an air velocity")
        # _terms: (axis index, amplitude, omega, phase), the model's own parsed terms
        vertical = abs(wind.offset[2]) > _ZERO_TOL or any(
            ax == 2 and abs(amp) > _ZERO_TOL for ax, amp, _, _ in wind._terms)
        if vertical:
            raise WindNotExpressible(wind_name, f"{where} (sines)",
                                     "it has a vertical (z) offset or term; only horizontal wind is driven")
        steady = all(abs(amp) <= _ZERO_TOL or w == 0.0 for _, amp, w, _ in wind._terms)
        yield _Part(wind, 0.0, steady)
    elif isinstance(wind, OneMinusCosineGust):
        if abs(wind.mean[2]) > _ZERO_TOL or (abs(wind.dir[2]) > _ZERO_TOL and abs(wind.amplitude_m_s) > _ZERO_TOL):
            raise WindNotExpressible(wind_name, f"{where} (gust-1cos)",
                                     "its mean or gust direction has a vertical part; only horizontal wind is driven")
        yield _Part(wind, 0.0, abs(wind.amplitude_m_s) <= _ZERO_TOL)
    elif isinstance(wind, DrydenWind):
        if abs(wind.mean[2]) > _ZERO_TOL:
            raise WindNotExpressible(wind_name, f"{where} (dryden)",
                                     "its mean wind has a vertical part; only horizontal wind is driven")
        yield _Part(ConstantWind(wind.mean, name=wind.name), dryden_turb_m_s(wind.sigma), True)
    elif isinstance(wind, TetherPull):
        raise WindNotExpressible(wind_name, f"{where} (tether)",
                                 "a tether pull is an equivalent acceleration (a force on the vehicle), "
                                 "not an air velocity")
    else:
        raise WindNotExpressible(wind_name, f"{where} ({type(wind).__name__})",
                                 "this wind model is not one the ArduPilot driver knows how to express "
                                 "(it may depend on position or be a force)")


class ArduPilotWindSchedule:
    """A wind file validated and translated for ArduPilot (pure: no I/O, no clock).

    Parameters
    ----------
    wind
        a loaded wind (:func:`sitl.wind.load_wind`).
    name
        its name for messages (default: ``wind.name``).

    Raises
    ------
    WindNotExpressible
        a component cannot be driven (equivalent acceleration, tether, vertical part, …).

    Notes
    -----
    Times ``t_s`` are the schedule's own (s), 0 at its start; the caller maps simulated
    time onto them. The turbulence is ArduPilot's (random, inside the SITL): the air
    velocity returned here is the deterministic part the schedule asks for.
    """

    def __init__(self, wind: Wind, name: str | None = None) -> None:
        self.name = name if name is not None else wind.name
        self._parts = list(_parts(wind, self.name, ""))
        # several Dryden parts: independent turbulences add in variance
        self.turb_m_s = math.sqrt(sum(p.turb_m_s ** 2 for p in self._parts))
        self.steady = all(p.steady for p in self._parts)

    @classmethod
    def load(cls, name_or_path: str | Path) -> ArduPilotWindSchedule:
        """From a bundled wind name (``configs/wind/<name>.toml``) or a TOML path."""
        w = load_wind(name_or_path)
        return cls(w, name=w.name)

    def air_velocity_ned_m_s(self, t_s: float) -> Vec3:
        """Mean air velocity the schedule asks for at ``t_s`` (NED, m/s; z is 0)."""
        vn = ve = 0.0
        for p in self._parts:
            s = p.model.update(t_s, (0.0, 0.0, 0.0))
            vn += s.velocity_ned_m_s[0]
            ve += s.velocity_ned_m_s[1]
        return (vn, ve, 0.0)

    def sim_wind(self, t_s: float, previous_from_deg: float | None = None) -> SimWind:
        """The ``SIM_WIND_*`` setting for ``t_s`` (direction unwrapped near ``previous_from_deg``)."""
        vn, ve, _ = self.air_velocity_ned_m_s(t_s)
        spd, d = air_velocity_to_sim_wind(vn, ve, previous_from_deg)
        return SimWind(spd, d, self.turb_m_s)


def wind_changed(a: SimWind | None, b: SimWind, *, speed_tol_m_s: float = 0.02, dir_tol_deg: float = 0.5,
                 turb_tol_m_s: float = 0.01) -> tuple[bool, bool, bool]:
    """Which of (speed, direction, turbulence) moved from ``a`` to ``b`` by more than the tolerances.

    The direction only counts while there is wind to point (``b.speed_m_s`` ≥ 0.05 m/s).
    ``a = None`` (nothing sent yet) changes all three.
    """
    if a is None:
        return True, True, True
    ds = abs(b.speed_m_s - a.speed_m_s) > speed_tol_m_s
    dd = b.speed_m_s >= 0.05 and abs(wrap_180(b.from_dir_deg - a.from_dir_deg)) > dir_tol_deg
    dt = abs(b.turb_m_s - a.turb_m_s) > turb_tol_m_s
    return ds, dd, dt
